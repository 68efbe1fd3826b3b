"""A second opinion on nudges: plan calls whose move only re-places an object on its goal.

Under segmentation noise an object that stands on its goal is seen a few millimetres off
it (boundary errors and depth noise move its reference point from frame to frame), and a
plan call may spend its move re-placing it by those millimetres, call after call, while
another object still waits far from its goal. On paper 5 at `realistic` noise this was
the way NeRP lost its episodes: in each of the 11 failed episodes of 40 the budget went
on such nudges (64 of 309 moves re-placed an object already within 5 mm of its goal or
moved it by less than 2 mm), nine of them with a pair of objects left standing on each
other's goals.

`second_opinion` plans the rows whose move is a nudge (the chosen object is seen within
`near` of its goal and moved by less than `near`) once more, with every object seen within
`near` of its goal avoided, and takes that plan where it found a move and imagines a
smaller error (`PlanResult.predicted_error`) than the nudge. An endgame in which only
nudges are left keeps them: the second plan then finds no move. The closed loop asks for
it only on noisy RGB-D frames (`RGBDObserver.second_opinion`); clean observations plan
as before.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from eval.loop.planners import one_row, put_result_rows
from eval.loop.step import Planned, plan_inputs

NEAR_M = 0.006  # m: a move of an object seen this close to its goal, by less than this, is a nudge


def goal_gaps(current, target, target_order) -> np.ndarray:
    """f[N] observed xy distance (m) of each current slot's reference point to its aligned
    target's (`target.permute(target_order)`); inf on padding. current, target:
    Observations [N, P, 3]; target_order: int[N] (PlanResult.target_order)."""
    order = np.asarray(target_order)
    if order.shape != (current.num_slots,) or target.num_slots != current.num_slots:
        raise ValueError(f"goal_gaps needs current and target of N slots and target_order "
                         f"int[N]; got N = {current.num_slots}, {target.num_slots} and "
                         f"target_order of shape {order.shape}")
    cur = np.asarray(current.centroids())[:, :2]
    tgt = np.asarray(target.centroids())[order][:, :2]
    gaps = np.linalg.norm(cur - tgt, axis=-1)
    return np.where(np.asarray(current.mask), gaps, np.inf)


def nudges(planned: Planned, targets, near: float = NEAR_M) -> np.ndarray:
    """bool[len(planned.rows)] rows whose planned move is a nudge (module docstring);
    `targets` gives each problem's target Observation (eval.loop.step.Targets)."""
    return _nudges_and_gaps(planned, targets, near)[0]


def _nudges_and_gaps(planned: Planned, targets, near: float) -> tuple[np.ndarray, list]:
    """`nudges`, and each row's `goal_gaps`."""
    result, out, all_gaps = planned.result, [], []
    for slot, m in enumerate(planned.rows):
        gaps = goal_gaps(planned.observations[slot], targets.observations[m],
                         result.target_order[slot])
        all_gaps.append(gaps)
        if bool(result.done[slot]) or bool(result.no_free_candidate[slot]):
            out.append(False)
            continue
        k = int(result.object[slot])
        move = float(np.linalg.norm(np.asarray(result.delta[slot])[:2]))
        out.append(bool(0 <= k < len(gaps) and gaps[k] < near and move < near))
    return np.asarray(out, bool), all_gaps


def second_opinion(plan_fn, batch, planned: Planned, targets, plan_batch: int,
                   near: float = NEAR_M) -> Planned:
    """`planned` with each nudging row replaced by a plan that avoids the objects seen
    within `near` (m) of their goals, where that plan moved something and imagines a
    smaller error (module docstring)."""
    if near <= 0:
        raise ValueError(f"near must be > 0 m, got {near!r}")
    is_nudge, gaps = _nudges_and_gaps(planned, targets, near)
    which = np.flatnonzero(is_nudge)
    if not len(which):
        return planned
    rows = [planned.rows[i] for i in which]
    current = [planned.observations[i] for i in which]
    owners = None if planned.owners is None else [planned.owners[i] for i in which]
    inputs = plan_inputs(batch, rows, current, targets, plan_batch, owners)
    avoid = inputs.avoid.copy()
    for j, i in enumerate(which):
        avoid[j] |= gaps[i] < near
    avoid[len(rows):] = avoid[len(rows) - 1]
    start = time.perf_counter()
    second = jax.tree.map(np.asarray, jax.block_until_ready(
        plan_fn(*inputs._replace(avoid=avoid))))
    seconds = (time.perf_counter() - start) / len(planned.rows)
    take = [j for j, i in enumerate(which)
            if not bool(second.done[j]) and not bool(second.no_free_candidate[j])
            and float(second.predicted_error[j]) < float(planned.result.predicted_error[i])]
    planned = planned._replace(seconds=planned.seconds + seconds)
    if not take:
        return planned
    result = put_result_rows(planned.result, which[take], [one_row(second, j) for j in take])
    return planned._replace(result=result)
