"""Expert demonstrations for the core nets: `DemoConfig`, one problem's samples, and
`generate_demos` (the shards' keys and shapes: `train.data.format`)."""

from __future__ import annotations

import dataclasses
import functools
from typing import Annotated

import jax
import numpy as np

from envs import cli
from envs.expert import plan_length, solver as expert
from envs.expert.solver import ExpertConfig
from envs.physics.backend import check_physics, resolve_physics
from envs.physics.settle import SettleConfig
from envs.world import camera, problems, scene as scene_lib, suites
from envs.world.camera import CameraConfig
from envs.world.problems import ProblemConfig
from nerp_jax.types import cloud_centroids
from train.data.mix import MixEntry, draw_from_mix, objects_in_problem, parse_mix
from train.data.shards import generate_sharded


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """How a demonstration dataset is generated."""

    seed: int = 0  # problem i is generate_problem(seed + i, ...) (another suite: its generate(seed + i, ...))
    split: str = "train"  # "train" or "test" objects and seed stream
    suite: str = "paper"  # problem suite (envs.world.suites.SUITES); `problem` applies to paper only
    num_objects: Annotated[int, cli.flag("--objects")] = 5  # objects per problem, or the most of them with min_objects (paper: 5)
    min_objects: int = 0  # fewest objects per problem (0: num_objects): counts cycle from it
    max_objects: int = 0  # padded slots N of the stored arrays (0: num_objects)
    points_store: int = 64  # points kept per object cloud on disk (of the camera's P)
    keep_failed: bool = False  # also store the moves of problems the expert failed
    mix: str = ""  # weighted suite mixture "SUITE:LOW-HIGH:WEIGHT,..." or "suites" (MIXTURES); overrides suite and the object counts
    physics: str = "auto"  # settle physics: "auto" (MJX on a GPU/TPU, else C; resolved by generate_demos), "c" (C MuJoCo) or "mjx" (batched)
    observer: str = "c"  # camera: "c" (camera.observe_c, no per-scene jit) or "mjx" (observe)
    expert: ExpertConfig = dataclasses.field(default_factory=ExpertConfig)  # the expert
    settle: SettleConfig = dataclasses.field(default_factory=SettleConfig)  # physics settle
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)  # camera model
    problem: ProblemConfig = dataclasses.field(default_factory=ProblemConfig)  # problems

    def __post_init__(self):
        if self.split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {self.split!r}")
        if not self.mix and (self.num_objects < 2 or (self.max_objects and
                                                      self.max_objects < self.num_objects)):
            raise ValueError(f"need num_objects >= 2 and max_objects (0 or >= num_objects), "
                             f"got {self.num_objects}, {self.max_objects}")
        if not self.mix and self.min_objects and not 2 <= self.min_objects <= self.num_objects:
            raise ValueError(f"need 2 <= min_objects <= num_objects (or min_objects 0), "
                             f"got {self.min_objects}, {self.num_objects}")
        if self.points_store < 1:
            raise ValueError(f"points_store must be positive, got {self.points_store}")
        if self.mix:
            if self.suite != "paper":
                raise ValueError(f"mix {self.mix!r} draws the suites itself; leave suite at "
                                 f"'paper', got {self.suite!r}")
            most = max(entry.high for entry in self.mixture)
            if self.max_objects and self.max_objects < most:
                raise ValueError(f"max_objects {self.max_objects} is smaller than the "
                                 f"mixture's {most} objects")
        else:
            suite = suites.get_suite(self.suite)
            for n in {self.num_objects, self.min_objects or self.num_objects}:
                suite.check_objects(n)
        check_physics(self.physics, "physics (--physics)")
        if self.observer not in ("c", "mjx"):
            raise ValueError(f"observer must be 'c' or 'mjx', got {self.observer!r}")

    @property
    def mixture(self) -> tuple[MixEntry, ...]:
        """The parsed `mix` (empty without one)."""
        return parse_mix(self.mix) if self.mix else ()

    @property
    def slots(self) -> int:
        """N, padded object slots of the stored arrays."""
        if self.mix:
            return self.max_objects or max(entry.high for entry in self.mixture)
        return self.max_objects or self.num_objects

    def suite_of(self, index: int) -> str:
        """The suite of problem `index`: `suite`, or drawn from the mixture."""
        return draw_from_mix(self.mixture, self.seed, index)[0] if self.mix else self.suite

    def objects_of(self, index: int) -> int:
        """Objects in problem `index`: num_objects, min..num_objects in turn, or drawn
        from the mixture."""
        if self.mix:
            return draw_from_mix(self.mixture, self.seed, index)[1]
        return objects_in_problem(index, self.min_objects or self.num_objects,
                                  self.num_objects)


