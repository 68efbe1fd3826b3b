"""Collision pairs from rearrangement problems: the u_xi queries the planner makes.

`train.data.collision` draws pairs to teach u_xi the contact boundary: half of them lie
within 5 mm of contact. This module draws the pairs u_xi is asked about when planning.
In problem `index`, the overhead camera observes the start arrangement (every goal is
taken by another object then). Each observed object i is moved by candidate deltas:
- its goal delta;
- `near_goal` Gaussian perturbations of that delta (xy std `near_goal_std`, like the
  spread of pi_Omega's proposals about a goal);
- `on_table` uniformly drawn spots of the table top (storage moves).
Its camera cloud, translated by the delta, is paired with every other observed object's
cloud, as `nerp_jax.planner` pairs them. The label is the exact signed distance between
the two meshes at those poses (`train.data.collision.PairDistance`). Pairs farther apart
than `max_distance` are dropped: u_xi calls them free all but always, and they would only
dilute the metrics.

Datasets are stored in the collision format (kind "collision"), so
`train.data.format.load_collision` and `eval.bench.bench_collision` read them. Per pair, beyond that
format: `placement int8[M]` (PLACEMENTS index), `delta f32[M,3]` (the moved object's
translation, m), `moved_object`, `other_object` and `source_problem` int32[M]. Per
problem: `problem_index`, `problem_seed` and `problem_num_objects`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Annotated

import numpy as np

from envs.world import camera, problems, scene as scene_lib
from envs import cli
from envs.world.camera import CameraConfig
from envs.world.problems import ProblemConfig
from train.data import mix
from train.data import shards
from train.data import collision as collision_data

PLACEMENTS = ("goal", "near_goal", "on_table")  # how a pair's delta was drawn


@dataclasses.dataclass(frozen=True)
class ProblemPairsConfig:
    """Which problems are drawn, and which candidate placements are paired."""

    seed: int = 0  # problem i is envs.world.problems.generate_problem(seed + i, ...)
    split: str = "test"  # object families and seed stream (test: the validation split)
    num_objects: Annotated[int, cli.flag("--objects")] = 8  # most objects per problem
    min_objects: int = 4  # fewest objects; problem i has min + i mod (range) objects
    near_goal: int = 4  # perturbed goal deltas per object
    near_goal_std: float = 0.03  # xy std of those perturbations (m)
    on_table: int = 4  # uniform table-top spots per object
    max_distance: float = 0.04  # pairs whose signed distance exceeds this are dropped (m)
    camera: CameraConfig = dataclasses.field(  # the camera of the headline evaluation
        default_factory=lambda: CameraConfig(width=256, height=192))
    problem: ProblemConfig = dataclasses.field(default_factory=ProblemConfig)  # tables

    def __post_init__(self):
        if self.split not in problems.SPLIT_TAGS:
            raise ValueError(f"split must be one of {tuple(problems.SPLIT_TAGS)}, "
                             f"got {self.split!r}")
        if not 2 <= self.min_objects <= self.num_objects:
            raise ValueError(f"need 2 <= min_objects <= num_objects, got {self.min_objects}, "
                             f"{self.num_objects}")
        if self.near_goal < 0 or self.on_table < 0:
            raise ValueError(f"near_goal and on_table must be >= 0, got {self.near_goal}, "
                             f"{self.on_table}")
        if not (self.near_goal_std > 0.0 and self.max_distance > 0.0):
            raise ValueError(f"near_goal_std and max_distance must be positive, got "
                             f"{self.near_goal_std}, {self.max_distance}")


def candidate_deltas(problem: problems.Problem, obj: int, rng: np.random.Generator,
                     config: ProblemPairsConfig) -> tuple[np.ndarray, np.ndarray]:
    """(f64[D,3] deltas of object `obj` (m, z = 0), int8[D] their PLACEMENTS index)."""
    goal = problem.goal_pos[obj] - problem.start_pos[obj]
    near = goal + np.pad(rng.normal(0.0, config.near_goal_std, (config.near_goal, 2)),
                         [(0, 0), (0, 1)])
    centre, half = np.asarray(problem.table_center)[:2], np.asarray(problem.table_half_extents)
    spots = centre + rng.uniform(-half, half, (config.on_table, 2))
    table = np.pad(spots - problem.start_pos[obj, :2], [(0, 0), (0, 1)])
    deltas = np.concatenate([goal[None], near, table])
    kinds = np.repeat(np.arange(3, dtype=np.int8), [1, config.near_goal, config.on_table])
    return deltas, kinds


def make_problem_pairs(config: ProblemPairsConfig, index: int) -> dict[str, np.ndarray]:
    """The pairs of problem `index` (M of them; M = 0 when none is near enough)."""
    seed = config.seed + index
    problem = problems.generate_problem(
        seed, mix.objects_in_problem(index, config.min_objects, config.num_objects),
        config.split, config.problem)
    rng = np.random.default_rng([seed, 0xC011])
    obs = camera.observe_c(scene_lib.build_scene(problem), problem.start_pos, rng,
                           config.camera)
    points, seen = np.asarray(obs.points, np.float32), np.flatnonzero(obs.mask)
    moved, other, delta, placement, distance = [], [], [], [], []
    for i in seen:
        deltas, kinds = candidate_deltas(problem, i, rng, config)
        for j in seen[seen != i]:
            dist = collision_data.PairDistance(problem.shapes[i], problem.shapes[j])
            for shift, kind in zip(deltas, kinds):
                d = dist(problem.start_pos[i] + shift, problem.yaw[i], problem.start_pos[j],
                         problem.yaw[j], distmax=config.max_distance + 0.01)
                if d <= config.max_distance:
                    for column, value in zip((moved, other, delta, placement, distance),
                                             (i, j, shift, kind, d)):
                        column.append(value)
    moved, other = np.array(moved, np.int32), np.array(other, np.int32)
    delta = np.array(delta, np.float32).reshape(-1, 3)
    distance = np.array(distance, np.float32)
    pairs = {
        "points_a": points[moved] + delta[:, None], "points_b": points[other],
        "collides": distance < 0.0, "distance": distance,
        "placement": np.array(placement, np.int8), "delta": delta,
        "moved_object": moved, "other_object": other,
        "source_problem": np.full(len(moved), index, np.int32),
    }
    return pairs | {"problem_index": np.array([index], np.int32),
                    "problem_seed": np.array([seed], np.int64),
                    "problem_num_objects": np.array([problem.num_objects], np.int32)}


def summarize(arrays: dict[str, np.ndarray]) -> dict:
    """Label statistics of a problem-pairs dataset (for meta.json)."""
    stats = collision_data.summarize(arrays, near_band=0.005)
    counts = np.bincount(arrays["placement"], minlength=len(PLACEMENTS))
    return stats | {"num_problems": int(len(arrays["problem_index"])),
                    "pairs_by_placement": dict(zip(PLACEMENTS, counts.tolist()))}


def generate_problem_pairs(out_dir: str, config: ProblemPairsConfig, num_problems: int,
                           problems_per_shard: int = 50, progress: bool = True,
                           workers: int = 1) -> dict:
    """Generates (or resumes) the pairs of `num_problems` problems; returns meta."""
    return shards.generate_sharded(
        out_dir, kind="collision", split=config.split, config=config, num_items=num_problems,
        items_per_shard=problems_per_shard,
        make_item=functools.partial(make_problem_pairs, config), summarize=summarize,
        progress=progress, workers=workers)
