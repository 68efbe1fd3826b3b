"""The public planner: `plan` and `plan_batch` (NeRP, Algorithm 1; settings in
`nerp_jax.config.PlanConfig`).

`plan` imagines `n_rollouts` stochastic rollouts of the scene to the horizon h. At each
imagined step of each rollout it encodes the aligned scene graph (f_Theta), samples an
object from the selector scores (h_Phi), draws B translations from pi_Omega with dropout
on, moves the object's cloud by each, rejects candidates that u_xi says collide with any
other object, scores the survivors with r_Psi, applies the best one to the graph vertex
and the cloud, and records the error e = sum_k ||V_now_k - V_target_k||. It returns the
first action of the rollout with the least error. The search is
`search.rollout_search_batch`, NeRP's step `nerp_step.nerp_step`.

`plan_batch` is the one planning program; `plan` runs it on a batch of 1. Both are
jitted (the config is static: each distinct config compiles once) and may be called
from a user's own `jax.jit`, `jax.vmap` and `lax.scan`. Input checks: see
`nerp_jax.validate` (static ones raise ValueError at trace time; value ones raise
ValueError eagerly, and under a user's trace reach the caller as a
`jax.errors.JaxRuntimeError` holding the same message).

Decisions where the paper is silent (PlanConfig's `rules` and `storage` sections; each
departure from Algorithm 1 has an off value, `nerp_jax.config.PAPER_SETTINGS`):
- Alignment happens inside `plan` (`rules.align_objects=True`): the target is permuted so that
  its slot k is current slot k, and `PlanResult.object` indexes the caller's *current*
  observation. Pass `rules.align_objects=False` for inputs that are aligned already.
- Deltas are planar by default (z set to 0): objects rest on the table and keep their yaw.
- `rules.goal_snap_radius` (2 cm by default; 0 is the paper): a chosen move (the first, and
  each imagined one) that lands within that distance of the object's target centroid
  becomes exactly the move to it if that move is free, which makes "close to the goal"
  proposals precise enough for a 5 mm success test, and the imagined errors those of the
  moves that will be executed.
- `rules.step_cost` (5 mm per step by default; 0 is the paper): added to a rollout's error per
  imagined step, so that of two rollouts reaching the goals the shorter one is chosen
  (without it, a detour whose imprecise imagined placements end 1 mm closer wins).
- `rules.goal_tolerance` (4 mm): an object whose observed centroid is this close to its target
  is at its goal. `eval.rollout` plans with these same defaults.
- Storage (`storage.samples`, B // 4 by default; 0 is the paper): that many of the B
  candidates are moves to free spots of an occupancy grid of the workspace
  (`nerp_jax.storage`), clear of the other clouds and, where possible, of the pending
  goals, so a plan still finds a move when every goal is taken.
- The workspace (`nerp_jax.workspace`): the `workspace` argument (x_min, x_max, y_min,
  y_max in m, and optionally the hand's reach_min, reach_max from the frame's origin;
  dynamic: any table, one program) if the robot knows its table, else the
  box spanned by the observed current and target clouds grown by `storage.margin` (0: on the
  table whenever the table is an axis-aligned rectangle holding every object). Clouds
  outside the workspace set `PlanResult.outside_workspace` (a warning, not an error).
- Hand check (`rules.hand_check`, on by default; off is the paper's u_xi-only check;
  the hand's geometry is PlanConfig's `hand` section, `nerp_jax.hand.HandGeometry`): a
  move is feasible only if the executor's open fingers fit beside the object at
  the pick and at the placement (`nerp_jax.hand_check`), so a neighbour that blocks the
  fingers at a goal is cleared first.
- Packed tables (`rules.goal_keepout` 2 cm, `rules.blocked_goal_cost` 2 cm, storage
  spots off the pending goals, `rules.storage_off_goals`; `PAPER_SETTINGS` turns them
  off, `nerp_jax.config.NO_PACKED_TABLE_RULES` restores the planner before them): only the exact goal move may land near an object's
  goal, storage spots on a goal still to be filled are taken only when no other
  candidate parks, and a rollout pays for every pending goal another cloud covers
  (`nerp_step`).
"""

from __future__ import annotations

import flax
import jax
import jax.numpy as jnp

from nerp_jax import validate
from nerp_jax.config import PlanConfig
from nerp_jax.horizon import horizon_steps
from nerp_jax.nerp_step import plan_core_batch
from nerp_jax.types import Observation, PlanResult


