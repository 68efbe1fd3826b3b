"""`EpisodeBatch`: the state of M closed-loop episodes run in lockstep, as [M, ...] arrays.

A pytree (`jax.tree_util.register_dataclass`) of numpy arrays, one row per problem, with
objects padded to N (rows past `num_objects[m]` are zero), and one immutable `Trace` per
problem. Every function here returns a new batch and leaves its argument unchanged;
`eval.loop.step` moves a batch by one plan call.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import numpy as np

from eval.loop.metrics import FAILURE_CAUSES, displacement_stats

NO_FAILURE = -1  # `failure` of an episode not (yet) failed


class Trace(NamedTuple):
    """What happened in one episode, step by step (for pictures and the JSON file)."""

    positions: tuple  # f64[n,3] true positions before each executed step and at the end
    moved: tuple  # int object moved at each executed step
    events: tuple  # one string per plan call: "moved", "rejected:<reason>", "no_candidate", ...


@dataclasses.dataclass(frozen=True)
class EpisodeBatch:
    """M episodes; the arrays' leading axis is the problem, N the most objects."""

    positions: np.ndarray  # f64[M,N,3] true object positions (m)
    goal: np.ndarray  # f64[M,N,3] target positions (m)
    groups: np.ndarray  # int[M,N] look-alike group of each object
    num_objects: np.ndarray  # int[M] objects of each problem
    budget: np.ndarray  # int[M] planning steps left (the horizon h)
    allotted: np.ndarray  # int[M] the initial budget (2K or K+1)
    failed: np.ndarray  # int[M] failed executions so far
    max_failed: np.ndarray  # int[M] failed executions tolerated
    steps: np.ndarray  # int[M] executed steps
    plan_calls: np.ndarray  # int[M] plan calls made
    plan_time: np.ndarray  # f64[M] seconds of planning (each call's share)
    failure: np.ndarray  # int[M] index into eval.loop.metrics.FAILURE_CAUSES (NO_FAILURE: none)
    active: np.ndarray  # bool[M] still planning
    avoid: np.ndarray  # bool[M,N] objects the next plan must not choose
    traces: tuple  # M Traces
    tolerance: np.ndarray  # f64[] m, every object this close to its target: solved


jax.tree_util.register_dataclass(
    EpisodeBatch, data_fields=[f.name for f in dataclasses.fields(EpisodeBatch)],
    meta_fields=[])


def init(problem_list: Sequence, budgets: Sequence[int], max_failed: Sequence[int],
         tolerance: float, max_objects: int) -> EpisodeBatch:
    """The batch at the start of the problems' episodes (`budgets`: each one's horizon,
    `max_failed`: its tolerated failed executions), objects padded to `max_objects`."""
    m = len(problem_list)
    positions = np.zeros((m, max_objects, 3))
    goal = np.zeros((m, max_objects, 3))
    groups = np.zeros((m, max_objects), np.int64)
    for k, p in enumerate(problem_list):
        positions[k, : p.num_objects] = np.asarray(p.start_pos, np.float64)
        goal[k, : p.num_objects] = np.asarray(p.goal_pos, np.float64)
        groups[k, : p.num_objects] = p.groups
    count = lambda dtype=np.int64: np.zeros(m, dtype)  # noqa: E731
    return EpisodeBatch(
        positions=positions, goal=goal, groups=groups,
        num_objects=np.array([p.num_objects for p in problem_list], np.int64),
        budget=np.array(budgets, np.int64), allotted=np.array(budgets, np.int64),
        failed=count(), max_failed=np.array(max_failed, np.int64), steps=count(),
        plan_calls=count(), plan_time=count(np.float64), failure=np.full(m, NO_FAILURE),
        active=np.ones(m, bool), avoid=np.zeros((m, max_objects), bool),
        traces=tuple(Trace((positions[k, : p.num_objects].copy(),), (), ())
                     for k, p in enumerate(problem_list)),
        tolerance=np.float64(tolerance))


