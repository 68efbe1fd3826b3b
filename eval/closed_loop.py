"""Closed-loop evaluation of rearrangement planners on unseen test problems.

The loop is the paper's simulation protocol: observe both scenes with the overhead camera
(segmented partial clouds) -> align -> plan -> execute the placement by teleporting the
chosen object (translation, kept on the table top) and settling the physics -> observe
again and replan, until every object is at its target or the planning budget is spent.

Every planner gets each problem's usable table top as its workspace (`usable_workspace`:
the table less the problem generator's edge margin; `LoopConfig.table_workspace`), so
storage spots lie on the table, as a robot that knows its table plans.

The budget is the paper's horizon h = 2K planning steps (or K + 1), decremented after each
executed action. A placement that the physics settle rejects (interpenetration, fell off
the table, unreachable for the Panda, still moving, NaN) is not executed: the object stays
where it was and, as the paper does for failed executions, h is not decremented, up to
`max_failed_executions` such failures per episode. A plan call that finds no
collision-free candidate costs one step of budget.

With `LoopConfig.executor="panda"` the planned action is executed by the simulated Panda
instead (envs.robot.executor: top-down grasp from the object's geometry, the lowest-cost
reachable placement among the planner's delta and its placement points, finger-contact
hold, release and settle). An execution that fails (unreachable, too wide, grasp slipped,
dropped early, arm collided, NaN) counts like a rejected placement: h is not decremented
and the planner replans from the resulting state, which may have changed (e.g. a dropped
object, set upright where it landed: the loop's state is positions with fixed yaws). An
execution that moved nothing (no grasp or path for the object among its neighbours) would
be planned again as it was, so by default (`avoid_failed_objects`) the next plan calls
avoid that object (`nerp_jax.plan`'s `avoid`) until an action changes the scene. The
expert always teleports (it is the ground truth the executor is measured against, see
eval.bench_executor).

Problems are batched: all episodes of one seed run in lockstep and every plan call plans
up to `plan_batch` problems at once (`jax.vmap` of the jitted planner), padded only to the
next power of two; each problem draws its own planner keys and depth noise, so its
episode is the same whatever the batch. Observations run per problem in C MuJoCo. The
teleported placements of one plan call, every problem's planned delta and its fallbacks
(`placement_fallbacks`), are verified together (`verify_teleports`: one
envs.physics.settle.settle_scenes call over the problems' scenes on the MJX backend; on
the C backend, which pays per candidate, one call for the deltas and one for the
fallbacks of those rejected); each candidate settles alone (its own early end), so the
episodes are those of settling problem by problem. `physics` picks the backend of the
settles and of the Panda (`--physics auto|mjx|c`, envs.physics.backend). The Panda
executions of one plan call run
together (envs.robot.executor.execute_many: with the MJX backend, one vmapped rollout over the
problems' scenes, which share one compiled program, envs.physics.mjx_stack).
"""

from __future__ import annotations

import dataclasses
import os
import re
import time
from typing import Annotated, Callable, NamedTuple, Sequence

import jax
import numpy as np
import tyro

from envs.world import camera, problems, scene as scene_lib
from envs import cli
from envs.expert import solver as expert, plan_length
from envs.physics import settle
from envs.physics.backend import check_physics, resolve_physics
from envs.robot import executor as panda_executor
from eval.metrics import Episode, displacement_stats
from nerp_jax.horizon import check_horizon_mode, horizon_steps, steps_per_object

EXECUTORS = ("teleport", "panda")
LEARNED_PLANNERS = ("nerp", "nerp_no_dropout", "nerp_no_selector", "nerp_no_goal_net",
                    "nerp_paper")
BASELINE_PLANNERS = ("heuristic", "random")
PLANNERS = LEARNED_PLANNERS + ("expert",) + BASELINE_PLANNERS
PAPER_NAMES = {
    "nerp": "NeRP",
    "expert": "Model-based expert",
    "heuristic": "Classical (heuristic, parallelized)",
    "random": "Classical (random, parallelized)",
    "nerp_no_dropout": "w/o Dropout",
    "nerp_no_selector": "w/o OS h_Phi",
    "nerp_no_goal_net": "w/o GS r_Psi",
    "nerp_paper": "NeRP, the paper's configuration",
}


