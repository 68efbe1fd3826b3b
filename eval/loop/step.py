"""One plan call of the closed loop: `plan` the live problems, then `step` the batch.

`plan` assembles the call's inputs (`plan_inputs`: the live problems' observations,
targets, keys, budgets and avoided objects, padded to `plan_rows`, the next power of two,
by repeating the last live problem) and calls the batched planner once.

`step(batch, planned, executor)` is pure: problem m's planned action (a stop, no
candidate, or a request its executor runs with the others of the call), then the ends of
the episodes (solved, budget spent, too many failed executions, the planner done) and the
matching check (look-alikes may take each other's targets; any other mix-up fails).
"""

from __future__ import annotations

import time
from typing import Callable, NamedTuple, Sequence

import jax
import numpy as np

from eval.loop import episode
from eval.loop.episode import EpisodeBatch
from eval.loop.executors import Executor, action

# A batched planner: (current Observation [M,...], target Observation [M,...], keys [M],
# horizons int[M], avoid bool[M,N], workspace f32[M,4] or None) -> PlanResult with a
# leading axis M.
BatchPlanner = Callable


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


class Planned(NamedTuple):
    """One plan call's outcome for the live problems `rows`."""

    rows: Sequence[int]  # the problems planned, in plan-row order
    result: object  # PlanResult of numpy arrays, a row per problem (then the padding)
    observations: list  # the rows' current Observations the plan was made from
    seconds: float  # plan time per problem (s)
    padded: int  # rows of the plan call (a power of two, at most the plan batch)
    owners: list | None = None  # int[N] true object of each slot of each row's observation (None: slot k is object k)


def plan(plan_fn: BatchPlanner, batch: EpisodeBatch, rows: Sequence[int], current: list,
         targets: Targets, plan_batch: int, owners: list | None = None) -> Planned:
    """Plans problems `rows` from their `current` Observations in one call of `plan_fn`
    (`owners`: Planned.owners)."""
    inputs = plan_inputs(batch, rows, current, targets, plan_batch, owners)
    start = time.perf_counter()
    result = jax.block_until_ready(plan_fn(*inputs))
    seconds = (time.perf_counter() - start) / len(rows)
    return Planned(list(rows), jax.tree.map(np.asarray, result), current, seconds,
                   len(inputs.horizons), owners)


def step(batch: EpisodeBatch, planned: Planned, executor: Executor) -> EpisodeBatch:
    """The batch after executing the actions of `planned` with `executor`."""
    actions = []
    for slot, m in enumerate(planned.rows):
        batch = episode.add_row(batch, m, plan_calls=1, plan_time=planned.seconds)
        batch, planned_action = _action(batch, planned, slot)
        if planned_action is not None:
            actions.append(planned_action)
    if actions:
        batch = executor.execute(batch, actions, planned.padded)
    for slot, m in enumerate(planned.rows):
        batch = _check(batch, planned.result, slot, m)
    return batch


def _action(batch: EpisodeBatch, planned: Planned, slot: int):
    """(batch, action) for plan row `slot`: the action is None when the planner stopped,
    found no candidate or chose a segment of no object (counted here)."""
    m, result = planned.rows[slot], planned.result
    if result.done[slot]:
        # Its observation put every object within goal_tolerance; if the truth is not within
        # the success tolerance, this stop is what the episode failed on.
        batch = episode.set_row(batch, m, failure="stopped_off_target")
        return episode.log(batch, m, "planner_done"), None
    if result.no_free_candidate[slot]:
        batch = episode.set_row(episode.add_row(batch, m, budget=-1), m,
                                failure="no_collision_free_placement")
        return episode.log(batch, m, "no_candidate"), None
    obj, n = int(result.object[slot]), int(batch.num_objects[m])
    planned_action = action(m, result, slot, planned.observations[slot])
    if planned.owners is not None:  # a segment of the RGB-D path: move the object it covers
        obj = int(planned.owners[slot][obj])
        if obj < 0:
            return episode.rejected(batch, m, "rejected:segment_of_no_object"), None
        planned_action = planned_action._replace(obj=obj)
    if not 0 <= obj < n:
        raise RuntimeError(f"planner returned object {obj} for a {n}-object problem")
    return batch, planned_action


def _check(batch: EpisodeBatch, result, slot: int, m: int) -> EpisodeBatch:
    """Ends problem m's episode if it is over; flags a wrong matching of its objects."""
    if (episode.solved(batch, m) or batch.budget[m] <= 0
            or batch.failed[m] > batch.max_failed[m] or result.done[slot]):
        batch = episode.end(batch, m)
    groups = episode.row_groups(batch, m)  # look-alikes may take each other's targets
    order = np.asarray(result.target_order[slot][: len(groups)])
    if np.any(order >= len(groups)) or not np.array_equal(groups[order], groups):
        batch = episode.set_row(batch, m, failure="wrong_object_matching")
    return batch
