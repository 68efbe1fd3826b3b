"""Small synthetic datasets in the on-disk format of `train.data.format`, for tests and smoke runs.

Demonstrations: n objects (discs of radius `radius`, observed centroid at height
`height`) scattered on a 0.4 x 0.6 m patch; the target arrangement is a cyclic shift of
the start positions, so every goal starts blocked. A greedy expert moves, among the
objects not at their goals whose goal is free (no other centroid within 2 radii), the
one farthest from its goal straight there (goal move); when none is free it moves the
farthest object to the next free storage spot on a row beyond the patch (storage move).
Collision pairs: points on two spheres' surfaces; collides iff their centres are closer
than the sum of radii, `distance` the exact signed gap. Item i is drawn from seed + i.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from nerp_jax.models import ModelConfig
from train.data import shards

# A model small enough to compile and train in seconds on a CPU (tests, smoke runs).
TINY_MODEL = ModelConfig(hidden=32, max_objects=4, gnn_layers_per_level=1,
                         collision_points=16, sa1_widths=(16,), sa2_widths=(16,),
                         global_widths=(32,), collision_fc_widths=(16,), ball_query_k=8)


def tiny_params(seed: int = 0) -> dict:
    """init_params(key(seed), TINY_MODEL), computed once per process (treat as read-only)."""
    from train.main import initial_params

    return initial_params(seed, TINY_MODEL)


@dataclasses.dataclass(frozen=True)
class SyntheticDemoConfig:
    """How synthetic demonstrations are drawn."""

    seed: int = 0  # problem i is drawn from seed + i
    max_objects: int = 4  # N, slots per sample
    num_objects: int = 3  # objects per problem (<= max_objects)
    points_store: int = 8  # P_store points kept per object cloud
    radius: float = 0.03  # object radius (m)
    height: float = 0.03  # observed centroid height (m)


@dataclasses.dataclass(frozen=True)
class SyntheticCollisionConfig:
    """How synthetic collision pairs are drawn."""

    seed: int = 0  # pair i is drawn from seed + i
    num_points: int = 32  # P, points per cloud
    min_radius: float = 0.02  # smallest sphere radius (m)
    max_radius: float = 0.06  # largest sphere radius (m)


def _disc_cloud(rng, centre, radius, count):
    angle = rng.uniform(0, 2 * np.pi, count)
    r = radius * np.sqrt(rng.uniform(0, 1, count))
    offsets = np.stack([r * np.cos(angle), r * np.sin(angle), np.zeros(count)], -1)
    return (centre + offsets).astype(np.float16)


def make_demo_problem(config: SyntheticDemoConfig, index: int) -> dict[str, np.ndarray]:
    """Expert samples of synthetic problem `index` (keys of train.data's demo shards)."""
    if not 1 <= config.num_objects <= config.max_objects:
        raise ValueError("need 1 <= num_objects <= max_objects")
    rng = np.random.default_rng(config.seed + index)
    n, slots, spacing = config.num_objects, config.max_objects, 4 * config.radius
    start = []
    while len(start) < n:  # rejection sampling of non-overlapping discs
        p = np.array([rng.uniform(0.3, 0.7), rng.uniform(-0.3, 0.3), config.height])
        if all(np.linalg.norm(p[:2] - q[:2]) > spacing for q in start):
            start.append(p)
    current = np.array(start)
    goal = np.roll(current, 1, axis=0)
    storage = [np.array([0.8, -0.3 + spacing * k, config.height]) for k in range(2 * n)]
    samples, step = [], 0
    while step < 4 * n:
        remaining = np.linalg.norm(goal - current, axis=1) > 1e-6
        if not remaining.any():
            break
        others = np.linalg.norm(goal[:, None, :2] - current[None, :, :2], axis=-1)
        np.fill_diagonal(others, np.inf)
        free = remaining & (others.min(axis=1) > 2 * config.radius)
        candidates = np.flatnonzero(free if free.any() else remaining)
        moved = candidates[np.argmax(np.linalg.norm(goal - current, axis=1)[candidates])]
        if free.any():
            target, reached = goal[moved], True
        else:
            occupied = np.concatenate([current, goal])
            target = next(s for s in storage
                          if np.min(np.linalg.norm(occupied[:, :2] - s[:2], axis=1)) > spacing)
            reached = False
        nodes = np.zeros((slots, 6), np.float32)
        nodes[:n, :3], nodes[:n, 3:] = current, goal
        cur_points = np.zeros((slots, config.points_store, 3), np.float16)
        tgt_points = np.zeros_like(cur_points)
        for k in range(n):
            cur_points[k] = _disc_cloud(rng, current[k], config.radius, config.points_store)
            tgt_points[k] = _disc_cloud(rng, goal[k], config.radius, config.points_store)
        samples.append(dict(
            nodes=nodes, mask=np.arange(slots) < n, selected=np.int32(moved),
            select_options=np.arange(slots) == moved,  # this expert's choice is deterministic
            delta=(target - current[moved]).astype(np.float32), goal_reached=np.bool_(reached),
            problem_id=np.int32(index), step=np.int32(step),
            cur_points=cur_points, tgt_points=tgt_points))
        current = current.copy()
        current[moved] = target
        step += 1
    arrays = {k: np.stack([s[k] for s in samples]) for k in samples[0]}
    arrays["problem_index"] = np.array([index], np.int32)
    arrays["problem_success"] = np.array([not remaining.any()])
    return arrays


def make_collision_pair(config: SyntheticCollisionConfig, index: int) -> dict[str, np.ndarray]:
    """One synthetic pair (keys of train.data's collision shards, leading axis 1)."""
    rng = np.random.default_rng(config.seed + index)
    radii = rng.uniform(config.min_radius, config.max_radius, 2)
    gap = rng.uniform(-0.8, 0.8) * radii.min()
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    centre_a = np.array([rng.uniform(0.3, 0.7), rng.uniform(-0.3, 0.3), 0.05])
    centre_b = centre_a + direction * (radii.sum() + gap)

    def sphere(centre, radius):
        u = rng.normal(size=(config.num_points, 3))
        return (centre + radius * u / np.linalg.norm(u, axis=1, keepdims=True)).astype(np.float32)

    return dict(points_a=sphere(centre_a, radii[0])[None], points_b=sphere(centre_b, radii[1])[None],
                collides=np.array([gap < 0]), distance=np.array([gap], np.float32),
                problem_index=np.array([index], np.int32),
                pair_seed=np.array([config.seed + index], np.int64))


def write_demos(out_dir: str, config: SyntheticDemoConfig, num_problems: int, split: str,
                problems_per_shard: int = 50) -> dict:
    """Writes (or resumes) a synthetic demonstration dataset; returns its meta."""
    return shards.generate_sharded(
        out_dir, kind="demos", split=split, config=config, num_items=num_problems,
        items_per_shard=problems_per_shard, make_item=lambda i: make_demo_problem(config, i),
        progress=False)


def write_collisions(out_dir: str, config: SyntheticCollisionConfig, num_pairs: int,
                     split: str, pairs_per_shard: int = 500) -> dict:
    """Writes (or resumes) a synthetic collision dataset; returns its meta."""
    return shards.generate_sharded(
        out_dir, kind="collision", split=split, config=config, num_items=num_pairs,
        items_per_shard=pairs_per_shard, make_item=lambda i: make_collision_pair(config, i),
        progress=False)


def write_tiny_datasets(data_dir: str, train_problems: int = 40, test_problems: int = 12,
                        train_pairs: int = 128, test_pairs: int = 48) -> None:
    """The four datasets `train.main` reads, synthetic and small, under `data_dir`.

    Test splits use seeds far from the train seeds.
    """
    root = data_dir.rstrip("/")
    demo, pair = SyntheticDemoConfig(), SyntheticCollisionConfig()
    write_demos(f"{root}/demos_train", demo, train_problems, "train")
    write_demos(f"{root}/demos_test", dataclasses.replace(demo, seed=10**6), test_problems,
                "test")
    write_collisions(f"{root}/collision_train", pair, train_pairs, "train")
    write_collisions(f"{root}/collision_test", dataclasses.replace(pair, seed=10**6),
                     test_pairs, "test")


def tiny_train_config(run_dir: str, data_dir: str, epochs: int = 3):
    """A TrainConfig for `write_tiny_datasets` data and TINY_MODEL that runs in seconds."""
    from train.config import DataConfig, OptimConfig, TrainConfig, TrainLoopConfig

    core = TrainLoopConfig(epochs=epochs, batch_size=16, log_every=3, checkpoint_every=6,
                      eval_batch_size=32, max_to_keep=2)
    collision = TrainLoopConfig(epochs=epochs, batch_size=16, log_every=4, checkpoint_every=8,
                           eval_batch_size=24, max_to_keep=2)
    # Adagrad as in the paper, with a larger step so that a few dozen steps visibly learn
    return TrainConfig(run_dir=run_dir, seed=0, progress=False, model=TINY_MODEL,
                       data=DataConfig(data_dir=data_dir, generate_if_missing=False,
                                       collision_query_problems=0),
                       optim=OptimConfig(learning_rate=0.03), core=core, collision=collision)