def _resolution(text: str) -> camera.CameraConfig:
    """'WxH' (pixels, both >= 2) -> the default CameraConfig at that resolution."""
    match = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not match or min(int(match[1]), int(match[2])) < 2:
        raise ValueError(f"the camera must be WIDTHxHEIGHT in pixels, both >= 2 (e.g. "
                         f"256x192), got {text!r}")
    return camera.CameraConfig(width=int(match[1]), height=int(match[2]))


# On the command line the loop's camera is its resolution, `--camera 256x192`.
Resolution = Annotated[camera.CameraConfig, tyro.constructors.PrimitiveConstructorSpec(
    nargs=1, metavar="WxH", instance_from_str=lambda args: _resolution(args[0]),
    is_instance=lambda value: isinstance(value, camera.CameraConfig),
    str_from_instance=lambda value: [f"{value.width}x{value.height}"])]


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Closed-loop protocol settings."""

    success_tolerance: float = 0.005  # m, every object this close to its target (paper)
    horizon_mode: Annotated[str, cli.flag("--horizon")] = "2K"  # planning budget: "2K" (simulation) or "K+1"
    max_failed_executions: int | None = None  # rejected placements tolerated (None: K)
    plan_batch: Annotated[int, cli.flag("--plan-batch")] = 16  # most problems planned per jitted call (padded to a power of two)
    camera: Annotated[Resolution, cli.flag("--camera")] = camera.CameraConfig()  # overhead camera model (128x96: the training data's; finer locates objects better)
    settle: settle.SettleConfig = dataclasses.field(
        default_factory=lambda: settle.SettleConfig(backend="c"))  # physics check
    executor: Annotated[str, cli.flag("--executor")] = "teleport"  # "teleport" (paper protocol) or "panda" (envs.robot.executor)
    executor_config: panda_executor.ExecutorConfig = panda_executor.ExecutorConfig()  # its settings
    placement_fallbacks: Annotated[int, cli.flag("--placement-fallbacks")] = 4  # teleport: placement points tried, in cost order, when the physics rejects the planned delta (0: paper)
    avoid_failed_objects: bool = True  # Panda: an object whose execution moved nothing is not chosen again until the scene changes
    settle_threads: int | None = None  # C physics: threads settling one plan call's placements (None: one per CPU core)
    physics: Annotated[str, cli.flag("--physics")] = "auto"  # physics of the settles and the Panda: "auto" (MJX on a GPU/TPU, else C), "mjx" or "c" (replaces settle.backend and executor_config.backend)
    table_workspace: bool = True  # planners get each problem's usable table top as their workspace (False: the observed extent of the clouds)

    def __post_init__(self):
        check_horizon_mode(self.horizon_mode)
        check_physics(self.physics, "LoopConfig.physics")
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {self.executor!r}")
        if self.settle_threads is not None and (
                int(self.settle_threads) != self.settle_threads or self.settle_threads < 1):
            raise ValueError(f"settle_threads must be None or an integer >= 1, got "
                             f"{self.settle_threads!r}")
        if not isinstance(self.avoid_failed_objects, (bool, np.bool_)):
            raise ValueError(f"avoid_failed_objects must be a bool, got "
                             f"{self.avoid_failed_objects!r}")
        if int(self.placement_fallbacks) != self.placement_fallbacks or self.placement_fallbacks < 0:
            raise ValueError(f"placement_fallbacks must be an integer >= 0, got "
                             f"{self.placement_fallbacks!r}")

    def settle_config(self) -> settle.SettleConfig:
        """`settle` on the loop's physics backend (and its C threads)."""
        threads = self.settle_threads or max(1, os.cpu_count() or 1)
        return dataclasses.replace(self.settle, backend=resolve_physics(self.physics),
                                   threads=threads)

    def panda_config(self) -> panda_executor.ExecutorConfig:
        """`executor_config` on the loop's physics backend."""
        return dataclasses.replace(self.executor_config, backend=resolve_physics(self.physics))


