"""The closed loop's executors: what becomes of a planned action, behind one protocol.

An `Executor` runs the planned actions of one plan call together (`execute`) and records
their outcomes for all the call's problems at once, returning the new EpisodeBatch:

- `Teleport` (the paper's protocol): the chosen object is translated by the planned delta
  on the table top and the physics settles the scene (envs.physics.settle); a rejected
  delta falls back to the planner's next placement points in cost order
  (`placement_fallbacks`). The candidates of one call are verified together
  (`verify_teleports`), each settling alone, so the verdicts do not depend on the batch.
- `Panda`: the simulated Panda executes the action (envs.robot.executor.execute_many: one
  MJX rollout for all actions on that backend), trying the delta first, then the
  placement points, grasping from the clouds of the observation the plan was made from.

This is the closed loop's one door to envs.physics.settle and envs.robot.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Protocol, Sequence

import numpy as np

from envs.physics import settle
from envs.robot import executor as panda_executor
from eval.loop import episode
from eval.loop.episode import EpisodeBatch
from eval.loop.loop_config import ClosedLoopConfig


class Action(NamedTuple):
    """Problem `problem`'s planned action of one plan call (observed frame, m)."""

    problem: int  # row of the problem in the EpisodeBatch
    obj: int  # the object to move
    delta: np.ndarray  # f64[3] the planned translation
    points: np.ndarray  # f64[1+K,3] placements: centroid + delta first, then the planner's
    mask: np.ndarray  # bool[1+K] valid placements
    cost: np.ndarray  # f64[1+K] cost of each placement, lowest tried first
    centroid: np.ndarray  # f64[3] the object's observed centroid (reference of the points)
    clouds: np.ndarray  # f32[N,P,3] the observation's clouds (the Panda grasps from them)
    cloud_mask: np.ndarray  # bool[N] their valid slots


def action(problem: int, result, slot: int, observation) -> Action:
    """The Action of plan row `slot` of `result` (a nerp_jax.types.PlanResult of numpy
    arrays) for problem `problem`, whose current nerp_jax.types.Observation `observation`
    it was planned from: the first placement is the observed centroid moved by the delta
    (cost -1, tried first); the observation's clouds go with it."""
    obj = int(result.object[slot])
    centroid = np.asarray(observation.centroids(), np.float64)[obj]
    delta = np.asarray(result.delta[slot], np.float64)
    points = np.concatenate([(centroid + delta)[None],
                             np.asarray(result.placement_points[slot], np.float64)])
    mask = np.concatenate([[True], np.asarray(result.placement_mask[slot], bool)])
    cost = np.concatenate([[-1.0], np.asarray(result.cost_map[slot], np.float64)])
    points[~mask] = 0.0
    return Action(problem, obj, delta, points, mask, cost, centroid,
                  np.asarray(observation.points), np.asarray(observation.mask, bool))


class Executor(Protocol):
    """Runs the planned actions of one plan call."""

    def execute(self, batch: EpisodeBatch, actions: Sequence[Action], plan_rows: int
                ) -> EpisodeBatch:
        """`batch` after running `actions` (one per problem) of a plan call of
        `plan_rows` padded rows."""


class TeleportRequest(NamedTuple):
    """One planned teleport: the planned delta first, then its fallbacks (m)."""

    problem: int  # row of the problem in the EpisodeBatch
    obj: int  # the object to move
    deltas: np.ndarray  # f64[1+F,3] translations of the object: the delta, then F fallbacks


class Verified(NamedTuple):
    """The settle outcome of a TeleportRequest's candidates (unverified ones invalid)."""

    valid: np.ndarray  # bool[1+F]
    reasons: list  # 1+F reason names ("" where not verified)
    positions: np.ndarray  # f64[1+F,n,3] settled positions


