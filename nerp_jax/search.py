"""Algorithm 1's rollout search, shared by NeRP and the model-free baselines.

`rollout_search` imagines `n_rollouts` stochastic rollouts of a step function to the
horizon and returns the first action of the rollout with the least error. A step function
(`StepFn`) decides one imagined move of one rollout; NeRP's is `nerp_step.nerp_step`, the
baselines' are in `baselines`.

Shapes are static: the horizon is a `lax.scan` over the largest horizon the N slots allow
(`horizon.horizon_steps`), steps beyond the problem's own horizon are masked (and skipped
by a `lax.cond` when no rollout is active); the rollouts are vmapped inside each scan step.

Decisions where the paper is silent:
- A rollout's score is the least over its active steps t = 1, 2, ... of the error after
  step t plus `step_cost` x t plus the step function's penalty of that scene (NeRP's:
  `blocked_goal_cost` per pending goal another cloud covers; 0: the paper's least error;
  ties: the one reached first),
  so of two rollouts that reach the goals the shorter wins; a rollout whose first step
  has no collision-free candidate is never chosen.
- An imagined step with no collision-free candidate leaves the scene unchanged; once every
  object is within `goal_tolerance` of its target the rollout stops moving.
- `goal_snap_radius`: when a chosen move (the first one, and every imagined one) lands
  within that distance of the object's target centroid, it becomes exactly the move to
  the target centroid, if that move passes the step's checks (`StepOutcome.goal_free`:
  NeRP's u_xi and hand check), so the rollouts imagine the placements that are executed.
- Placements X_B are the centroids of the moved cloud for the collision-free candidates
  of the chosen first step within `placement_radius` of p_best, sorted by cost (slot 0 is
  p_best with cost 0), padded to K with `placement_mask` False and cost inf.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from nerp_jax import workspace as ws
from nerp_jax.alignment import align
from nerp_jax.graph import node_features
from nerp_jax.horizon import horizon_steps
from nerp_jax.types import Observation, PlanResult



@struct.dataclass
class PlanProblem:
    """Constant arrays of one aligned problem (jit side)."""

    target_points: jax.Array  # f32[N,P,3] target clouds, aligned to current
    target_centroids: jax.Array  # f32[N,3]
    mask: jax.Array  # bool[N] valid objects
    radius: jax.Array  # f32[N] bounding-sphere radius of each object about its centroid
    pickable: jax.Array  # bool[N] objects the imagined step may select (see `prepare`)
    workspace: jax.Array  # f32[6] x_min, x_max, y_min, y_max, reach_min, reach_max (m) where objects may go (nerp_jax.workspace)


@struct.dataclass
class SceneState:
    """One imagined scene: the clouds and graph-vertex positions of the N slots."""

    points: jax.Array  # f32[N,P,3]
    centroids: jax.Array  # f32[N,3]

    def move(self, obj: jax.Array, delta: jax.Array) -> "SceneState":
        """Translates object `obj` (int32[]) by `delta` (f32[3], m)."""
        shift = jnp.where((jnp.arange(self.centroids.shape[0]) == obj)[:, None], delta, 0.0)
        return SceneState(points=self.points + shift[:, None, :], centroids=self.centroids + shift)


@struct.dataclass
class StepOutcome:
    """What one imagined step decided."""

    object: jax.Array  # int32[] moved object
    deltas: jax.Array  # f32[B,3] candidate translations
    free: jax.Array  # bool[B] collision-free candidates
    choice: jax.Array  # int32[] index of the chosen candidate (meaningful if any free)
    goal_free: jax.Array  # bool[] the exact move of `object` to its target passes the step's
    # checks that the candidates passed (the goal snap may take it); True if not checked


StepFn = Callable[[PlanProblem, SceneState, jax.Array], StepOutcome]


def prepare(current: Observation, target: Observation, config, avoid=None,
            workspace=None) -> tuple:
    """Aligns and packs one problem: returns (PlanProblem, SceneState, perm int32[N]).

    avoid: bool[N] (slots of current) objects the first action must not move, e.g. ones
    the robot just failed to pick; `pickable` excludes them unless that leaves no valid
    object. `rollout_search` applies it to the first imagined step only.
    workspace: f32[4] or f32[6] (x_min, x_max, y_min, y_max[, reach_min, reach_max], m)
    or None: the observed extent grown by `config.storage.margin` (`nerp_jax.workspace`).
    """
    num_slots = current.num_slots
    if config.rules.align_objects:
        perm = align(current, target,
                     lookalike_tolerance=config.rules.lookalike_tolerance).astype(jnp.int32)
        target = target.permute(perm)
    else:
        perm = jnp.arange(num_slots, dtype=jnp.int32)
    nodes = node_features(current, target)
    mask = current.mask & target.mask
    centroids = nodes[:, :3]
    spread = jnp.linalg.norm(current.points - centroids[:, None, :], axis=-1).max(-1)
    allowed = mask if avoid is None else mask & ~avoid
    problem = PlanProblem(
        target_points=jnp.where(mask[:, None, None], target.points, 0.0),
        target_centroids=nodes[:, 3:],
        mask=mask,
        radius=jnp.where(mask, spread, 0.0),
        pickable=jnp.where(allowed.any(), allowed, mask),
        workspace=ws.resolve(workspace, config.storage.margin, current.points,
                             target.points, mask),
    )
    return problem, SceneState(points=current.points, centroids=centroids), perm


def goal_distances(state: SceneState, problem: PlanProblem, planar: bool = False) -> jax.Array:
    """f32[N] ||V_now_k - V_target_k|| (m), over x and y alone where `planar`; 0 for
    padding."""
    offset = state.centroids - problem.target_centroids
    dist = jnp.linalg.norm(offset[..., :2] if planar else offset, axis=-1)
    return jnp.where(problem.mask, dist, 0.0)


def scene_error(state: SceneState, problem: PlanProblem) -> jax.Array:
    """f32[] e = sum_k ||V_now_k - V_target_k|| over valid objects (m)."""
    return goal_distances(state, problem).sum()


def rollout_error(config, state: SceneState, problem: PlanProblem) -> jax.Array:
    """f32[] the error a rollout is scored by (m): `scene_error` with each object's
    distance capped at `rules.error_cap` (0: uncapped, Algorithm 1), so an object counts
    the same wherever it stands away from its goal and only a move onto the goal gains."""
    dist = goal_distances(state, problem)
    if config.rules.error_cap > 0.0:
        dist = jnp.minimum(dist, config.rules.error_cap)
    return dist.sum()


def away_from_goal(state: SceneState, problem: PlanProblem, tolerance: float,
                   planar: bool = False) -> jax.Array:
    """bool[N] valid objects farther than `tolerance` (m) from their targets (in the plane
    where `planar`: `rules.planar_goal`)."""
    return problem.mask & (goal_distances(state, problem, planar) > tolerance)


def uniform_object_logits(state: SceneState, problem: PlanProblem, tolerance: float,
                          planar: bool = False):
    """f32[N] log-weights uniform over the pickable objects away from goal (all pickable
    ones if none is)."""
    away = away_from_goal(state, problem, tolerance, planar) & problem.pickable
    pick = jnp.where(away.any(), away, problem.pickable)
    return jnp.where(pick, 0.0, -jnp.inf)


def goal_delta(config, problem: PlanProblem, state: SceneState, obj: jax.Array) -> jax.Array:
    """f32[3] the move of object `obj` onto its target centroid (z 0 with planar deltas)."""
    to_goal = problem.target_centroids[obj] - state.centroids[obj]
    return to_goal.at[2].set(0.0)


def snap_to_goal(config, problem: PlanProblem, state: SceneState, obj: jax.Array,
                 delta: jax.Array, goal_free: jax.Array) -> jax.Array:
    """f32[3] `delta` of object `obj`, or the exact `goal_delta` where delta lands within
    `goal_snap_radius` of it and `goal_free` (bool[]) says that move passed the checks."""
    if config.rules.goal_snap_radius <= 0.0:
        return delta
    to_goal = goal_delta(config, problem, state, obj)
    near = jnp.linalg.norm(delta - to_goal) <= config.rules.goal_snap_radius
    return jnp.where(near & goal_free, to_goal, delta)


def other_slots(obj: jax.Array, num_slots: int) -> jax.Array:
    """int32[N-1] every slot index except `obj`, in increasing order."""
    idx = jnp.arange(num_slots - 1, dtype=jnp.int32)
    return idx + (idx >= obj)


def _no_outcome(lead: tuple[int, ...], num_cand: int) -> StepOutcome:
    return StepOutcome(
        object=jnp.zeros(lead, jnp.int32),
        deltas=jnp.zeros(lead + (num_cand, 3), jnp.float32),
        free=jnp.zeros(lead + (num_cand,), bool),
        choice=jnp.zeros(lead, jnp.int32),
        goal_free=jnp.zeros(lead, bool),
    )


def _imagine(step_fn: StepFn, config, problems: PlanProblem, states0: SceneState,
             keys: jax.Array, horizons: jax.Array, penalty_fn=None):
    """The imagined rollouts of M problems in lockstep.

    problems, states0: leading axis M; keys: M keys; horizons int32[M] (0: the rule);
    penalty_fn: (SceneState, PlanProblem) -> f32[] a cost (m) of a scene added to its
    error when rollouts are scored (None: none).
    Returns (first StepOutcome [M, R, ...], step errors f32[M, R, T], penalties
    f32[M, R, T], active bool[M, R, T]).
    Each step runs the rollouts of all M problems at once (vmapped), and a step in which
    no rollout of any problem is active is skipped (`lax.cond`).
    """
    num_slots, num_rollouts = problems.mask.shape[-1], config.sizes.n_rollouts
    num_problems = problems.mask.shape[0]
    steps = horizon_steps(config.sizes.horizon_mode, num_slots)
    counts = problems.mask.sum(-1).astype(jnp.int32)
    horizons = jnp.where(horizons > 0, horizons, horizon_steps(config.sizes.horizon_mode, counts))
    tol, planar = config.rules.goal_tolerance, config.rules.planar_goal
    keys = jax.vmap(lambda k: jax.random.split(k, num_rollouts))(keys)  # [M, R]
    states = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x[:, None], (num_problems, num_rollouts) + x.shape[1:]),
        states0)
    per_rollout = lambda fn: jax.vmap(jax.vmap(fn, in_axes=(0, None)))  # noqa: E731

    def body(states, t):
        finished = per_rollout(lambda s, p: ~away_from_goal(s, p, tol, planar).any())(
            states, problems)
        active = (t < horizons[:, None]) & ~finished  # [M, R]
        # `pickable` restricts the first step only; later steps may pick any object.
        step_problems = problems.replace(
            pickable=jnp.where(t == 0, problems.pickable, problems.mask))

        def run(s):
            one = lambda p, sp, kp: jax.vmap(  # noqa: E731
                lambda si, ki: step_fn(p, si, jax.random.fold_in(ki, t)))(sp, kp)
            return jax.vmap(one)(step_problems, s, keys)

        outs = jax.lax.cond(active.any(), run,
                            lambda s: _no_outcome((num_problems, num_rollouts),
                                                  config.sizes.num_candidates), states)
        moves = active & outs.free.any(-1)
        chosen = jnp.take_along_axis(outs.deltas, outs.choice[..., None, None], axis=-2)
        snap = jax.vmap(jax.vmap(functools.partial(snap_to_goal, config),
                                 in_axes=(None, 0, 0, 0, 0)))
        chosen = snap(problems, states, outs.object, chosen[..., 0, :], outs.goal_free)
        chosen = jnp.where(moves[..., None], chosen, 0.0)
        new = jax.vmap(jax.vmap(SceneState.move))(states, outs.object, chosen)
        errors = per_rollout(functools.partial(rollout_error, config))(new, problems)
        penalties = (jnp.zeros_like(errors) if penalty_fn is None
                     else per_rollout(penalty_fn)(new, problems))
        return new, (outs, errors, penalties, active)

    _, (outs, errors, penalties, active) = jax.lax.scan(body, states, jnp.arange(steps))
    first = jax.tree_util.tree_map(lambda x: x[0], outs)  # step 0 of every rollout
    last = lambda x: jnp.moveaxis(x, 0, -1)  # noqa: E731
    return first, last(errors), last(penalties), last(active)


def _first_action(config, problem: PlanProblem, state0: SceneState, first: StepOutcome,
                  step_errors: jax.Array, penalties: jax.Array, active: jax.Array,
                  perm: jax.Array) -> PlanResult:
    """The first action of one problem's best rollout (first [R, ...], errors and
    penalties [R, T])."""
    steps = step_errors.shape[-1]
    tol = config.rules.goal_tolerance
    num_cand = config.sizes.num_candidates
    step_errors = jnp.where(active, step_errors, jnp.inf)  # [R, T]
    costed = step_errors + penalties + config.rules.step_cost * jnp.arange(1, steps + 1)
    first_free = first.free.any(-1)
    score = jnp.where(first_free, costed.min(-1), jnp.inf)
    first_best = jnp.argmin(costed, axis=-1)
    best = jnp.argmin(jnp.where(score == score.min(), first_best, steps + 1))

    error0 = rollout_error(config, state0, problem)
    done = ~away_from_goal(state0, problem, tol, config.rules.planar_goal).any()
    no_free = ~first_free.any() & ~done
    obj = first.object[best]
    deltas = first.deltas[best]
    free = first.free[best] & ~no_free & ~done
    delta = snap_to_goal(config, problem, state0, obj, deltas[first.choice[best]],
                         first.goal_free[best])
    delta = jnp.where(free.any(), delta, 0.0)
    centres = state0.centroids[obj] + deltas
    dist = jnp.linalg.norm(centres - (state0.centroids[obj] + delta), axis=-1)
    in_ball = free & (dist <= config.rules.placement_radius)
    cost = jnp.where(in_ball, dist, jnp.inf)
    order = jnp.argsort(cost)
    keep = in_ball[order]
    return PlanResult(
        object=jnp.where(done, -1, obj).astype(jnp.int32),
        delta=delta,
        placement_points=jnp.where(keep[:, None], centres[order], 0.0),
        placement_mask=keep,
        cost_map=cost[order],
        predicted_error=jnp.where(done | no_free, error0, step_errors[best, first_best[best]]),
        no_free_candidate=no_free,
        done=done,
        target_order=perm,
        rollout_errors=score,
        outside_workspace=~ws.holds_clouds(problem.workspace, state0.points,
                                           problem.target_points, problem.mask),
    )


def rollout_search_batch(step_fn: StepFn, config, problems: PlanProblem,
                         states0: SceneState, keys: jax.Array, horizons: jax.Array,
                         perms: jax.Array, penalty_fn=None) -> PlanResult:
    """`rollout_search` for M problems (leading axis M on every argument) in lockstep.

    penalty_fn: (SceneState, PlanProblem) -> f32[] m added to an imagined scene's error
    when its rollout is scored (None: the error alone, Algorithm 1).

    Problem m's result equals `rollout_search` on it alone with keys[m]; the imagined
    steps of all problems run together, and a step is skipped only when no rollout of any
    problem is active (a vmap of `rollout_search` could skip none: under vmap its
    `lax.cond` becomes a select).
    """
    first, errors, penalties, active = _imagine(step_fn, config, problems, states0, keys,
                                                horizons, penalty_fn)
    pick = functools.partial(_first_action, config)
    return jax.vmap(pick)(problems, states0, first, errors, penalties, active, perms)


def rollout_search(step_fn: StepFn, config, problem: PlanProblem, state0: SceneState,
                   key: jax.Array, horizon: jax.Array, perm: jax.Array) -> PlanResult:
    """Runs n_rollouts imagined rollouts of `step_fn` and returns the best first action.

    `horizon` int32[] is the number of imagined steps (0: the config's rule).
    """
    batch = lambda tree: jax.tree_util.tree_map(lambda x: x[None], tree)  # noqa: E731
    result = rollout_search_batch(step_fn, config, batch(problem), batch(state0), key[None],
                                  horizon[None], perm[None])
    return jax.tree_util.tree_map(lambda x: x[0], result)
