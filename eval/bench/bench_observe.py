"""Time of one overhead-camera observation in C MuJoCo (`envs.world.camera.observe_c`), casting
only the pixels near objects (the default) against casting every pixel's ray.

    python -m eval.bench.bench_observe                 # 128x96 and 256x192, 5 and 8 objects
    python -m eval.bench.bench_observe --scenes 10     # quicker

Each row observes the start arrangement of `--scenes` unseen problems in turn (as the
closed loop does, one scene after another), after one untimed pass; the time is the mean
per observation. Both columns give the same observation (tests/envs/world/test_camera.py).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from envs import cli
from envs.world.camera import CameraConfig, observe_c
from envs.world.problems import generate_problem
from envs.world.scene import build_scene


def time_observations(scenes, config: CameraConfig, cast_all_rays: bool) -> float:
    """Mean seconds of one observe_c over `scenes` (one untimed warm-up pass first)."""
    rng = np.random.default_rng(0)
    for s in scenes:
        observe_c(s, s.problem.start_pos, rng, config, cast_all_rays=cast_all_rays)
    start = time.perf_counter()
    for s in scenes:
        observe_c(s, s.problem.start_pos, rng, config, cast_all_rays=cast_all_rays)
    return (time.perf_counter() - start) / len(scenes)


@dataclasses.dataclass(frozen=True)
class ObserveBench:
    """Time of one overhead-camera observation in C MuJoCo, culled rays vs all rays."""

    scenes: int = 40  # problems observed per row

    def __post_init__(self):
        if self.scenes < 1:
            raise ValueError(f"scenes must be >= 1, got {self.scenes}")


def run(a: ObserveBench) -> list[dict]:
    """Prints the table; returns its rows."""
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


def main(argv=None) -> list[dict]:
    """Command line entry point (`python -m eval.bench.bench_observe --help`)."""
    return run(cli.parse(ObserveBench, argv, prog="python -m eval.bench.bench_observe"))


if __name__ == "__main__":
    main()