class Teleport:
    """The paper's protocol: teleport the object, settle, keep the result if valid."""

    def __init__(self, scenes: Sequence, config: ClosedLoopConfig, backend: str,
                 together: bool | None = None):
        self.scenes = list(scenes)  # the problems' scenes, by batch row
        self.settle_config = config.settle_config(backend)  # the settles, on the resolved backend
        self.fallbacks = config.placement_fallbacks  # placement points tried after a rejected delta
        self.together = backend == "mjx" if together is None else together  # one settle call for every candidate

    def candidates(self, action: Action) -> TeleportRequest:
        """The teleports to try for `action`: its delta, then its placement fallbacks."""
        deltas = [action.delta[None]]
        if self.fallbacks:
            fallback = action.points[action.mask][1:] - action.centroid  # in cost order
            fallback = fallback[np.linalg.norm(fallback - action.delta, axis=1) > 1e-3]
            deltas.append(fallback[: self.fallbacks])
        return TeleportRequest(action.problem, action.obj, np.concatenate(deltas))

    def execute(self, batch, actions, plan_rows=1):
        requests = [self.candidates(a) for a in actions]
        return apply_teleports(batch, requests, verify_teleports(
            requests, self.scenes, batch, self.settle_config, self.together))


def verify_teleports(requests: Sequence[TeleportRequest], scenes: Sequence,
                     batch: EpisodeBatch, settle_config, together: bool) -> list[Verified]:
    """Settles the candidates of TeleportRequests of several problems together.

    Each request's object is translated by each of its deltas on the table top of its
    problem (scenes[problem], from the batch's positions). together: one settle_scenes
    call for every candidate; else (C, which pays per candidate) one call for the planned
    deltas, one for the fallbacks of the requests whose delta was rejected. Either way
    each candidate settles alone: the same verdicts.
    """
    def candidates(r, part):
        current = episode.row_positions(batch, r.problem)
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
            current_positions=[episode.row_positions(batch, r.problem) for r in todo])
        return [(np.asarray(o.valid, bool), o.reason_names(),
                 np.asarray(o.positions, np.float64)) for o in outs]

    if together:
        return [Verified(*v) for v in settle_parts(requests, slice(None))]
    first = settle_parts(requests, slice(0, 1))
    again = [k for k, r in enumerate(requests) if not first[k][0][0] and len(r.deltas) > 1]
    rest = dict(zip(again, settle_parts([requests[k] for k in again], slice(1, None))))
    return [_joined(first[k], rest.get(k), len(r.deltas) - 1) for k, r in enumerate(requests)]


def _joined(first, rest, more: int) -> Verified:
    """The Verified of a request from its delta's verdict `first` and its `more` fallbacks'
    (`rest`; None: not verified, so invalid)."""
    valid, reasons, settled = first
    if rest is not None:
        return Verified(np.concatenate([valid, rest[0]]), reasons + rest[1],
                        np.concatenate([settled, rest[2]]))
    if more:
        return Verified(np.concatenate([valid, np.zeros(more, bool)]), reasons + [""] * more,
                        np.concatenate([settled, np.repeat(settled, more, axis=0)]))
    return Verified(valid, reasons, settled)


def apply_teleports(batch: EpisodeBatch, requests: Sequence[TeleportRequest],
                    outs: Sequence[Verified]) -> EpisodeBatch:
    """The batch after verified teleports: each request's delta if valid, else its first
    valid fallback (one rejection event for the delta when there are fallbacks), else a
    failed execution."""
    problems = np.array([r.problem for r in requests], np.int64)
    retried = np.array([not o.valid[0] and len(o.valid) > 1 for o in outs], bool)
    # the first valid candidate: the delta, else a fallback in cost order (-1: none)
    kept = np.array([int(np.argmax(o.valid)) if o.valid.any() else -1 for o in outs], np.int64)
    ok = kept >= 0
    batch = episode.log(batch, problems[retried],  # one failure per call
                        [f"rejected:{o.reasons[0]}" for o in _pick(outs, retried)])
    batch = episode.executed(batch, problems[ok],
                             [o.positions[k] for o, k in zip(_pick(outs, ok), kept[ok])],
                             [r.obj for r in _pick(requests, ok)])
    return episode.rejected(batch, problems[~ok],
                            [f"rejected:{o.reasons[min(len(o.valid), 2) - 1]}"
                             for o in _pick(outs, ~ok)])


