"""Demo: build a problem, draw its current and target arrangements, settle placements.

    python -m envs.physics.demo [--objects 6] [--seed 0] [--out demo.png] [--physics auto|c|mjx]

A bad flag or value exits with status 2 and one line naming it (envs.cli).

Object 0 is teleported to four kinds of spots (a free spot on the table, inside another
object, off the table, on the table but out of the Panda's top-down reach) plus an
unchanged candidate; the batch is settled and a table of outcomes is printed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Sequence

import numpy as np
from tqdm import tqdm

from envs import cli
from envs.physics.backend import DEFAULT_PHYSICS, check_physics
from envs.sim import patches
from envs.world import kinematics
from envs.world.problems import footprint_inside_table, generate_problem, objects_overlap
from envs.world.render import save_strip
from envs.world.scene import build_scene
from envs.physics.settle import SettleConfig, settle_placements
from envs.physics.settle_model import problem_cull_box

CANDIDATE_NAMES = ("free spot", "inside object 1", "off the table", "out of reach", "unchanged")


def find_free_spot(problem, index: int, rng: np.random.Generator, tries: int = 500) -> np.ndarray:
    """f64[3] a reachable table spot where object `index` overlaps no other object."""
    shape, yaw = problem.shapes[index], problem.yaw[index]
    lo = problem.table_center - problem.table_half_extents
    hi = problem.table_center + problem.table_half_extents
    for _ in range(tries):
        spot = np.array([*rng.uniform(lo, hi), problem.table_height])
        if not footprint_inside_table(problem.table_center, problem.table_half_extents,
                                      shape, spot, yaw):
            continue
        if any(objects_overlap(shape, spot, yaw, problem.shapes[j], problem.start_pos[j],
                               problem.yaw[j], margin=0.02)
               for j in range(problem.num_objects) if j != index):
            continue
        grasp = spot - [0.0, 0.0, problem.table_height] + [0.0, 0.0, shape.height / 2]
        if bool(kinematics.reachable_top_down(grasp, yaw)):
            return spot
    raise ValueError(f"no free reachable spot for object {index} after {tries} tries")


def demo_candidates(problem, rng: np.random.Generator) -> np.ndarray:
    """f64[5, n, 3] the CANDIDATE_NAMES placements of object 0."""
    if problem.num_objects < 2:
        raise ValueError("the demo needs at least 2 objects")
    start = problem.start_pos
    lo = problem.table_center - problem.table_half_extents
    hi = problem.table_center + problem.table_half_extents
    cands = np.repeat(start[None], len(CANDIDATE_NAMES), axis=0)
    cands[0, 0] = find_free_spot(problem, 0, rng)
    cands[1, 0] = start[1]
    cands[2, 0] = [problem.table_center[0], hi[1] + 0.3, problem.table_height]
    cands[3, 0] = [lo[0] + 0.03, problem.table_center[1], problem.table_height]
    return cands


SPLITS = ("train", "test")  # problem splits (envs.world.problems.generate_problem)


@dataclass(frozen=True)
class DemoArgs:
    """Draw a problem's current and target arrangements and settle five placements."""

    objects: int = 6  # objects in the problem (2..12)
    seed: int = 0  # problem seed
    out: str = "demo.png"  # PNG of current and target arrangements
    backend: Annotated[str, cli.flag("--physics")] = DEFAULT_PHYSICS  # settle physics: auto (MJX on a GPU or TPU, else C), c or mjx
    split: str = "train"  # problem split: train or test

    def __post_init__(self):
        if not 2 <= self.objects <= 12:
            raise ValueError(f"--objects must lie in 2..12, got {self.objects}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        check_physics(self.backend, "--physics")
        if self.split not in SPLITS:
            raise ValueError(f"--split must be one of {', '.join(SPLITS)}; got {self.split!r}")


def main(argv: Sequence[str] | None = None) -> None:
    """`python -m envs.physics.demo [flags]` (module docstring)."""
    args = cli.parse(DemoArgs, argv, prog="python -m envs.physics.demo")
    patches.install()
    with tqdm(total=3, desc="demo", unit="stage") as bar:
        bar.set_postfix_str("building problem and scene")
        problem = generate_problem(args.seed, args.objects, split=args.split)
        scene = build_scene(problem)
        bar.update()
        bar.set_postfix_str("drawing")
        path = save_strip(args.out, [
            {"problem": problem, "positions": problem.start_pos, "title": "current"},
            {"problem": problem, "positions": problem.goal_pos, "title": "target"},
        ], suptitle=f"{args.split} problem seed {args.seed}, {args.objects} objects")
        bar.update()
        bar.set_postfix_str(f"settling ({args.backend})")
        cands = demo_candidates(problem, np.random.default_rng(args.seed))
        config = SettleConfig(backend=args.backend)
        result = settle_placements(scene, cands, config, reach=config.reach(),
                                   cull_box=problem_cull_box())
        bar.update()

    print(f"wrote {path}")
    print(f"settled {len(cands)} placements of object 0 in {int(result.steps)} steps")
    print(f"{'candidate':<16} {'placed at (m)':<24} {'settled at (m)':<24} {'valid':<6} reason")
    for b, name in enumerate(CANDIDATE_NAMES):
        placed = np.array2string(cands[b, 0], precision=3, suppress_small=True)
        settled = np.array2string(np.asarray(result.positions[b, 0]), precision=3,
                                  suppress_small=True)
        print(f"{name:<16} {placed:<24} {settled:<24} {str(bool(result.valid[b])):<6} "
              f"{result.reason_names()[b]}")


if __name__ == "__main__":
    main()
