"""Model-free baselines of the paper's Results, sharing the planner's search code.

Both use only object alignment and the collision net u_xi (no selector, no proposals, no
goal net), and return the same `PlanResult` as `nerp_jax.plan`:

- Classical (heuristic, parallelized): pick a random object that is away from its goal;
  if u_xi says its goal spot is free, move it there; otherwise move the object blocking
  it (the highest collision score) to storage, sampling B storage spots in parallel and
  rejecting those u_xi says collide. Greedy: one step, no lookahead.
- Classical (random, parallelized): Algorithm 1's search (n_rollouts rollouts to the
  horizon, first action of the least-error rollout) with that heuristic step inside the
  rollouts in place of NeRP's networks.

Storage spots are drawn uniformly in the workspace (`nerp_jax.workspace`): the
`workspace` argument, as `nerp_jax.plan` takes it (the robot knows its table), else the
observed extent of all current and target clouds plus `BaselineConfig.storage_margin`
(5 cm: the baselines' own margin, which replaces `search.storage.margin`).
Spots beyond the workspace's reach are not free; spots overlapping another object's
target cloud (by u_xi) are avoided while others exist.
The heuristic is memoryless (it re-picks an object each call), which suits replanning.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import jax
import jax.numpy as jnp

from nerp_jax import validate
from nerp_jax.collision_check import candidate_collisions, collides_with_others
from nerp_jax.horizon import horizon_steps
from nerp_jax.config import PlanConfig
from nerp_jax.planner import batch_of_one, call_checked
from nerp_jax.search import (PlanProblem, SceneState, StepOutcome, other_slots, prepare,
                             rollout_search, uniform_object_logits)
from nerp_jax.workspace import bounds as workspace_bounds
from nerp_jax.workspace import within_reach
from nerp_jax.types import Observation, PlanResult

BASELINES = ("heuristic", "random")


@dataclass(frozen=True)
class BaselineConfig:
    """Static baseline settings (hashable: a jit static argument)."""

    # shared search settings: sizes (n_rollouts, B storage samples, horizon), rules
    # (tolerances), collision options; its ablations, storage and hand are unused here
    search: PlanConfig = field(default_factory=PlanConfig)
    storage_margin: float = 0.05  # m, growth of the observed extent when no workspace is known (replaces search.storage.margin)
    avoid_goals: bool = True  # prefer storage spots clear of other objects' target clouds

    def __post_init__(self):
        if not isinstance(self.search, PlanConfig):
            raise ValueError("BaselineConfig.search must be a PlanConfig")
        if not self.storage_margin >= 0.0:
            raise ValueError("BaselineConfig.storage_margin must be >= 0")


def heuristic_step(config: BaselineConfig, collision_params, problem: PlanProblem,
                   state: SceneState, key: jax.Array) -> StepOutcome:
    """One classical-heuristic move for one imagined scene (see module docstring)."""
    search = config.search
    num_slots, num_cand = problem.mask.shape[0], search.sizes.num_candidates
    k_object, k_storage, k_pick = jax.random.split(key, 3)
    obj = jax.random.categorical(
        k_object, uniform_object_logits(state, problem, search.rules.goal_tolerance))
    to_goal = problem.target_centroids[obj] - state.centroids[obj]
    to_goal = to_goal.at[2].set(0.0)
    others = other_slots(obj, num_slots)
    hit, prob = candidate_collisions(
        search, collision_params, state.points[obj], state.centroids[obj], problem.radius[obj],
        to_goal[None], state.points[others], state.centroids[others], problem.radius[others],
        problem.mask[others])
    blocked = hit[0].any() if num_slots > 1 else jnp.bool_(False)
    blocker = others[jnp.argmax(jnp.where(hit[0], prob[0], -1.0))] if num_slots > 1 else obj
    mover = jnp.where(blocked, blocker, obj)

    lo, hi = workspace_bounds(problem.workspace)
    spots = jax.random.uniform(k_storage, (num_cand, 2), minval=lo, maxval=hi)
    storage = jnp.concatenate(
        [spots - state.centroids[mover, :2], jnp.zeros((num_cand, 1))], axis=-1)
    free = (~collides_with_others(search, collision_params, problem, state, mover, storage)
            & within_reach(problem.workspace, spots))
    pool = free
    if config.avoid_goals:
        rest = other_slots(mover, num_slots)
        on_goal, _ = candidate_collisions(
            search, collision_params, state.points[mover], state.centroids[mover],
            problem.radius[mover], storage, problem.target_points[rest],
            problem.target_centroids[rest], problem.radius[rest], problem.mask[rest])
        clear = free & ~on_goal.any(-1)
        pool = jnp.where(clear.any(), clear, free)
    pick = jnp.argmax(jnp.where(pool, jax.random.gumbel(k_pick, (num_cand,)), -jnp.inf))
    goal_only = jnp.arange(num_cand) == 0
    return StepOutcome(
        object=mover.astype(jnp.int32),
        deltas=jnp.where(blocked, storage, jnp.broadcast_to(to_goal, (num_cand, 3))),
        free=jnp.where(blocked, free, goal_only),
        choice=jnp.where(blocked, pick, 0).astype(jnp.int32),
        goal_free=~blocked,
    )


def baseline_core(params, current: Observation, target: Observation, key: jax.Array,
                  horizon: jax.Array, avoid: jax.Array, config: BaselineConfig, kind: str,
                  workspace=None) -> PlanResult:
    """Jit side of the baselines for one validated problem (no host checks); workspace:
    None or f32[6] (m, `nerp_jax.workspace`)."""
    search = config.search  # its storage margin is the baselines' own (explicit here)
    search = search.replace(storage=replace(search.storage, margin=config.storage_margin))
    if kind == "heuristic":  # greedy: one rollout of one step
        search = search.replace(sizes=replace(search.sizes, n_rollouts=1))
        horizon = jnp.int32(1)
    problem, state0, perm = prepare(current, target, search, avoid, workspace)
    step = functools.partial(heuristic_step, replace(config, search=search),
                             params["collision"])
    return rollout_search(step, search, problem, state0, key, horizon, perm)


def _baseline_many(params, current, target, keys, horizons, avoid, workspace, config, kind):
    """The one baseline program: `baseline_core` vmapped over M problems."""
    def core(params, current, target, key, horizon, avoid, workspace):
        return baseline_core(params, current, target, key, horizon, avoid, config, kind,
                             workspace)

    return jax.vmap(core, in_axes=(None, 0, 0, 0, 0, 0, 0))(params, current, target, keys,
                                                           horizons, avoid, workspace)


def _baseline_one(params, current, target, key, horizon, avoid, workspace, config, kind):
    """`_baseline_many` on a batch of 1 (unbatched inputs and result)."""
    return batch_of_one(_baseline_many, params, current, target, key, horizon, avoid,
                        workspace, config=config, kind=kind)


_baseline_jit = jax.jit(_baseline_one, static_argnames=("config", "kind"))
_baseline_batch_jit = jax.jit(_baseline_many, static_argnames=("config", "kind"))


def _check(kind, params, current, target, config, batched):
    if kind not in BASELINES:
        raise ValueError(f"kind must be one of {BASELINES}, got {kind!r}")
    if not isinstance(config, BaselineConfig):
        raise ValueError(f"config must be a BaselineConfig, got {type(config).__name__}")
    validate.check_params(params, required=("collision",))
    return validate.check_observation_pair(
        current, target, config.search.sizes.max_objects,
        aligned=not config.search.rules.align_objects, batched=batched)


def plan_baseline(kind: str, params, current: Observation, target: Observation,
                  key: jax.Array, config: BaselineConfig = BaselineConfig(),
                  horizon: int | None = None, avoid=None, workspace=None) -> PlanResult:
    """Next action of a model-free baseline for one scene.

    Args:
      kind: "heuristic" (greedy, parallel storage sampling) or "random" (Algorithm 1's
        rollout search over heuristic steps with random object choices).
      params: dict with a "collision" tree (u_xi); "core" is not used.
      current, target: Observations, points f32[N,P,3] (m); aligned inside unless
        config.search.rules.align_objects is off.
      key: PRNG key. config: static BaselineConfig. horizon: steps (random only; None:
        the search config's rule). avoid: None or bool[N], objects the action must not
        select (as `nerp_jax.plan`; the heuristic may still move one as a blocker).
        workspace: None, f32[4] or f32[6] (x_min, x_max, y_min, y_max[, reach_min, reach_max]; m), the table as
        `nerp_jax.plan` takes it.

    Returns:
      PlanResult as from `nerp_jax.plan`. Raises ValueError on bad input.
    """
    current, target = _check(kind, params, current, target, config, batched=False)
    key = validate.check_key(key)
    steps = horizon_steps(config.search.sizes.horizon_mode, current.num_slots)
    horizon = jnp.int32(validate.check_horizon(horizon, steps))
    avoid = jnp.asarray(validate.check_avoid(avoid, current.num_slots))
    workspace = validate.check_workspace(workspace)
    return call_checked(_baseline_jit, params, current, target, key, horizon, avoid,
                        workspace, config=config, kind=kind)


def plan_baseline_batch(kind: str, params, current: Observation, target: Observation,
                        keys: jax.Array, config: BaselineConfig = BaselineConfig(),
                        horizon=None, avoid=None, workspace=None) -> PlanResult:
    """`plan_baseline` for M problems (points f32[M,N,P,3]) with M keys (avoid: None or
    bool[M, N]; workspace: None, f32[4 or 6] or f32[M, 4 or 6]); vmapped core."""
    current, target = _check(kind, params, current, target, config, batched=True)
    num = current.points.shape[0]
    keys = validate.check_key(keys, batch_size=num)
    horizons = validate.check_horizons(
        horizon, num, horizon_steps(config.search.sizes.horizon_mode, current.num_slots))
    avoid = jnp.asarray(validate.check_avoid(avoid, current.num_slots, batch_size=num))
    workspace = validate.check_workspace(workspace, batch_size=num)
    return call_checked(_baseline_batch_jit, params, current, target, keys,
                        jnp.asarray(horizons, jnp.int32), avoid, workspace, config=config,
                        kind=kind)


def heuristic_plan(params, current, target, key, config: BaselineConfig = BaselineConfig(),
                   workspace=None):
    """Classical (heuristic, parallelized): `plan_baseline("heuristic", ...)`."""
    return plan_baseline("heuristic", params, current, target, key, config,
                         workspace=workspace)


def random_plan(params, current, target, key, config: BaselineConfig = BaselineConfig(),
                horizon: int | None = None, workspace=None):
    """Classical (random, parallelized): `plan_baseline("random", ...)`."""
    return plan_baseline("random", params, current, target, key, config, horizon,
                         workspace=workspace)