def _pick(items: Sequence, keep: np.ndarray) -> list:
    """The items whose entry of bool `keep` is set."""
    return [item for item, k in zip(items, keep) if k]


class Panda:
    """The simulated Panda executes the action (grasp, carry, place, release, settle)."""

    def __init__(self, scenes: Sequence, config: ClosedLoopConfig, backend: str):
        self.scenes = list(scenes)  # the problems' scenes, by batch row
        self.config = config.panda_config(backend)  # the executor, on the resolved backend
        self.avoid_failed = config.avoid_failed_objects  # avoid an object whose execution moved nothing

    def execute(self, batch, actions, plan_rows=1):
        # the plan call's rollout shape (MJX compiles once per shape: few, as for the planner)
        config = dataclasses.replace(self.config, min_rows=max(self.config.min_rows, plan_rows))
        outs = panda_executor.execute_many(
            [self.scenes[r.problem] for r in actions],
            [episode.row_positions(batch, r.problem) for r in actions],
            [r.obj for r in actions], [r.points for r in actions],
            [r.mask for r in actions], [r.cost for r in actions], config,
            references=[r.centroid for r in actions], clouds=[r.clouds for r in actions],
            cloud_masks=[r.cloud_mask for r in actions])
        batch, moved = apply_executions(batch, actions, outs,
                                        [self.scenes[r.problem].problem for r in actions])
        problems = np.array([r.problem for r in actions], np.int64)
        batch = episode.set_rows(batch, problems[moved], avoid=False)
        if self.avoid_failed:  # avoid the object whose execution moved nothing
            avoid = batch.avoid[problems[~moved]]
            avoid[np.arange(len(avoid)),
                  np.array([r.obj for r in _pick(actions, ~moved)], np.int64)] = True
            batch = episode.set_rows(batch, problems[~moved], avoid=avoid)
        return batch


def apply_executions(batch: EpisodeBatch, actions: Sequence[Action], outs, problems
                     ) -> tuple[EpisodeBatch, np.ndarray]:
    """The batch after the Panda's executions `outs` of `actions` in `problems`, and
    bool[k] whether each moved anything (a success, or a failure that left an object
    elsewhere)."""
    finals = [_upright(out.positions, problem) for out, problem in zip(outs, problems)]
    rows = np.array([a.problem for a in actions], np.int64)
    changed = np.array([not np.array_equal(f, episode.row_positions(batch, m))
                        for f, m in zip(finals, rows)], bool)
    ok = np.array([bool(out.ok) for out in outs], bool)
    batch = episode.executed(batch, rows[ok], _pick(finals, ok),
                             [a.obj for a in _pick(actions, ok)])
    batch = episode.set_rows(batch, rows[~ok], positions=_pick(finals, ~ok))
    # A failed execution (a refused grasp or path, an object dropped) costs one of the
    # tolerated failures; it names the episode's cause only if they run out: an episode
    # that goes on and spends its budget failed on that (eval.loop.step).
    batch = episode.rejected(
        batch, rows[~ok], [f"failed:{o.reason_name}" for o in _pick(outs, ~ok)],
        moved=[a.obj if c else None for a, c in zip(_pick(actions, ~ok), changed[~ok])],
        named=False)
    return batch, ok | changed


def _upright(positions, problem) -> np.ndarray:
    """f64[n,3] the positions an execution left, as the loop keeps them: with the
    problem's yaws (objects upright, as the teleport protocol keeps them), so objects
    left on the table top (e.g. a dropped one, maybe tipped) stand upright on it at the
    xy where they ended."""
    final = np.array(positions, np.float64)
    on_table = np.all(np.abs(final[:, :2] - problem.table_center) <= problem.table_half_extents,
                      axis=1) & (final[:, 2] > problem.table_height - 0.05)
    final[on_table, 2] = problem.table_height
    return final


def make(config: ClosedLoopConfig, scenes: Sequence, backend: str) -> Executor:
    """The executor `config.executor` names, over `scenes`, on the resolved `backend`."""
    if config.executor == "panda":
        return Panda(scenes, config, backend)
    return Teleport(scenes, config, backend)
