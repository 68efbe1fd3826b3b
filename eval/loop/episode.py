"""`EpisodeBatch`: the state of M closed-loop episodes run in lockstep, as [M, ...] arrays.

A pytree (`jax.tree_util.register_dataclass`) of numpy arrays, one row per problem, with
objects padded to N (rows past `num_objects[m]` are zero), and one immutable `Trace` per
problem. Every update takes the rows it changes at once (`rows`: problem indices, each at
most once; a value is either one for all of them or one per row), copies each array it
changes once, and returns a new batch, leaving its argument unchanged;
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
    positions = _padded([p.start_pos for p in problem_list], max_objects)
    count = lambda dtype=np.int64: np.zeros(m, dtype)  # noqa: E731
    return EpisodeBatch(
        positions=positions, goal=_padded([p.goal_pos for p in problem_list], max_objects),
        groups=_padded([p.groups for p in problem_list], max_objects, np.int64),
        num_objects=np.array([p.num_objects for p in problem_list], np.int64),
        budget=np.array(budgets, np.int64), allotted=np.array(budgets, np.int64),
        failed=count(), max_failed=np.array(max_failed, np.int64), steps=count(),
        plan_calls=count(), plan_time=count(np.float64), failure=np.full(m, NO_FAILURE),
        active=np.ones(m, bool), avoid=np.zeros((m, max_objects), bool),
        traces=tuple(Trace((positions[k, : p.num_objects].copy(),), (), ())
                     for k, p in enumerate(problem_list)),
        tolerance=np.float64(tolerance))


def _padded(rows: Sequence, size: int, dtype=np.float64) -> np.ndarray:
    """[k, size, ...] the arrays `rows` ([n, ...] each, n <= size), zero-padded."""
    first = np.asarray(rows[0]) if len(rows) else np.zeros((0, 3))
    out = np.zeros((len(rows), size) + first.shape[1:], dtype)
    for k, row in enumerate(rows):
        out[k, : len(row)] = row
    return out


def row_positions(batch: EpisodeBatch, m: int) -> np.ndarray:
    """f64[n,3] problem m's true positions (a copy)."""
    return batch.positions[m, : batch.num_objects[m]].copy()


def row_goal(batch: EpisodeBatch, m: int) -> np.ndarray:
    """f64[n,3] problem m's targets."""
    return batch.goal[m, : batch.num_objects[m]]


def row_groups(batch: EpisodeBatch, m: int) -> np.ndarray:
    """int[n] problem m's look-alike groups."""
    return batch.groups[m, : batch.num_objects[m]]


def solved(batch: EpisodeBatch, rows) -> np.ndarray:
    """bool[k] whether every object of each problem of `rows` is within the tolerance of
    a target of its group."""
    return np.array([displacement_stats(row_positions(batch, m), row_goal(batch, m),
                                        row_groups(batch, m))[0] <= batch.tolerance
                     for m in _rows(rows)], bool)


def failure_name(batch: EpisodeBatch, m: int) -> str | None:
    """Problem m's failure cause so far (None: none)."""
    code = int(batch.failure[m])
    return None if code == NO_FAILURE else FAILURE_CAUSES[code]


def _rows(rows) -> np.ndarray:
    """int[k] the problem rows of `rows` (a sequence or an array of them)."""
    return np.asarray(rows, np.int64).reshape(-1)


def _each(value, k: int) -> list:
    """`value` once per row of k: a sequence of k stays as it is; one string, number or
    None is repeated."""
    return [value] * k if value is None or np.ndim(value) == 0 else list(value)


def set_rows(batch: EpisodeBatch, rows, **values) -> EpisodeBatch:
    """`batch` with rows `rows` of the named arrays set, each to one value for all rows
    or one per row (positions: one f[n,3] per row, its first n rows; failure: a
    FAILURE_CAUSES name)."""
    rows = _rows(rows)
    changed = {}
    for name, value in values.items():
        array = getattr(batch, name).copy()
        if name == "failure":
            value = FAILURE_CAUSES.index(value)
        elif name == "positions":
            value = _padded(value, array.shape[1])
        array[rows] = value
        changed[name] = array
    return dataclasses.replace(batch, **changed)


def add_rows(batch: EpisodeBatch, rows, **amounts) -> EpisodeBatch:
    """`batch` with `amounts` (one for all rows or one per row) added to rows `rows` of
    the named counters."""
    rows = _rows(rows)
    return set_rows(batch, rows, **{name: getattr(batch, name)[rows] + np.asarray(v)
                                    for name, v in amounts.items()})


def log(batch: EpisodeBatch, rows, events=None, moved=None) -> EpisodeBatch:
    """`batch` with the traces of problems `rows` extended: an event each (None: none),
    and, with `moved` (None, or an object or None per row), the object it moved and the
    positions after the move."""
    rows = _rows(rows)
    traces = list(batch.traces)
    for m, event, obj in zip(rows, _each(events, len(rows)), _each(moved, len(rows))):
        trace = traces[m]
        if obj is not None:
            trace = trace._replace(positions=trace.positions + (row_positions(batch, m),),
                                   moved=trace.moved + (int(obj),))
        if event is not None:
            trace = trace._replace(events=trace.events + (event,))
        traces[m] = trace
    return dataclasses.replace(batch, traces=tuple(traces))


def end(batch: EpisodeBatch, rows, failure: str | None = None) -> EpisodeBatch:
    """`batch` with the episodes of problems `rows` over (and, if given, their failure
    cause set)."""
    batch = set_rows(batch, rows, active=False)
    return batch if failure is None else set_rows(batch, rows, failure=failure)


def end_solved(batch: EpisodeBatch) -> EpisodeBatch:
    """`batch` with the episodes that are already solved over."""
    live = np.flatnonzero(batch.active)
    return end(batch, live[solved(batch, live)])


def lose(batch: EpisodeBatch, rows) -> EpisodeBatch:
    """`batch` with the episodes of `rows` over: an object left the camera's view."""
    return log(end(batch, rows, "object_lost"), rows, "object_lost")


def executed(batch: EpisodeBatch, rows, positions: Sequence, objs) -> EpisodeBatch:
    """Problems `rows` after a successful step each, that moved objs[k] and left f[n,3]
    positions[k]: one step of budget spent."""
    batch = add_rows(set_rows(batch, rows, positions=positions), rows, budget=-1, steps=1)
    return log(batch, rows, "moved", moved=objs)


def rejected(batch: EpisodeBatch, rows, events, moved=None, named: bool = True
             ) -> EpisodeBatch:
    """Problems `rows` after a failed execution each (`events`: one for all or one per
    row): the budget kept, one failure more; with `moved` (an object or None per row),
    the failure left that object elsewhere (traced like a move). named: the failure is
    the episode's cause so far ("physics_invalid_placement": a placement the physics
    rejected, as teleport's); False: only counted, the cause named if the failed
    executions run out (`eval.loop.step`; the Panda's refused grasps and paths, whose
    episode may go on to spend its budget)."""
    batch = add_rows(batch, rows, failed=1)
    if named:
        batch = set_rows(batch, rows, failure="physics_invalid_placement")
    return log(batch, rows, events, moved=moved)