@dataclasses.dataclass
class Trace:
    """What happened in one episode, step by step (for pictures and the JSON file)."""

    positions: list  # f64[n,3] true positions before each executed step and at the end
    moved: list  # int object moved at each executed step
    events: list  # one string per plan call: "moved", "rejected:<reason>", "no_candidate"


def _finish(planner, seed, index, problem, positions, steps, plan_time, failure,
            tolerance, events=()) -> Episode:
    max_d, total = displacement_stats(positions, problem.goal_pos, problem.groups)
    strict = displacement_stats(positions, problem.goal_pos)[0] if problem.grouped else None
    reasons = [e.split(":", 1)[1] for e in events if e.startswith(("rejected:", "failed:"))]
    if max_d <= tolerance:
        failure = None
    elif failure is None:
        failure = "budget_spent"
    return Episode(planner=planner, seed=seed, problem_id=index,
                   num_objects=problem.num_objects, steps=int(steps),
                   optimal_length=plan_length.optimal_plan_length(problem),
                   max_displacement_m=max_d, final_error_m=total,
                   plan_time_s=float(plan_time), failure=failure,
                   rejections={r: reasons.count(r) for r in sorted(set(reasons))},
                   split=problem.split, strict_max_displacement_m=strict)


def run_expert(planner_name: str, seed: int, problem_list: Sequence[problems.Problem],
               config: LoopConfig, progress=None, first_problem: int = 0
               ) -> tuple[list[Episode], list[Trace]]:
    """The model-based expert (ground truth, exact collisions) on each problem (problem i's
    episode has id `first_problem + i`)."""
    episodes, traces = [], []
    for index, problem in enumerate(problem_list, start=first_problem):
        scene = scene_lib.build_scene(problem)
        verify = expert.settle_verifier(scene, config.settle_config())
        start = time.perf_counter()
        result = expert.solve(problem, verify, expert.ExpertConfig(
            goal_tolerance=config.success_tolerance,
            max_steps_per_object=steps_per_object(config.horizon_mode)))
        elapsed = time.perf_counter() - start
        failure = None if result.success else (
            "physics_invalid_placement" if result.failed_attempts else "budget_spent")
        episodes.append(_finish(planner_name, seed, index, problem, result.positions[-1],
                                result.num_steps, elapsed, failure, config.success_tolerance))
        traces.append(Trace(list(result.positions), list(result.moved.tolist()),
                            ["moved"] * result.num_steps))
        if progress is not None:
            progress.update(horizon_steps(config.horizon_mode, problem.num_objects))
    return episodes, traces


# A batched planner: (current Observation [M,...], target Observation [M,...], keys [M],
# horizons int[M], avoid bool[M,N], workspace f32[M,4] or None) -> PlanResult with a
# leading axis M.
BatchPlanner = Callable


def usable_workspace(problem: problems.Problem, edge_margin: float) -> np.ndarray:
    """f32[4] (x_min, x_max, y_min, y_max; m): the problem's table top less `edge_margin`
    on every side (where its generator keeps the footprints)."""
    lo = np.asarray(problem.table_center) - problem.table_half_extents + edge_margin
    hi = np.asarray(problem.table_center) + problem.table_half_extents - edge_margin
    return np.array([lo[0], hi[0], lo[1], hi[1]], np.float32)


def run_learned(planner_name: str, plan_fn: BatchPlanner, seed: int,
                problem_list: Sequence[problems.Problem], config: LoopConfig,
                key: jax.Array, max_objects: int, progress=None, first_problem: int = 0,
                edge_margin: float = problems.ProblemConfig().edge_margin
                ) -> tuple[list[Episode], list[Trace]]:
    """Closed loop of a model-free planner (NeRP, ablations, classical baselines).

    All problems of `problem_list` run in lockstep; each `plan_fn` call plans up to
    `config.plan_batch` live problems, padded to `plan_rows` (the next power of two, so the
    planner compiles at most log2(plan_batch) + 1 shapes; padding repeats the last live
    problem and its result is ignored). Problem i (id `first_problem + i`, n objects) plans
    its t-th call with key fold_in(fold_in(fold_in(key, n), id), t) and observes with
    depth noise from its own generator seeded by (seed, id), so an episode does not
    depend on the batch size, the padding or the other problems. The teleport settles of
    one plan call are verified together (`verify_teleports`; each candidate settles alone,
    so the episodes do not depend on the batch or on the C backend's thread count).
    With `config.table_workspace`, each plan call gets the problems' `usable_workspace`s
    (the table less `edge_margin`, m).
    """
    return _run_learned(planner_name, plan_fn, seed, problem_list, config, key,
                        max_objects, progress, first_problem, edge_margin)