def _observe(scene, positions, key, rng, config: DemoConfig):
    """Camera clouds f32[T,N,P,3] and masks bool[T,N] of T object arrangements."""
    if config.observer == "c":
        out = [camera.observe_c(scene, state, rng, config.camera, config.slots)
               for state in positions]
    else:
        out = [camera.observe(scene, scene_lib.object_qpos(scene, state),
                              jax.random.fold_in(key, t), config.camera, config.slots)
               for t, state in enumerate(positions)]
    return (np.stack([np.asarray(o.points, np.float32) for o in out]),
            np.stack([np.asarray(o.mask, bool) for o in out]))


def _demo_scene(config: DemoConfig, index: int):
    """Problem `index` of the dataset (of `config.suite`) and its scene."""
    seed, suite = config.seed + index, config.suite_of(index)
    if suite == "paper":
        problem = problems.generate_problem(seed, config.objects_of(index), config.split,
                                            config.problem)
    else:
        problem = suites.get_suite(suite).generate(seed, config.objects_of(index),
                                                   config.split)
    return problem, scene_lib.build_scene(problem)


def _settle_config(config: DemoConfig) -> SettleConfig:
    return dataclasses.replace(config.settle, backend=config.physics)


def make_demo_item(config: DemoConfig, index: int) -> dict[str, np.ndarray]:
    """Solves problem `index` with the expert (alone) and turns every move into a sample."""
    problem, scene = _demo_scene(config, index)
    verify = expert.settle_verifier(scene, _settle_config(config))
    return demo_arrays(config, index, problem, scene, expert.solve(problem, verify,
                                                                   config.expert))


def make_demo_items(config: DemoConfig, first: int, stop: int, bar=None
                    ) -> list[dict[str, np.ndarray]]:
    """Items first..stop-1: the expert solves their problems in lockstep (one batched
    settle call per round, `envs.expert.solver.solve_batch`), equal to `make_demo_item`
    per index. `bar` (e.g. tqdm) is told of each problem solved."""
    built = [_demo_scene(config, i) for i in range(first, stop)]
    scenes = [scene for _, scene in built]
    results = expert.solve_batch([p for p, _ in built],
                                 expert.settle_batch_verifier(scenes, _settle_config(config)),
                                 config.expert, progress=bar)
    return [demo_arrays(config, i, p, scene, r)
            for i, (p, scene), r in zip(range(first, stop), built, results)]


