"""A video of the simulated Panda executing one closed-loop episode (C MuJoCo backend).

    python -m envs.robot.video --suite dense --objects 8 --video dense.mp4 [--seed 0]

The problem is problem `seed` of evaluation seed 0 of a suite (envs.world.suites). The
model-based expert plans the episode (teleport-and-settle protocol, as in
eval.bench.bench_executor, keeping only placements the Panda can plan a path for); the Panda executes its moves (envs.robot.executor) from the state
the previous executions actually left. The loop is closed on that state: after a move
that fails or leaves any object farther than `replan_tolerance` from where the plan put
it, the expert plans again from the state reached. At most `max_moves` moves are tried
(default 2 per object, the paper's horizon). Frames are rendered offscreen with
`mujoco.Renderer`, one every `speed / fps` simulated seconds.

Rendering needs an offscreen OpenGL: MUJOCO_GL=egl (set by the command line entry point,
which selects it before mujoco loads) or osmesa; a library caller must set MUJOCO_GL before
importing mujoco. Encoding: MP4 (H.264) through PyAV (`pip install av`) when it is
installed, otherwise an animated GIF (Pillow) beside the requested path.
"""

from __future__ import annotations

import dataclasses
import os

if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")

import time
from pathlib import Path
from typing import Callable, Sequence

import mujoco
import numpy as np

from envs import cli
from envs.robot import executor, sim as executor_sim
from envs.expert import solver as expert
from envs.world import suites, scene as scene_lib
from envs.physics import settle
from envs.sim import patches


@dataclasses.dataclass(frozen=True)
class VideoConfig:
    """A video of the simulated Panda executing one closed-loop episode of a suite."""

    video: str = "results/executor_episode.mp4"  # output file (.mp4 with PyAV installed; otherwise a .gif beside it)
    suite: str = "paper"  # problem suite (envs.world.suites: paper, small, dense, ...)
    seed: int = 0  # problem index of evaluation seed 0 of the suite
    objects: int = 4  # objects in the problem (within the suite's range)
    max_moves: int | None = None  # moves tried at most (None: 2 per object)
    replan_tolerance: float = 0.01  # m; a move leaving an object this far from the plan makes the expert replan
    fps: int = 25  # frames per second of the file
    speed: float = 1.0  # simulated seconds shown per second of video
    width: int = 640  # frame width (pixels)
    height: int = 480  # frame height (pixels)

    def __post_init__(self):
        suites.get_suite(self.suite).check_objects(self.objects)
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.max_moves is not None and self.max_moves < 1:
            raise ValueError(f"max_moves must be >= 1, got {self.max_moves}")
        if not (self.fps >= 1 and self.speed > 0 and self.width >= 16 and self.height >= 16):
            raise ValueError("need fps >= 1, speed > 0 and frames of at least 16 x 16 pixels")
        if not self.replan_tolerance > 0:
            raise ValueError(f"replan_tolerance must be > 0 m, got {self.replan_tolerance}")

    def problem(self):
        """The suite's test problem `seed` (evaluation seed 0) with `objects` objects."""
        return suites.make_problems(self.suite, 0, 1, num_objects=self.objects,
                                    first=self.seed)[0]


@dataclasses.dataclass(frozen=True)
class Episode:
    """One closed-loop episode of the Panda. M = moves tried.

    moved: int[M] object of each move; reasons: M outcome names (executor.REASON_NAMES);
    errors: f64[M] final distance of the moved object to its target (m, NaN when nothing
    was executed); replans: expert plans after the first; positions: f64[n,3] at the end;
    at_goal: bool[n] within the expert's goal tolerance (5 mm) at the end; steps: physics
    steps simulated.
    """

    moved: np.ndarray
    reasons: tuple
    errors: np.ndarray
    replans: int
    positions: np.ndarray
    at_goal: np.ndarray
    steps: int


def panda_verifier(scene, verify, config: executor.ExecutorConfig) -> Callable:
    """The expert's Verifier `verify` (settle), narrowed to placements the Panda can plan.

    Of a batch's settled placements, valid ones are checked in order with
    `executor.plan_execution` (grasp, IK path, static collision check) until one passes;
    it stays valid and the later ones become invalid (the expert takes the first valid
    placement, `solver._try_placements`), so each batch plans at most one execution more
    than it has rejected placements.
    """

    def check(current, batch, moved):
        settled, valid = verify(current, batch, moved)
        settled, valid = np.asarray(settled, np.float64), np.array(valid, bool)
        for b in np.flatnonzero(valid):
            j = int(moved[b])
            action = executor.plan_execution(scene, current, j, settled[b, j][None],
                                             config=config)
            if action.reason == executor.OK:
                valid[b + 1:] = False
                break
            valid[b] = False
        return settled, valid

    return check


