"""The records of finished episodes: an eval.loop.metrics.Episode per problem."""

from __future__ import annotations

import json
from typing import NamedTuple, Sequence

import numpy as np

from envs.expert import plan_length
from eval.loop import episode
from eval.loop.episode import EpisodeBatch
from eval.loop.metrics import Episode, displacement_stats


class Run(NamedTuple):
    """What the episodes of one run share."""

    planner: str  # the planner's name (eval.loop.planners.PLANNERS)
    seed: int  # the evaluation seed
    tolerance: float  # m, success: every object this close to a target of its group


class Ending(NamedTuple):
    """How one episode ended."""

    positions: np.ndarray  # f64[n,3] final true positions (m)
    steps: int  # executed steps
    plan_time: float  # s of planning
    failure: str | None  # the last failure cause seen (None: none)
    events: tuple = ()  # the trace's events ("rejected:<reason>" and "failed:<reason>" counted)


def record(run: Run, problem_id: int, problem, ending: Ending) -> Episode:
    """The Episode of `problem` (id `problem_id`): solved within the tolerance, else its
    failure cause (a spent budget when none was seen)."""
    max_d, total = displacement_stats(ending.positions, problem.goal_pos, problem.groups)
    strict = displacement_stats(ending.positions, problem.goal_pos)[0] if problem.grouped else None
    reasons = [e.split(":", 1)[1] for e in ending.events
               if e.startswith(("rejected:", "failed:"))]
    failure = ending.failure
    if max_d <= run.tolerance:
        failure = None
    elif failure is None:
        failure = "budget_spent"
    return Episode(planner=run.planner, seed=run.seed, problem_id=problem_id,
                   num_objects=problem.num_objects, steps=int(ending.steps),
                   optimal_length=plan_length.optimal_plan_length(problem),
                   max_displacement_m=max_d, final_error_m=total,
                   plan_time_s=float(ending.plan_time), failure=failure,
                   rejections={r: reasons.count(r) for r in sorted(set(reasons))},
                   split=problem.split, strict_max_displacement_m=strict)


def records(run: Run, ids: Sequence[int], problem_list: Sequence, batch: EpisodeBatch
            ) -> list[Episode]:
    """The Episodes of a finished batch, problem m with id ids[m]."""
    return [record(run, ids[m], problem, Ending(
        episode.row_positions(batch, m), batch.steps[m], batch.plan_time[m],
        episode.failure_name(batch, m), batch.traces[m].events))
        for m, problem in enumerate(problem_list)]


def load_traces(path) -> dict:
    """traces.jsonl -> {(planner, num_objects, seed, problem_id): record}; the last line of
    an episode wins (a chunk rerun after an interruption), a line cut short is skipped."""
    return {(r["planner"], r["num_objects"], r["seed"], r["problem_id"]): r
            for r in json_lines(path)}


def json_lines(path):
    """The records of a JSON-lines file; blank lines and lines cut short are skipped."""
    with open(path) as f:
        for line in f:
            if line.strip():
                try:
                    yield json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by an interruption
