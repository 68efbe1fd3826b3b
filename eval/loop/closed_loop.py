"""Closed-loop evaluation of rearrangement planners on unseen test problems.

The loop is the paper's simulation protocol: observe both scenes with the overhead camera
(segmented partial clouds) -> align -> plan -> execute the placement (eval.loop.executors:
teleport the chosen object and settle the physics, or let the simulated Panda do it) ->
observe again and replan, until every object is at its target or the planning budget is
spent.

Every planner gets each problem's usable table top as its workspace (`usable_workspace`:
the table less the problem generator's edge margin; `ClosedLoopConfig.table_workspace`),
so storage spots lie on the table, as a robot that knows its table plans, and within the
Panda's reach.

The budget is the paper's horizon h = 2K planning steps (or K + 1), decremented after each
executed action. A placement that the physics rejects (interpenetration, fell off the
table, unreachable for the Panda, still moving, NaN) is not executed: the object stays
where it was (or, with the Panda, where the failed execution left it) and, as the paper
does for failed executions, h is not decremented, up to `max_failed_executions` such
failures per episode. A plan call that finds no collision-free candidate costs one step
of budget. With the Panda, an object whose execution moved nothing is avoided by the next
plan calls until an action changes the scene (`avoid_failed_objects`). On noisy RGB-D
frames a plan that only nudges an object on its goal is planned again without it
(eval.loop.nudges). The expert always
teleports (it is the ground truth the executor is measured against, see
eval.bench.bench_executor).

Problems are batched: the episodes run in lockstep as one eval.loop.episode.EpisodeBatch, and
every plan call plans up to `plan_batch` live problems at once (`jax.vmap` of the jitted
planner), padded only to the next power of two (eval.loop.step.plan_inputs); eval.loop.step.step
moves the batch by one call. Each problem draws its own planner keys and depth noise, and each
candidate settles alone, so its episode is the same whatever the batch. `physics`
(`--physics auto|mjx|c`) is resolved once by the caller and picks the backend of the
settles and of the Panda.
"""

from __future__ import annotations

import time
from typing import Sequence

import jax
import numpy as np

from envs.expert import solver as expert
from envs.world import problems, scene as scene_lib
from eval.loop import episode, executors, nudges, records
from eval.loop.loop_config import ClosedLoopConfig
from eval.loop.metrics import Episode
from eval.loop.observations import make_observer
from eval.loop.progress import Progress
from eval.loop.step import BatchPlanner, Targets, plan, step
from nerp_jax.horizon import horizon_steps, steps_per_object


def run_expert(problem_list: Sequence[problems.Problem], config: ClosedLoopConfig, *,
               backend: str | None = None, planner: str = "expert", seed: int = 0,
               first_problem: int = 0, progress=None
               ) -> tuple[list[Episode], list[episode.Trace]]:
    """The model-based expert (ground truth, exact collisions) on each problem (problem i's
    episode has id `first_problem + i`), its placements settled on `backend` ("mjx" or
    "c"; None: `config.physics` resolved here)."""
    settle_config = config.settle_config(backend or config.resolved_physics())
    run = records.Run(planner, seed, config.success_tolerance)
    episodes, traces = [], []
    for index, problem in enumerate(problem_list, start=first_problem):
        verify = expert.settle_verifier(scene_lib.build_scene(problem), settle_config)
        start = time.perf_counter()
        result = expert.solve(problem, verify, expert.ExpertConfig(
            goal_tolerance=config.success_tolerance,
            max_steps_per_object=steps_per_object(config.horizon_mode)))
        elapsed = time.perf_counter() - start
        failure = None if result.success else (
            "physics_invalid_placement" if result.failed_attempts else "budget_spent")
        episodes.append(records.record(run, index, problem, records.Ending(
            result.positions[-1], result.num_steps, elapsed, failure)))
        traces.append(episode.Trace(tuple(result.positions), tuple(result.moved.tolist()),
                                    ("moved",) * result.num_steps))
        if progress is not None:
            progress.update(horizon_steps(config.horizon_mode, problem.num_objects))
    return episodes, traces


