"""One plan call of the closed loop: `plan` the live problems, then `step` the batch.

`plan` assembles the call's inputs (`plan_inputs`: the live problems' observations,
targets, keys, budgets and avoided objects, padded to `plan_rows`, the next power of two,
by repeating the last live problem) and calls the batched planner once.

`step(batch, planned, executor)` is pure: the planned actions of the call (a stop, no
candidate, or an action its executor runs with the others of the call), then the ends of
the episodes (solved, budget spent, too many failed executions, the planner done) and the
matching check (look-alikes may take each other's targets; any other mix-up fails), each
for all the call's problems at once.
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
    rows, result = np.asarray(planned.rows, np.int64), planned.result
    done = np.asarray(result.done[: len(rows)], bool)
    stuck = np.asarray(result.no_free_candidate[: len(rows)], bool) & ~done
    batch = episode.add_rows(batch, rows, plan_calls=1, plan_time=planned.seconds)
    # Its observation put every object within goal_tolerance; if the truth is not within
    # the success tolerance, this stop is what the episode failed on.
    batch = episode.set_rows(batch, rows[done], failure="stopped_off_target")
    batch = episode.log(batch, rows[done], "planner_done")
    batch = episode.set_rows(episode.add_rows(batch, rows[stuck], budget=-1), rows[stuck],
                             failure="no_collision_free_placement")
    batch = episode.log(batch, rows[stuck], "no_candidate")
    actions = [_action(batch, planned, slot) for slot in np.flatnonzero(~done & ~stuck)]
    batch = episode.rejected(batch, [a.problem for a in actions if a.obj < 0],
                             "rejected:segment_of_no_object")
    actions = [a for a in actions if a.obj >= 0]
    if actions:
        batch = executor.execute(batch, actions, planned.padded)
    return _check(batch, result, rows)


def _action(batch: EpisodeBatch, planned: Planned, slot: int):
    """The Action of plan row `slot`; its object is -1 where the planner chose a segment
    of no object (the RGB-D path)."""
    m, result = planned.rows[slot], planned.result
    obj, n = int(result.object[slot]), int(batch.num_objects[m])
    planned_action = action(m, result, slot, planned.observations[slot])
    if planned.owners is not None:  # a segment of the RGB-D path: move the object it covers
        obj = int(planned.owners[slot][obj])
        if obj < 0:
            return planned_action._replace(obj=-1)
        planned_action = planned_action._replace(obj=obj)
    if not 0 <= obj < n:
        raise RuntimeError(f"planner returned object {obj} for a {n}-object problem")
    return planned_action


def _check(batch: EpisodeBatch, result, rows: np.ndarray) -> EpisodeBatch:
    """Ends the episodes of `rows` (plan rows 0, 1, ...) that are over; flags a wrong
    matching of their objects."""
    out_of_failures = batch.failed[rows] > batch.max_failed[rows]
    over = (episode.solved(batch, rows) | (batch.budget[rows] <= 0) | out_of_failures
            | np.asarray(result.done[: len(rows)], bool))
    batch = episode.end(batch, rows[over])
    # the failed executions ran out: the cause, whatever an earlier call named (the
    # Panda's failures name none while they are tolerated, eval.loop.episode.rejected)
    batch = episode.set_rows(batch, rows[out_of_failures], failure="physics_invalid_placement")
    wrong = [not _matched(episode.row_groups(batch, m), result.target_order[slot])
             for slot, m in enumerate(rows)]
    return episode.set_rows(batch, rows[np.array(wrong, bool)], failure="wrong_object_matching")


def _matched(groups: np.ndarray, target_order) -> bool:
    """Whether a plan's target order gives each object a target of its look-alike group."""
    order = np.asarray(target_order[: len(groups)])
    return not np.any(order >= len(groups)) and np.array_equal(groups[order], groups)