def plan_rows(live: int, plan_batch: int) -> int:
    """Rows of a plan call with `live` problems to plan: the next power of two, at most
    `plan_batch` (live <= plan_batch)."""
    return min(plan_batch, 1 << max(live - 1, 0).bit_length())


def _run_learned(planner_name, plan_fn, seed, problem_list, config, key, max_objects,
                 progress, first_problem, edge_margin):
    """The loop of `run_learned`."""
    count = len(problem_list)
    ids = [first_problem + i for i in range(count)]
    scenes = [scene_lib.build_scene(p) for p in problem_list]
    rngs = [np.random.default_rng([seed, 0xE7A1, i]) for i in ids]
    problem_keys = [jax.random.fold_in(jax.random.fold_in(key, p.num_objects), i)
                    for p, i in zip(problem_list, ids)]
    observe = lambda i, pos: camera.observe_c(  # noqa: E731
        scenes[i], pos, rngs[i], config.camera, max_objects)
    targets = [observe(i, p.goal_pos) for i, p in enumerate(problem_list)]
    positions = [np.array(p.start_pos, np.float64) for p in problem_list]
    budget = [horizon_steps(config.horizon_mode, p.num_objects) for p in problem_list]
    failed = [0] * count
    steps = [0] * count
    plan_time = [0.0] * count
    failure: list[str | None] = [None] * count
    active = [True] * count
    traces = [Trace([pos.copy()], [], []) for pos in positions]
    avoid = np.zeros((count, max_objects), bool)  # objects the next plan must not choose
    plan_calls = [0] * count  # plan calls made for each problem
    counted = [0] * count  # progress steps counted for each problem (at most its budget)
    allotted = list(budget)
    workspaces = np.stack([usable_workspace(p, edge_margin) for p in problem_list])

    def advance(i, steps_done):
        """Moves the progress bar by problem i's steps, within its initial step budget."""
        add = min(steps_done, allotted[i] - counted[i])
        if progress is not None and add > 0:
            progress.update(add)
            counted[i] += add

    def solved(i):
        return displacement_stats(positions[i], problem_list[i].goal_pos,
                                  problem_list[i].groups)[0] <= config.success_tolerance

    for i in range(count):
        if solved(i):
            active[i] = False
            advance(i, allotted[i])
    while any(active):
        idx = [i for i in range(count) if active[i]][: config.plan_batch]
        current = [observe(i, positions[i]) for i in idx]
        # The planner needs every object in view (as many as in the target); an episode
        # whose object left the view (e.g. knocked off the table) ends here.
        keep = [k for k, i in enumerate(idx)
                if int(np.sum(current[k].mask)) == int(np.sum(targets[i].mask))]
        if len(keep) < len(idx):
            for k in set(range(len(idx))) - set(keep):
                active[idx[k]] = False
                failure[idx[k]] = "object_lost"
                traces[idx[k]].events.append("object_lost")
                advance(idx[k], allotted[idx[k]])
            if not keep:
                continue
            idx, current = [idx[k] for k in keep], [current[k] for k in keep]
        rows = plan_rows(len(idx), config.plan_batch)
        padded = idx + [idx[-1]] * (rows - len(idx))
        batch_cur = jax.tree.map(lambda *xs: np.stack(xs),
                                 *current, *[current[-1]] * (rows - len(idx)))
        batch_tgt = jax.tree.map(lambda *xs: np.stack(xs), *[targets[i] for i in padded])
        keys = jax.numpy.stack([jax.random.fold_in(problem_keys[i], plan_calls[i])
                                for i in padded])
        horizons = np.array([budget[i] for i in padded], np.int32)
        start = time.perf_counter()
        workspace = workspaces[padded] if config.table_workspace else None
        result = jax.block_until_ready(plan_fn(batch_cur, batch_tgt, keys, horizons,
                                               avoid[padded], workspace))
        elapsed = (time.perf_counter() - start) / len(idx)
        result = jax.tree.map(np.asarray, result)
        for i in idx:
            plan_calls[i] += 1
            plan_time[i] += elapsed
            advance(i, 1)
        # Each problem's action touches only its own entries of the per-problem lists.
        outcomes = [_request(idx[slot], slot, result, problem_list[idx[slot]], budget,
                             failure, traces[idx[slot]], config, current[slot])
                    for slot in range(len(idx))]
        # Teleports of this plan call, verified together (with their fallbacks)
        teleports = [r for r in outcomes if isinstance(r, TeleportRequest)]
        if teleports:
            for r, out in zip(teleports, verify_teleports(teleports, scenes, positions,
                                                          config)):
                _apply_teleport(r, out, positions, budget, failed, steps, failure,
                                traces[r.problem])
        # Panda executions of this plan call, run together (one MJX rollout)
        requests = [r for r in outcomes if isinstance(r, PandaRequest)]
        if requests:
            moved = _execute_panda(requests, scenes, positions, budget, failed, steps, failure,
                                   traces, config, rows)
            for r, changed in zip(requests, moved):
                if changed:
                    avoid[r.problem] = False
                elif config.avoid_failed_objects:
                    avoid[r.problem, r.obj] = True
        for slot, i in enumerate(idx):
            max_failed = (problem_list[i].num_objects if config.max_failed_executions is None
                          else config.max_failed_executions)
            if solved(i) or budget[i] <= 0 or failed[i] > max_failed or result.done[slot]:
                active[i] = False
                advance(i, allotted[i])
            groups = problem_list[i].groups  # look-alikes may take each other's targets
            order = np.asarray(result.target_order[slot][: len(groups)])
            if np.any(order >= len(groups)) or not np.array_equal(groups[order], groups):
                failure[i] = "wrong_object_matching"
    episodes = [_finish(planner_name, seed, ids[i], problem_list[i], positions[i], steps[i],
                        plan_time[i], failure[i], config.success_tolerance, traces[i].events)
                for i in range(count)]
    return episodes, traces