def device_checks(params, current, target, horizon, config, workspace=None):
    """The value checks of `plan` inside traced code (see `nerp_jax.validate`); returns
    (current, target) with float32 clouds and padding zeroed. `horizon` is int32[...],
    `workspace` None or f32[..., 4]."""
    diag = validate.diagnose(current, target, aligned=not config.rules.align_objects)
    diag.update(validate.diagnose_workspace(workspace))
    diag["params_nonfinite"] = ~validate.params_finite(params)
    max_horizon = horizon_steps(config.sizes.horizon_mode, current.num_slots)
    diag["horizon_range"] = jnp.any((horizon < 0) | (horizon > max_horizon))
    diag["max_horizon"] = jnp.int32(max_horizon)
    validate.raise_on_device(diag)
    return validate.clean_padding(current), validate.clean_padding(target)


def _plan_many(params, current, target, keys, horizons, avoid, workspace, config, checked):
    """The one planning program: M problems (leading axis M on every input but params)."""
    if checked:
        current, target = device_checks(params, current, target, horizons, config, workspace)
    return plan_core_batch(params, current, target, keys, horizons, avoid, config, workspace)


def batch_of_one(many, params, *inputs, **static):
    """`many(params, *inputs, **static)` on a batch of 1: every input gets a leading axis
    of length 1 (None stays None) and the result loses it."""
    batch = jax.tree_util.tree_map(lambda x: x[None], inputs)
    result = many(params, *batch, **static)
    return jax.tree_util.tree_map(lambda x: x[0], result)


def _plan_one(params, current, target, key, horizon, avoid, workspace, config, checked):
    """`_plan_many` on a batch of 1 (unbatched inputs and result). The device checks run
    on the unbatched inputs, so their messages index the objects as the eager ones do."""
    if checked:
        current, target = device_checks(params, current, target, horizon, config, workspace)
    return batch_of_one(_plan_many, params, current, target, key, horizon, avoid, workspace,
                        config=config, checked=False)


# Eager calls check on the host and run the unchecked programs, which JAX's persistent
# compilation cache can store; a program holding the device checks' host callback is
# never stored, so only calls from inside a user's trace carry it.
_plan_jit = jax.jit(_plan_one, static_argnames=("config", "checked"))
_plan_batch_jit = jax.jit(_plan_many, static_argnames=("config", "checked"))


def call_checked(fn, *args, **kwargs):
    """Runs a jitted core, turning a params/config shape mismatch into a ValueError."""
    try:
        return fn(*args, **kwargs)
    except flax.errors.ScopeParamShapeError as err:
        raise ValueError(f"params do not match config.model: {err}") from err


def _check_config(config) -> None:
    if not isinstance(config, PlanConfig):
        raise ValueError(f"config must be a PlanConfig, got {type(config).__name__}")


def _check_points_for_collision_net(current: Observation, config: PlanConfig) -> None:
    """u_xi samples this many points of each cloud: P must not be smaller (static)."""
    needed = config.collision.points or config.model.collision_points
    if current.num_points < needed:
        raise ValueError(
            f"observations have P = {current.num_points} points per object, fewer than the "
            f"{needed} that u_xi samples (PlanConfig.collision.points or the model's)")


def check_inputs(params, current: Observation, target: Observation, key: jax.Array,
                 config: "PlanConfig", horizon=None, avoid=None, batched: bool = False,
                 workspace=None):
    """Every check of `plan` (or `plan_batch` with batched=True) on the host.

    Raises ValueError naming the first problem found. Returns the inputs as the jitted
    core takes them: (current, target, key, horizon int32[] or int32[M], avoid bool[N] or
    bool[M, N], workspace None or f32[6] / f32[M, 6]), float32 clouds with padding
    zeroed. Eager `plan` calls run it first.
    """
    _check_config(config)
    validate.check_params(params)
    current, target = validate.check_observation_pair(
        current, target, config.sizes.max_objects, aligned=not config.rules.align_objects,
        batched=batched)
    _check_points_for_collision_net(current, config)
    num = current.points.shape[0] if batched else None
    key = validate.check_key(key, batch_size=num)
    steps = horizon_steps(config.sizes.horizon_mode, current.num_slots)
    if batched:
        horizon = jnp.asarray(validate.check_horizons(horizon, num, steps), jnp.int32)
    else:
        horizon = jnp.int32(validate.check_horizon(horizon, steps))
    avoid = jnp.asarray(validate.check_avoid(avoid, current.num_slots, batch_size=num))
    return current, target, key, horizon, avoid, validate.check_workspace(workspace, num)


