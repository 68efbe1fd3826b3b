"""The closed loop's observations: the overhead camera per problem, padded plan inputs.

Each problem observes with depth noise from its own generator seeded by (seed, problem
id), so its observations do not depend on the other problems. A plan call's inputs are
padded to `plan_rows` (the next power of two) by repeating the last live problem.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import numpy as np

from envs.world import camera
from eval.loop.episode import EpisodeBatch, row_positions

NOISE_STREAM = 0xE7A1  # the depth-noise generators' stream: default_rng([seed, NOISE_STREAM, id])


class Observer:
    """The overhead camera of M problems (C MuJoCo), each with its own depth noise."""

    def __init__(self, scenes: Sequence, seed: int, ids: Sequence[int],
                 config: camera.CameraConfig, max_objects: int):
        self.scenes = list(scenes)  # the problems' scenes
        self.rngs = [np.random.default_rng([seed, NOISE_STREAM, i]) for i in ids]  # one per problem, drawn from in call order
        self.config = config  # the camera model
        self.max_objects = max_objects  # N object slots of every observation

    def observe(self, m: int, positions) -> object:
        """Problem m's Observation (N slots) of its objects at f[n,3] `positions`."""
        return camera.observe_c(self.scenes[m], positions, self.rngs[m], self.config,
                                self.max_objects)

    def current(self, batch: EpisodeBatch, rows) -> list:
        """The Observations of problems `rows` at their true positions, in order."""
        return [self.observe(m, row_positions(batch, m)) for m in rows]

    def views(self, batch: EpisodeBatch, rows, targets: "Targets"):
        """(rows planned, their current Observations, the call's Targets, rows lost): the
        planner needs every object in view (as many as in the target); an episode whose
        object left the view (e.g. knocked off the table) is lost."""
        current = self.current(batch, rows)
        seen = [in_view(c, targets.observations[m]) for c, m in zip(current, rows)]
        return ([m for m, ok in zip(rows, seen) if ok], [c for c, ok in zip(current, seen) if ok],
                targets, [m for m, ok in zip(rows, seen) if not ok])

    def owners(self, rows):
        """None: slot k of every observation is object k."""
        return None


def make_observer(kind: str, scenes: Sequence, seed: int, ids: Sequence[int],
                  config: camera.CameraConfig, max_objects: int, noise: str = "none"):
    """The closed loop's observer: "direct" (`Observer`, the ray caster's clouds) or
    "rgbd" (eval.loop.rgbd_observer: images through nerp_jax.perception, with `noise`)."""
    if kind == "rgbd":
        from eval.loop.rgbd_observer import RGBDObserver

        return RGBDObserver(scenes, seed, ids, config, max_objects, noise)
    return Observer(scenes, seed, ids, config, max_objects)


def in_view(current, target) -> bool:
    """Whether an Observation sees as many objects as the target's (none left the view)."""
    return int(np.sum(current.mask)) == int(np.sum(target.mask))


def plan_rows(live: int, plan_batch: int) -> int:
    """Rows of a plan call with `live` problems to plan: the next power of two, at most
    `plan_batch` (live <= plan_batch)."""
    return min(plan_batch, 1 << max(live - 1, 0).bit_length())


class Targets(NamedTuple):
    """What every plan call of M problems shares: their targets, keys and tables."""

    observations: list  # M target Observations
    keys: list  # M planner keys: problem m's t-th call uses fold_in(keys[m], t)
    workspaces: np.ndarray | None  # f32[M,4] usable tables (None: the clouds' extent)


class PlanInputs(NamedTuple):
    """One plan call's batched planner arguments, `rows` long (padded)."""

    current: object  # Observation [rows, ...]
    target: object  # Observation [rows, ...]
    keys: jax.Array  # [rows] planner keys
    horizons: np.ndarray  # int32[rows] budgets left
    avoid: np.ndarray  # bool[rows, N]
    workspace: np.ndarray | None  # f32[rows, 4] tables, or None


def plan_inputs(batch: EpisodeBatch, rows: Sequence[int], current: list, targets: Targets,
                plan_batch: int, owners: list | None = None) -> PlanInputs:
    """The inputs of planning problems `rows` (their `current` Observations), padded;
    `owners` (int[N] true object of each slot per row; None: slot k is object k) maps
    the batch's avoided objects onto the slots."""
    size = plan_rows(len(rows), plan_batch)
    avoid = batch.avoid[list(rows)]
    if owners is not None:
        avoid = np.stack([np.where(o >= 0, a[np.maximum(o, 0)], False)
                          for a, o in zip(avoid, owners)])
    avoid = np.concatenate([avoid, np.repeat(avoid[-1:], size - len(rows), axis=0)])
    padded = list(rows) + [rows[-1]] * (size - len(rows))
    stack = lambda observations: jax.tree.map(lambda *xs: np.stack(xs), *observations)  # noqa: E731
    keys = jax.numpy.stack([jax.random.fold_in(targets.keys[m], batch.plan_calls[m])
                            for m in padded])
    return PlanInputs(stack(current + [current[-1]] * (size - len(rows))),
                      stack([targets.observations[m] for m in padded]), keys,
                      np.array([batch.budget[m] for m in padded], np.int32), avoid,
                      None if targets.workspaces is None else targets.workspaces[padded])
