"""Time of one overhead-camera observation in C MuJoCo (`envs.camera.observe_c`), casting
only the pixels near objects (the default) against casting every pixel's ray.

    python -m eval.bench_observe                 # 128x96 and 256x192, 5 and 8 objects
    python -m eval.bench_observe --scenes 10     # quicker

Each row observes the start arrangement of `--scenes` unseen problems in turn (as the
closed loop does, one scene after another), after one untimed pass; the time is the mean
per observation. Both columns give the same observation (tests/envs/test_camera.py).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from envs.camera import CameraConfig, observe_c
from envs.problems import generate_problem
from envs.scene import build_scene


def time_observations(scenes, config: CameraConfig, cast_all_rays: bool) -> float:
    """Mean seconds of one observe_c over `scenes` (one untimed warm-up pass first)."""
    rng = np.random.default_rng(0)
    for s in scenes:
        observe_c(s, s.problem.start_pos, rng, config, cast_all_rays=cast_all_rays)
    start = time.perf_counter()
    for s in scenes:
        observe_c(s, s.problem.start_pos, rng, config, cast_all_rays=cast_all_rays)
    return (time.perf_counter() - start) / len(scenes)


def main(argv=None) -> list[dict]:
    """Prints the table; returns its rows."""
    p = argparse.ArgumentParser(prog="python -m eval.bench_observe",
                                description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, default=40, help="problems observed per row")
    a = p.parse_args(argv)
    if a.scenes < 1:
        p.error("--scenes must be >= 1")
    rows = []
    print(f"{'camera':>9} | {'objects':>7} | {'all rays ms':>11} | {'culled ms':>9} | speed-up")
    for n in (5, 8):
        scenes = [build_scene(generate_problem(20_000_000 + i, n, "test"))
                  for i in range(a.scenes)]
        for width, height in ((128, 96), (256, 192)):
            config = CameraConfig(width=width, height=height)
            full = time_observations(scenes, config, True)
            culled = time_observations(scenes, config, False)
            rows.append(dict(camera=f"{width}x{height}", objects=n, all_rays_s=full,
                             culled_s=culled))
            print(f"{width:>5}x{height:<3} | {n:>7} | {full * 1e3:>11.2f} | "
                  f"{culled * 1e3:>9.2f} | {full / culled:.1f}x")
    return rows


if __name__ == "__main__":
    main()