def usable_workspace(problem: problems.Problem, edge_margin: float) -> np.ndarray:
    """f32[6] (x_min, x_max, y_min, y_max, reach_min, reach_max; m, `nerp_jax.workspace`):
    the problem's table top less `edge_margin` on every side (where its generator keeps
    the footprints), and the ring about the Panda's base (the world origin) where its
    generator keeps the object centres, which the Panda reaches top-down
    (`envs.physics.reach`; an arm cannot fold onto its base, and the strip of table in front
    of it, always empty, would draw every storage spot)."""
    lo = np.asarray(problem.table_center) - problem.table_half_extents + edge_margin
    hi = np.asarray(problem.table_center) + problem.table_half_extents - edge_margin
    reach = problems.ProblemConfig()
    return np.array([lo[0], hi[0], lo[1], hi[1], reach.min_reach, reach.max_reach], np.float32)


def run_learned(plan_fn: BatchPlanner, problem_list: Sequence[problems.Problem],
                config: ClosedLoopConfig, *, key: jax.Array, backend: str | None = None,
                planner: str = "nerp", seed: int = 0, first_problem: int = 0,
                max_objects: int | None = None,
                edge_margin: float = problems.ProblemConfig().edge_margin, progress=None
                ) -> tuple[list[Episode], list[episode.Trace]]:
    """Closed loop of a model-free planner (NeRP, ablations, classical baselines).

    All problems run in lockstep; each `plan_fn` call plans up to `config.plan_batch` live
    problems. Problem i (id `first_problem + i`, n objects) plans its t-th call with key
    fold_in(fold_in(fold_in(key, n), id), t) and observes with depth noise seeded by
    (seed, id), so an episode does not depend on the batch size, the padding or the other
    problems. Observations have `max_objects` slots (None: the most objects of the
    problems); with `config.table_workspace`, each plan call gets the problems'
    `usable_workspace`s (the table less `edge_margin`, m). `backend`: the resolved physics
    ("mjx" or "c"; None: `config.physics` resolved here). Returns (episodes, traces), one
    of each per problem, in order.
    """
    ids = [first_problem + i for i in range(len(problem_list))]
    max_objects = max_objects or max(p.num_objects for p in problem_list)
    scenes = [scene_lib.build_scene(p) for p in problem_list]
    observer = make_observer(config.observer, scenes, seed, ids, config.camera, max_objects,
                             config.segmentation_noise)
    targets = Targets(
        [observer.observe(m, p.goal_pos) for m, p in enumerate(problem_list)],
        [jax.random.fold_in(jax.random.fold_in(key, p.num_objects), i)
         for p, i in zip(problem_list, ids)],
        np.stack([usable_workspace(p, edge_margin) for p in problem_list])
        if config.table_workspace else None)
    executor = executors.make(config, scenes, backend or config.resolved_physics())
    batch = episode.end_solved(episode.init(
        problem_list, [horizon_steps(config.horizon_mode, p.num_objects) for p in problem_list],
        [config.max_failed(p.num_objects) for p in problem_list], config.success_tolerance,
        max_objects))
    bar = Progress(progress, batch)
    while batch.active.any():
        rows = list(np.flatnonzero(batch.active)[: config.plan_batch])
        # Episodes whose objects cannot all be seen (eval.loop.observations) end here.
        rows, current, call_targets, lost = observer.views(batch, rows, targets)
        batch = episode.lose(batch, lost)
        if rows:
            planned = plan(plan_fn, batch, rows, current, call_targets, config.plan_batch,
                           observer.owners(rows))
            if getattr(observer, "second_opinion", False):  # noisy frames: nudges reconsidered
                planned = nudges.second_opinion(plan_fn, batch, planned, call_targets,
                                                config.plan_batch)
            batch = step(batch, planned, executor)
        bar.update(batch)
    run = records.Run(planner, seed, config.success_tolerance)
    return records.records(run, ids, problem_list, batch), list(batch.traces)
