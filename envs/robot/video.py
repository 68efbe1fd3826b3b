"""A video of the simulated Panda executing one episode (envs.robot.executor, C MuJoCo backend).

    python -m envs.robot.video --video episode.mp4 [--seed 0] [--objects 4] [--max-moves 8]

The model-based expert plans the episode (teleport-and-settle protocol, as in
eval.bench_executor); each of its moves is then executed by the Panda from the state the
previous executions actually left, and rendered offscreen with `mujoco.Renderer`.

Rendering needs an offscreen OpenGL: MUJOCO_GL=egl (set by the command line entry point,
which selects it before mujoco loads) or osmesa; a library caller must set MUJOCO_GL before
importing mujoco. Encoding: MP4 (H.264) through PyAV (`pip install av`) when it is
installed, otherwise an animated GIF (Pillow) beside the requested path.
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
from pathlib import Path

import mujoco
import numpy as np

from envs.robot import executor
from envs.expert import solver as expert
from envs.world import problems, scene as scene_lib
from envs.physics import settle


def make_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    """An offscreen renderer, or a RuntimeError saying how to get one."""
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:  # no display / no GL platform library
        raise RuntimeError(
            "offscreen rendering failed: set MUJOCO_GL=egl (or osmesa) before mujoco is "
            f"imported and make sure the EGL/OSMesa libraries are installed ({exc})") from exc


def _camera(problem) -> mujoco.MjvCamera:
    """A perspective view of the table and the arm from the far side of the table."""
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [problem.table_center[0] * 0.7, problem.table_center[1],
                     problem.table_height + 0.12]
    cam.distance, cam.azimuth, cam.elevation = 1.1, 150.0, -30.0
    return cam


def write_video(frames: list[np.ndarray], path, fps: int) -> Path:
    """Writes RGB frames u8[H,W,3]: MP4 via PyAV, else an animated GIF; returns the file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import av
    except ImportError:
        av = None
    if av is not None and path.suffix.lower() == ".mp4":
        with av.open(str(path), mode="w") as container:
            stream = container.add_stream("libx264", rate=fps)
            stream.height, stream.width = frames[0].shape[:2]
            stream.pix_fmt = "yuv420p"
            for frame in frames:
                for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        return path
    from PIL import Image

    gif = path.with_suffix(".gif")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 / fps),
                   loop=0)
    return gif


def record_episode(problem, path, config: executor.ExecutorConfig = executor.ExecutorConfig(),
                   fps: int = 25, width: int = 640, height: int = 480,
                   max_moves: int | None = None) -> dict:
    """Executes the expert's moves of `problem` with the Panda and writes a video.

    Returns {"file": written path, "reasons": reason per move, "errors": placement error per
    executed move (m), "frames": frame count}.
    """
    scene = scene_lib.build_scene(problem)
    verify = expert.settle_verifier(scene, settle.SettleConfig(backend="c"))
    plan = expert.solve(problem, verify, expert.ExpertConfig())
    engine = executor._engine(scene, config)
    renderer = make_renderer(engine.model, width, height)
    cam = _camera(problem)
    every = max(1, int(round(1.0 / (fps * engine.dt))))
    frames: list[np.ndarray] = []

    def grab(t, model, data):
        if t % every == 0:
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())

    positions = np.array(problem.start_pos, np.float64)
    reasons, errors = [], []
    moves = range(plan.num_steps) if max_moves is None else range(min(max_moves, plan.num_steps))
    for t in moves:
        obj, target = int(plan.moved[t]), plan.positions[t + 1, plan.moved[t]]
        action = executor.plan_execution(scene, positions, obj, target[None], config=config)
        if action.reason != executor.OK:
            reasons.append(executor.REASON_NAMES[action.reason])
            continue
        q_end, obj_pos, tcp, depth = executor._run_c(
            engine, scene, scene_lib.object_qpos(scene, positions), action.ctrl, obj, grab)
        reason, positions = executor.classify(engine, positions, q_end, obj, obj_pos, tcp, depth,
                                              action.phase_end, config, scene)
        reasons.append(executor.REASON_NAMES[reason])
        errors.append(float(np.linalg.norm(positions[obj] - action.target)))
    if not frames:
        raise RuntimeError("no move of the episode could be executed: nothing to record")
    renderer.close()
    return {"file": str(write_video(frames, path, fps)), "reasons": reasons, "errors": errors,
            "frames": len(frames)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m envs.robot.video",
                                description="Video of the simulated Panda executing an episode")
    p.add_argument("--video", default="results/executor_episode.mp4",
                   help="output file (.mp4 with PyAV installed; otherwise a .gif beside it)")
    p.add_argument("--seed", type=int, default=0, help="test problem index (eval seed 0)")
    p.add_argument("--objects", type=int, default=4, help="objects in the problem")
    p.add_argument("--max-moves", type=int, default=None, help="record at most this many moves")
    p.add_argument("--fps", type=int, default=25)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    a = p.parse_args(argv)
    from envs.world.suites import problem_seed

    problem = problems.generate_problem(problem_seed(0, a.seed), a.objects, "test")
    out = record_episode(problem, a.video, fps=a.fps, width=a.width, height=a.height,
                         max_moves=a.max_moves)
    print(f"wrote {out['file']} ({out['frames']} frames); moves: {', '.join(out['reasons'])}; "
          f"errors (mm): {', '.join(f'{1000 * e:.1f}' for e in out['errors'])}")
    return out


if __name__ == "__main__":
    main()