def _traced_inputs(params, current, target, key, config, horizon, avoid, batched,
                   workspace):
    """The static half of `check_inputs`, for inputs that are jax tracers."""
    _check_config(config)
    validate.check_params_static(params)
    current, target = validate.check_pair_static(current, target, config.sizes.max_objects,
                                                 batched=batched, traced=True)
    _check_points_for_collision_net(current, config)
    num = current.points.shape[0] if batched else None
    key = validate.check_key(key, batch_size=num)
    horizon = validate.traced_horizon(horizon, () if num is None else (num,))
    avoid = jnp.asarray(validate.check_avoid(avoid, current.num_slots, batch_size=num))
    workspace = validate.workspace_static(workspace, num, traced=True)
    return current, target, key, horizon, avoid, workspace


def _inputs(params, current, target, key, config, horizon, avoid, batched, workspace):
    """(current, target, key, horizon, avoid, workspace, traced): checked as
    `check_inputs` does eagerly, or statically when any input is a tracer (the rest is
    checked on device)."""
    args = (params, current, target, key, config, horizon, avoid, batched, workspace)
    if validate.is_traced(params, current, target, key, horizon, avoid, workspace):
        return _traced_inputs(*args) + (True,)
    return check_inputs(*args) + (False,)


def plan(params, current: Observation, target: Observation, key: jax.Array,
         config: PlanConfig = PlanConfig(), horizon=None, avoid=None,
         workspace=None) -> PlanResult:
    """Plans the next pick-and-place action for one scene (NeRP, Algorithm 1). Jitted.

    Args:
      params: {"core": ..., "collision": ...} from `models.init_params` or a checkpoint.
      current, target: Observations with N <= config.sizes.max_objects slots (points f32[N,P,3]
        in metres, world frame); target is aligned inside unless config.rules.align_objects is off.
      key: PRNG key; the same key gives the same plan.
      config: static PlanConfig (each distinct config compiles once).
      horizon: remaining planning budget in steps (None: 2K or K+1 per config); inside a
        user's trace an int32 array, where 0 also means the config's rule.
      avoid: None or bool[N], slots of `current` the returned action must not move (e.g.
        objects the robot just failed to pick); ignored if it covers every valid object.
        Later imagined steps may still move them.
      workspace: None, f32[4] (x_min, x_max, y_min, y_max; m, world frame), the table
        top where objects may be put (storage spots keep the moved cloud inside it), or
        f32[6] with the hand's reach appended (reach_min, reach_max: xy distance of the
        object's centre from the frame's origin, the robot's base; `nerp_jax.workspace`).
        None: the observed extent of the clouds (grown by `config.storage.margin`).

    Returns:
      PlanResult; `object` indexes `current`; `outside_workspace` warns of clouds beyond
      the workspace. Raises ValueError on bad input (under a user's jit, a value error
      arrives as jax.errors.JaxRuntimeError with its message).
    """
    current, target, key, horizon, avoid, workspace, traced = _inputs(
        params, current, target, key, config, horizon, avoid, False, workspace)
    return call_checked(_plan_jit, params, current, target, key, horizon, avoid, workspace,
                        config=config, checked=traced)


def plan_batch(params, current: Observation, target: Observation, keys: jax.Array,
               config: PlanConfig = PlanConfig(), horizon=None, avoid=None,
               workspace=None) -> PlanResult:
    """`plan` for M problems at once, their imagined steps in lockstep. Jitted.

    Args:
      current, target: Observations with a leading problem axis (points f32[M,N,P,3]).
      keys: M PRNG keys (problem m uses keys[m], so results equal M `plan` calls).
      horizon: None, one int for all problems, or M ints.
      avoid: None or bool[M, N], per problem as `plan` takes it.
      workspace: None, f32[4 or 6] for all problems, or f32[M, 4 or 6], per problem as `plan`.

    Returns:
      PlanResult with a leading axis M on every field.
    """
    current, target, keys, horizons, avoid, workspace, traced = _inputs(
        params, current, target, keys, config, horizon, avoid, True, workspace)
    return call_checked(_plan_batch_jit, params, current, target, keys, horizons, avoid,
                        workspace, config=config, checked=traced)