def run_episode(problem, config: executor.ExecutorConfig = executor.ExecutorConfig(),
                on_step: Callable | None = None, max_moves: int | None = None,
                replan_tolerance: float = 0.01,
                expert_config: expert.ExpertConfig = expert.ExpertConfig(),
                scene=None) -> Episode:
    """Executes the expert's moves of `problem` with the Panda, replanning on deviations.

    The expert plans with the settle check and the Panda's planning check
    (`panda_verifier`), so its moves are ones the Panda has a path for.

    on_step(t, model, data), if given, is called after every physics step of every
    execution (t: the step within the move), e.g. to render. A move that executes nothing
    (unreachable, path blocked, too wide) is skipped; one that fails or lands an object
    more than `replan_tolerance` (m) from the plan's next state makes the expert plan
    again from the state reached, as does a plan that ends short of the goal (with other
    random choices). Ends at the goal, when a new plan has no move, or after `max_moves`
    (default 2 n) moves. `scene`: the problem's built scene (default: built here).
    """
    scene = scene_lib.build_scene(problem) if scene is None else scene
    verify = panda_verifier(scene, expert.settle_verifier(
        scene, settle.SettleConfig(backend="c")), config)
    engine = executor_sim.executor_model(scene, config)
    positions = np.array(problem.start_pos, np.float64)
    plan, t = expert.solve(problem, verify, expert_config), 0
    budget = 2 * problem.num_objects if max_moves is None else int(max_moves)
    moved, reasons, errors, replans, steps = [], [], [], 0, 0
    goal_tol = expert_config.goal_tolerance
    while len(moved) < budget:
        if expert.at_goal(problem, positions, goal_tol).all():
            break
        if t >= plan.num_steps:  # the expert gave up: once more, with other choices
            if plan.num_steps == 0 or replans > budget:
                break
            replans += 1
            plan, t = expert.solve(problem, verify, expert_config, seed=problem.seed + replans,
                                   positions=positions), 0
            continue
        obj, expected = int(plan.moved[t]), plan.positions[t + 1]
        t += 1
        action = executor.plan_execution(scene, positions, obj, expected[obj][None],
                                         config=config)
        moved.append(obj)
        if action.reason != executor.OK:
            reasons.append(executor.REASON_NAMES[action.reason])
            errors.append(float("nan"))
            continue
        q_end, obj_pos, tcp, depth = executor_sim.run_c(
            engine, scene, scene_lib.object_qpos(scene, positions), action.ctrl, obj, on_step)
        reason, positions = executor.classify(engine, positions, q_end, obj, obj_pos, tcp,
                                              depth, action.phase_end, config, scene)
        steps += len(action.ctrl)
        reasons.append(executor.REASON_NAMES[reason])
        errors.append(float(np.linalg.norm(positions[obj] - action.target)))
        off = np.linalg.norm(positions - expected, axis=1).max()
        if reason != executor.OK or off > replan_tolerance:
            plan, t = expert.solve(problem, verify, expert_config, positions=positions), 0
            replans += 1
    return Episode(moved=np.array(moved, np.int64), reasons=tuple(reasons),
                   errors=np.array(errors), replans=replans, positions=positions,
                   at_goal=expert.at_goal(problem, positions, goal_tol), steps=steps)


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
    """A perspective view of the table from beside it, the arm reaching in from the left."""
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0.8 * problem.table_center[0], 0.0, problem.table_height + 0.2]
    cam.distance, cam.azimuth, cam.elevation = 1.2, 100.0, -40.0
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
                   max_moves: int | None = None, speed: float = 1.0,
                   replan_tolerance: float = 0.01) -> dict:
    """Runs one closed-loop episode of `problem` (`run_episode`) and writes its video.

    Returns {"file": written path, "episode": the Episode, "frames": frame count,
    "seconds": wall time (s)}.
    """
    start = time.perf_counter()
    scene = scene_lib.build_scene(problem)
    model = executor_sim.executor_model(scene, config).model
    renderer = make_renderer(model, width, height)
    cam = _camera(problem)
    every = max(1, int(round(speed / (fps * model.opt.timestep))))
    frames: list[np.ndarray] = []

    def grab(t, model, data):
        if t % every == 0:
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())

    try:
        episode = run_episode(problem, config, grab, max_moves, replan_tolerance,
                              scene=scene)
    finally:
        renderer.close()
    if not frames:
        raise RuntimeError("no move of the episode could be executed: nothing to record")
    file = write_video(frames, path, fps)
    return {"file": str(file), "episode": episode, "frames": len(frames),
            "seconds": time.perf_counter() - start}


def main(argv: Sequence[str] | None = None) -> dict:
    """`python -m envs.robot.video --suite S --objects N --video FILE`: one episode's video."""
    a = cli.parse(VideoConfig, argv, prog="python -m envs.robot.video")
    patches.install()
    out = record_episode(a.problem(), a.video, fps=a.fps, width=a.width, height=a.height,
                         max_moves=a.max_moves, speed=a.speed,
                         replan_tolerance=a.replan_tolerance)
    ep = out["episode"]
    print(f"wrote {out['file']} ({out['frames']} frames, {out['seconds']:.1f} s); "
          f"{a.suite} {a.objects} objects, problem {a.seed}: {int(ep.at_goal.sum())}/"
          f"{len(ep.at_goal)} at goal (5 mm) after {len(ep.reasons)} moves, "
          f"{ep.replans} replans; moves: {', '.join(ep.reasons)}; errors (mm): "
          f"{', '.join(f'{1000 * e:.1f}' for e in ep.errors)}")
    return out


if __name__ == "__main__":
    main()