def _execute(i, slot, result, problem, scene, positions, budget, failed, steps, failure,
             trace, config, observation=None):
    """Teleports and settles problem i's planned action, or returns the Panda executor's
    request for it (a PandaRequest, run by `_execute_panda`): `_request`, then, for a
    teleport, `verify_teleports` of that one request and `_apply_teleport`.

    `observation` is the current observation the plan was made from (its centroids are
    the reference of the placement points for the Panda executor and of the fallbacks).
    """
    request = _request(i, slot, result, problem, budget, failure, trace, config, observation)
    if not isinstance(request, TeleportRequest):
        return request
    scenes = {i: scene}
    out = verify_teleports([request], scenes, positions, config)[0]
    _apply_teleport(request, out, positions, budget, failed, steps, failure, trace)
    return None


class TeleportRequest(NamedTuple):
    """One planned teleport: the planned delta first, then its fallbacks (m)."""

    problem: int  # index of the problem in the loop
    obj: int  # the object to move
    deltas: np.ndarray  # f64[1+F,3] translations of the object: the delta, then F fallbacks


class Verified(NamedTuple):
    """The settle outcome of a TeleportRequest's candidates (unverified ones invalid)."""

    valid: np.ndarray  # bool[1+F]
    reasons: list  # 1+F reason names ("" where not verified)
    positions: np.ndarray  # f64[1+F,n,3] settled positions