def row_positions(batch: EpisodeBatch, m: int) -> np.ndarray:
    """f64[n,3] problem m's true positions (a copy)."""
    return batch.positions[m, : batch.num_objects[m]].copy()


def row_goal(batch: EpisodeBatch, m: int) -> np.ndarray:
    """f64[n,3] problem m's targets."""
    return batch.goal[m, : batch.num_objects[m]]


def row_groups(batch: EpisodeBatch, m: int) -> np.ndarray:
    """int[n] problem m's look-alike groups."""
    return batch.groups[m, : batch.num_objects[m]]


def solved(batch: EpisodeBatch, m: int) -> bool:
    """Whether every object of problem m is within the tolerance of a target of its group."""
    return displacement_stats(row_positions(batch, m), row_goal(batch, m),
                              row_groups(batch, m))[0] <= batch.tolerance


def failure_name(batch: EpisodeBatch, m: int) -> str | None:
    """Problem m's failure cause so far (None: none)."""
    code = int(batch.failure[m])
    return None if code == NO_FAILURE else FAILURE_CAUSES[code]


def set_row(batch: EpisodeBatch, m: int, **values) -> EpisodeBatch:
    """`batch` with row m of the named arrays set (positions: f[n,3], its first n rows;
    failure: a FAILURE_CAUSES name)."""
    changed = {}
    for name, value in values.items():
        array = getattr(batch, name).copy()
        if name == "failure":
            value = FAILURE_CAUSES.index(value)
        value = np.asarray(value)
        if value.ndim and value.shape != array[m].shape:
            array[m, : len(value)] = value
        else:
            array[m] = value
        changed[name] = array
    return dataclasses.replace(batch, **changed)


def add_row(batch: EpisodeBatch, m: int, **amounts) -> EpisodeBatch:
    """`batch` with `amounts` added to row m of the named counters."""
    return set_row(batch, m, **{name: getattr(batch, name)[m] + v for name, v in amounts.items()})


def log(batch: EpisodeBatch, m: int, event: str | None = None, moved: int | None = None
        ) -> EpisodeBatch:
    """`batch` with problem m's trace extended: an event, and, with `moved`, the object it
    moved and the positions after the move."""
    trace = batch.traces[m]
    if moved is not None:
        trace = trace._replace(positions=trace.positions + (row_positions(batch, m),),
                               moved=trace.moved + (int(moved),))
    if event is not None:
        trace = trace._replace(events=trace.events + (event,))
    return dataclasses.replace(batch, traces=batch.traces[:m] + (trace,) + batch.traces[m + 1:])


def end(batch: EpisodeBatch, m: int, failure: str | None = None) -> EpisodeBatch:
    """`batch` with problem m's episode over (and, if given, its failure cause set)."""
    batch = set_row(batch, m, active=False)
    return batch if failure is None else set_row(batch, m, failure=failure)


def end_solved(batch: EpisodeBatch) -> EpisodeBatch:
    """`batch` with the episodes that are already solved over."""
    for m in range(len(batch.active)):
        if batch.active[m] and solved(batch, m):
            batch = end(batch, m)
    return batch


def lose(batch: EpisodeBatch, rows) -> EpisodeBatch:
    """`batch` with the episodes of `rows` over: an object left the camera's view."""
    for m in rows:
        batch = log(end(batch, m, "object_lost"), m, "object_lost")
    return batch


def executed(batch: EpisodeBatch, m: int, positions: np.ndarray, obj: int) -> EpisodeBatch:
    """Problem m after a successful step that moved `obj`, leaving f[n,3] `positions`:
    one step of budget spent."""
    batch = set_row(batch, m, positions=positions)
    return log(add_row(batch, m, budget=-1, steps=1), m, "moved", moved=obj)


def rejected(batch: EpisodeBatch, m: int, event: str, moved: int | None = None
             ) -> EpisodeBatch:
    """Problem m after a failed execution (`event`): the budget kept, one failure more;
    with `moved`, the failure left that object elsewhere (traced like a move)."""
    batch = set_row(add_row(batch, m, failed=1), m, failure="physics_invalid_placement")
    return log(batch, m, event, moved=moved)