def demo_arrays(config: DemoConfig, index: int, problem, scene, result
                ) -> dict[str, np.ndarray]:
    """The samples of item `index` from the expert's `result` on its problem (observed
    by the camera before every move and at the goal)."""
    seed = config.seed + index
    n, slots, steps = problem.num_objects, config.slots, result.num_steps
    keep = result.success or config.keep_failed
    num = steps if keep else 0
    key = jax.random.fold_in(jax.random.key(config.seed), index)
    rng = np.random.default_rng([seed, 0xDA7A])
    states = np.concatenate([problem.goal_pos[None], result.positions[:num]])
    clouds, masks = _observe(scene, states, key, rng, config)
    tgt_points, mask, cur_points, mask_now = clouds[0], masks[0], clouds[1:], masks[1:]
    centroid = lambda pts, m: np.asarray(cloud_centroids(pts, m))  # noqa: E731
    nodes = np.concatenate([centroid(cur_points, mask_now),
                            np.broadcast_to(centroid(tgt_points, mask), (num, slots, 3))], -1)
    if config.points_store > tgt_points.shape[-2]:
        raise ValueError(f"points_store {config.points_store} exceeds the camera's "
                         f"{tgt_points.shape[-2]} points per object")
    subset = np.sort(rng.choice(tgt_points.shape[-2], config.points_store, replace=False))
    pad = lambda a: np.pad(a, [(0, 0), (0, slots - n), (0, 0)])  # noqa: E731
    both = mask_now & mask[None]
    rows = np.flatnonzero(both[np.arange(num), result.moved[:num]])  # moved object seen
    samples = {
        "nodes": np.where(both[..., None], nodes, 0.0).astype(np.float32),
        "mask": both,
        "selected": result.moved[:num].astype(np.int32),
        "select_options": np.pad(result.options[:num], [(0, 0), (0, slots - n)]) & both,
        "delta": result.deltas[:num].astype(np.float32),
        "goal_reached": result.goal_reached[:num],
        "problem_id": np.full(num, index, np.int32),
        "step": np.arange(num, dtype=np.int32),
        "cur_points": cur_points[:, :, subset].astype(np.float16),
        "tgt_points": np.broadcast_to(tgt_points[:, subset], (num,) + tgt_points[:, subset]
                                      .shape).astype(np.float16),
        "true_pos": pad(result.positions[:num]).astype(np.float32),
        "goal_pos": np.broadcast_to(pad(problem.goal_pos[None])[0], (num, slots, 3))
        .astype(np.float32),
    }
    return {k: v[rows] for k, v in samples.items()} | {
        "problem_index": np.array([index], np.int32),
        "problem_seed": np.array([seed], np.int64),
        "problem_num_objects": np.array([n], np.int32),
        "problem_success": np.array([result.success]),
        "problem_num_steps": np.array([steps], np.int32),
        "problem_optimal_length": np.array([plan_length.optimal_plan_length(problem)], np.int32),
        "problem_suite": np.array([SUITE_IDS[config.suite_of(index)]], np.int32),
    }


# `problem_suite` of a shard: the index of the problem's suite in envs.world.suites.SUITES.
SUITE_IDS = {name: k for k, name in enumerate(suites.SUITES)}


def summarize_demos(arrays: dict[str, np.ndarray]) -> dict:
    """Expert statistics of a demonstration dataset (for meta.json)."""
    ok = arrays["problem_success"]
    steps, optimal = arrays["problem_num_steps"], arrays["problem_optimal_length"]
    per_suite = {}
    if "problem_suite" in arrays:
        for name, k in SUITE_IDS.items():
            rows = arrays["problem_suite"] == k
            if rows.any():
                per_suite[name] = {"num_problems": int(rows.sum()),
                                   "expert_success_rate": float(np.mean(ok[rows])),
                                   "unsolved": int((~ok[rows]).sum())}
    return {"num_problems": int(len(ok)), "expert_success_rate": float(np.mean(ok)),
            "unsolved_problems": int((~ok).sum()),  # their moves are stored only with keep_failed
            "per_suite": per_suite,
            "expert_mean_steps": float(np.mean(steps[ok])) if ok.any() else None,
            "expert_std_steps": float(np.std(steps[ok])) if ok.any() else None,
            "mean_optimal_length": float(np.mean(optimal)),
            "goal_reached_rate": float(np.mean(arrays["goal_reached"]))
            if len(arrays["goal_reached"]) else None}


def generate_demos(out_dir: str, config: DemoConfig, num_problems: int,
                   problems_per_shard: int = 100, progress: bool = True,
                   workers: int = 1) -> dict:
    """Generates (or resumes) a demonstration dataset of `num_problems`; returns meta.

    Each shard's problems are solved by the expert in lockstep (`make_demo_items`); the
    progress bar counts problems. `config.physics` "auto" is resolved here, once, to
    "mjx" or "c" (the value meta.json records)."""
    config = dataclasses.replace(config, physics=resolve_physics(config.physics, "demos"))
    return generate_sharded(out_dir, kind="demos", split=config.split, config=config,
                            num_items=num_problems, items_per_shard=problems_per_shard,
                            make_item=functools.partial(make_demo_item, config),
                            make_items=functools.partial(make_demo_items, config),
                            summarize=summarize_demos, progress=progress, workers=workers)