def _request(i, slot, result, problem, budget, failure, trace, config, observation=None):
    """Problem i's action of plan slot `slot`: a TeleportRequest or PandaRequest to run,
    or None (the planner stopped or found no candidate: counted here)."""
    if result.done[slot]:
        # Its observation put every object within goal_tolerance; if the truth is not within
        # the success tolerance, this stop is what the episode failed on.
        failure[i] = "stopped_off_target"
        trace.events.append("planner_done")
        return None
    if result.no_free_candidate[slot]:
        budget[i] -= 1
        failure[i] = "no_collision_free_placement"
        trace.events.append("no_candidate")
        return None
    obj = int(result.object[slot])
    if not 0 <= obj < problem.num_objects:
        raise RuntimeError(f"planner returned object {obj} for a {problem.num_objects}-object "
                           "problem")
    if config.executor == "panda":
        if observation is None:
            raise ValueError("the Panda executor needs the observation the plan was made from")
        return PandaRequest(i, obj, *_placements(result, slot, obj, observation))
    delta = np.asarray(result.delta[slot], np.float64)
    deltas = [delta[None]]
    if config.placement_fallbacks and observation is not None:
        points, mask, cost, centroid = _placements(result, slot, obj, observation)
        fallback = points[mask][1:] - centroid  # the planner's points in cost order
        fallback = fallback[np.linalg.norm(fallback - delta, axis=1) > 1e-3]
        deltas.append(fallback[: config.placement_fallbacks])
    return TeleportRequest(i, obj, np.concatenate(deltas))


def verify_teleports(requests, scenes, positions, config, together: bool | None = None
                     ) -> list[Verified]:
    """Settles the candidates of TeleportRequests of several problems together.

    Each request's object `obj` is translated by each of its deltas on the table top of
    problem `problem` (scenes[problem], from positions[problem]). together (default: on
    the MJX backend): one settle_scenes call for every candidate; else (C, which pays per
    candidate) one call for the planned deltas, one for the fallbacks of the requests
    whose delta was rejected. Either way each candidate settles alone: the same verdicts.
    """
    settle_config = config.settle_config()
    together = settle_config.backend == "mjx" if together is None else together

    def candidates(r, part):
        current = positions[r.problem]
        cands = np.repeat(current[None], len(r.deltas[part]), axis=0)
        cands[:, r.obj] += r.deltas[part]
        cands[:, r.obj, 2] = scenes[r.problem].problem.table_height
        return cands

    def settle_parts(todo, part):
        if not todo:
            return []
        outs = settle.settle_scenes(
            [scenes[r.problem] for r in todo], [candidates(r, part) for r in todo],
            settle_config, moved=[np.full(len(r.deltas[part]), r.obj) for r in todo],
            current_positions=[positions[r.problem] for r in todo])
        return [(np.asarray(o.valid, bool), o.reason_names(),
                 np.asarray(o.positions, np.float64)) for o in outs]

    if together:
        return [Verified(*v) for v in settle_parts(requests, slice(None))]
    first = settle_parts(requests, slice(0, 1))
    again = [k for k, r in enumerate(requests) if not first[k][0][0] and len(r.deltas) > 1]
    rest = dict(zip(again, settle_parts([requests[k] for k in again], slice(1, None))))
    verified = []
    for k, r in enumerate(requests):
        valid, reasons, settled = first[k]
        more = len(r.deltas) - 1
        if k in rest:
            valid, reasons = np.concatenate([valid, rest[k][0]]), reasons + rest[k][1]
            settled = np.concatenate([settled, rest[k][2]])
        elif more:
            valid, reasons = np.concatenate([valid, np.zeros(more, bool)]), reasons + [""] * more
            settled = np.concatenate([settled, np.repeat(settled, more, axis=0)])
        verified.append(Verified(valid, reasons, settled))
    return verified


def _apply_teleport(request, out: Verified, positions, budget, failed, steps, failure, trace):
    """Problem `request.problem`'s state and counters after its verified teleport: the
    delta if valid, else the first valid fallback (one rejection event for the delta
    when there are fallbacks), else a failed execution."""
    i, obj = request.problem, request.obj
    k = 0 if out.valid[0] else None
    if k is None and len(out.valid) > 1:
        trace.events.append(f"rejected:{out.reasons[0]}")  # one failure per call
        k = int(np.argmax(out.valid[1:])) + 1 if out.valid[1:].any() else None
    if k is not None:
        positions[i] = np.asarray(out.positions[k], np.float64)
        budget[i] -= 1
        steps[i] += 1
        trace.positions.append(positions[i].copy())
        trace.moved.append(obj)
        trace.events.append("moved")
    else:
        failed[i] += 1
        failure[i] = "physics_invalid_placement"
        trace.events.append(f"rejected:{out.reasons[1 if len(out.valid) > 1 else 0]}")


def _placements(result, slot, obj, observation):
    """Where problem `slot`'s planned action may put object `obj` (observed frame, m):
    (points f64[1+K,3], mask bool[1+K], cost f64[1+K], centroid f64[3]).

    The first point is the object's observed centroid moved by the planned delta (cost -1,
    so tried first); then the planner's placement points, in its cost order.
    """
    centroids = observation.centroids  # a method or a property, as nerp_jax.types has it
    centroid = np.asarray(centroids() if callable(centroids) else centroids, np.float64)[obj]
    points = np.concatenate([(centroid + np.asarray(result.delta[slot], np.float64))[None],
                             np.asarray(result.placement_points[slot], np.float64)])
    mask = np.concatenate([[True], np.asarray(result.placement_mask[slot], bool)])
    cost = np.concatenate([[-1.0], np.asarray(result.cost_map[slot], np.float64)])
    points[~mask] = 0.0
    return points, mask, cost, centroid


class PandaRequest(NamedTuple):
    """One planned action for the Panda executor (world frame, m)."""

    problem: int  # index of the problem in the loop
    obj: int  # the object to move
    points: np.ndarray  # f64[1+K,3] placements: the planned delta first, then the planner's
    mask: np.ndarray  # bool[1+K] valid placements
    cost: np.ndarray  # f64[1+K] cost of each placement, lowest tried first
    centroid: np.ndarray  # f64[3] the object's observed centroid (reference of the points)


def _execute_panda(requests, scenes, positions, budget, failed, steps, failure, traces,
                   config, plan_rows: int = 1):
    """The Panda executes the planned actions `requests` (PandaRequest) of several problems
    in one call (envs.robot.executor.execute_many: one MJX rollout for all): the delta first, then
    the placement points (`_placements`). `plan_rows` is the plan call's padded batch size.
    Returns, per request, whether the execution moved anything (a success, or a failure
    that left an object elsewhere)."""
    problems_of = [r.problem for r in requests]
    # the plan call's rollout shape (MJX compiles once per shape: few, as for the planner)
    panda = config.panda_config()
    exec_config = dataclasses.replace(panda, min_rows=max(panda.min_rows, plan_rows))
    outs = panda_executor.execute_many(
        [scenes[i] for i in problems_of], [positions[i] for i in problems_of],
        [r.obj for r in requests],
        [r.points for r in requests], [r.mask for r in requests], [r.cost for r in requests],
        exec_config, references=[r.centroid for r in requests])
    return [_apply_execution(r.problem, r.obj, out, scenes[r.problem].problem, positions,
                             budget, failed, steps, failure, traces[r.problem])
            for r, out in zip(requests, outs)]


def _apply_execution(i, obj, out, problem, positions, budget, failed, steps, failure, trace):
    """Problem i's state and counters after the Panda's execution `out` of object `obj`;
    returns whether it moved anything."""
    # The loop's state is positions with the problem's yaws (objects upright, as the
    # teleport protocol keeps them): objects left on the table top (e.g. a dropped one,
    # maybe tipped) stand upright on it at the xy where they ended.
    final = np.array(out.positions, np.float64)
    on_table = np.all(np.abs(final[:, :2] - problem.table_center) <= problem.table_half_extents,
                      axis=1) & (final[:, 2] > problem.table_height - 0.05)
    final[on_table, 2] = problem.table_height
    changed = not np.array_equal(final, positions[i])
    positions[i] = final
    if out.ok:
        budget[i] -= 1
        steps[i] += 1
    else:
        failed[i] += 1
        failure[i] = "physics_invalid_placement"
    moved = bool(out.ok or changed)
    if moved:
        trace.positions.append(positions[i].copy())
        trace.moved.append(obj)
    trace.events.append("moved" if out.ok else f"failed:{out.reason_name}")
    return moved
