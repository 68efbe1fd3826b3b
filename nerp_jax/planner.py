"""The public planner: `PlanConfig`, `plan` and `plan_batch` (NeRP, Algorithm 1).

`plan` imagines `n_rollouts` stochastic rollouts of the scene to the horizon h. At each
imagined step of each rollout it encodes the aligned scene graph (f_Theta), samples an
object from the selector scores (h_Phi), draws B translations from pi_Omega with dropout
on, moves the object's cloud by each, rejects candidates that u_xi says collide with any
other object, scores the survivors with r_Psi, applies the best one to the graph vertex
and the cloud, and records the error e = sum_k ||V_now_k - V_target_k||. It returns the
first action of the rollout with the least error. The search is `search.rollout_search`,
NeRP's step `nerp_step.nerp_step`.

`plan` and `plan_batch` are jitted (the config is static: each distinct config compiles
once) and may be called from a user's own `jax.jit`, `jax.vmap` and `lax.scan`. Input
checks: see `nerp_jax.validate` (static ones raise ValueError at trace time; value ones
raise ValueError eagerly, and under a user's trace reach the caller as a
`jax.errors.JaxRuntimeError` holding the same message).

Decisions where the paper is silent:
- Alignment happens inside `plan` (`align_objects=True`): the target is permuted so that
  its slot k is current slot k, and `PlanResult.object` indexes the caller's *current*
  observation. Pass `align_objects=False` for inputs that are aligned already.
- Deltas are planar by default (z set to 0): objects rest on the table and keep their yaw.
- `goal_snap_radius` (2 cm by default; 0 is the paper): a chosen move (the first, and
  each imagined one) that lands within that distance of the object's target centroid
  becomes exactly the move to it if that move is free, which makes "close to the goal"
  proposals precise enough for a 5 mm success test, and the imagined errors those of the
  moves that will be executed.
- `step_cost` (5 mm per step by default; 0 is the paper): added to a rollout's error per
  imagined step, so that of two rollouts reaching the goals the shorter one is chosen
  (without it, a detour whose imprecise imagined placements end 1 mm closer wins).
- `goal_tolerance` (4 mm): an object whose observed centroid is this close to its target
  is at its goal. `eval.rollout` plans with these same defaults.
- Storage (`storage_samples`, B // 4 by default; 0 is the paper): that many of the B
  candidates are moves to free spots of an occupancy grid of the workspace
  (`nerp_jax.storage`), clear of the other clouds and, where possible, of the pending
  goals, so a plan still finds a move when every goal is taken.
- The workspace (`nerp_jax.workspace`): the `workspace` argument (x_min, x_max, y_min,
  y_max in m, dynamic: any table, one program) if the robot knows its table, else the
  static `PlanConfig.storage_region` (deprecated in favour of the argument), else the box
  spanned by the observed current and target clouds grown by `storage_margin` (0: on the
  table whenever the table is an axis-aligned rectangle holding every object). Clouds
  outside the workspace set `PlanResult.outside_workspace` (a warning, not an error).
- Hand check (`hand_check`, "fingers" by default; "objects" is the paper's u_xi-only
  check): a move is feasible only if the executor's open fingers fit beside the object at
  the pick and at the placement (`nerp_jax.hand_check`), so a neighbour that blocks the
  fingers at a goal is cleared first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import flax
import jax
import jax.numpy as jnp

from nerp_jax import validate
from nerp_jax.horizon import HORIZON_MODES, horizon_steps
from nerp_jax.models import ModelConfig
from nerp_jax.nerp_step import plan_core, plan_core_batch
from nerp_jax.search import PlanResult
from nerp_jax.storage import check_region
from nerp_jax.types import Observation

COLLISION_DTYPES = ("float32", "bfloat16")
COLLISION_PRECISIONS = ("default", "tensorfloat32", "float32")
HAND_CHECKS = ("fingers", "objects")


@dataclass(frozen=True)
class PlanConfig:
    """Static planner settings (hashable: a jit static argument)."""

    model: ModelConfig = field(default_factory=ModelConfig)  # sizes the params were built with
    n_rollouts: int = 10  # stochastic rollouts imagined per plan call
    num_candidates: int = 64  # B, delta proposals per imagined step
    horizon_mode: str = "2K"  # horizon rule: "2K" (simulation) or "K+1" (real robot)
    collision_threshold: float = 0.5  # epsilon: sigmoid(u_xi) > epsilon means collision
    goal_tolerance: float = 0.004  # m, observed-centroid distance at which an object is at its goal
    placement_radius: float = 0.05  # m, ball around p_best holding the returned placements
    num_placements: int | None = None  # K, placements returned (None: B)
    max_objects: int = 12  # largest number of object slots N accepted
    align_objects: bool = True  # match target objects to current ones inside plan
    planar_deltas: bool = True  # zero the z of every delta (objects rest on the table)
    use_dropout: bool = True  # ablation switch: stochastic pi_Omega at plan time
    use_selector: bool = True  # ablation switch: h_Phi (off: uniform over objects not at goal)
    use_goal_net: bool = True  # ablation switch: r_Psi (off: random collision-free candidate)
    pair_budget: int | None = None  # u_xi pairs per rollout step after sphere culling, best-valued candidates first (None: all)
    sphere_margin: float = 0.02  # m, slack added to bounding spheres before culling a pair
    collision_chunk: int | None = None  # pairs per u_xi batch, bounds memory (None: all at once)
    collision_dtype: str = "float32"  # u_xi layers' compute dtype: "float32" or "bfloat16" (geometry stays float32)
    collision_precision: str = "default"  # u_xi matmul precision: default/tensorfloat32/float32
    collision_points: int | None = None  # u_xi points per object at plan time (None: model's)
    goal_snap_radius: float = 0.02  # m; a chosen move (first or imagined) this close to the target centroid snaps onto it (0: paper)
    step_cost: float = 0.005  # m added to a rollout's error per imagined step, so shorter plans win (0: paper)
    min_move: float = 0.01  # m, shortest candidate move kept (the exact goal move excepted; 0: paper)
    stay_in_workspace: bool = True  # drop moves that take the cloud out of the workspace (False: paper)
    goal_first: bool = True  # select among objects whose goal is free while any is, and take a free exact goal move (False: paper)
    storage_samples: int | None = None  # S of the B candidates are free-space storage spots (None: B // 4; 0: paper, pi_Omega only)
    storage_grid: int = 64  # G, occupancy-grid cells (and storage spots) along each workspace side
    storage_gap: float = 0.01  # m, footprint clearance from other clouds at which a storage spot is free
    storage_temperature: float = 0.005  # m, Gumbel noise scale of the storage spots' scores (variety)
    storage_region: tuple[float, float, float, float] | None = None  # deprecated, pass plan(..., workspace=): static x_min,x_max,y_min,y_max (m) used when the argument is None
    storage_margin: float = 0.0  # m, growth of the observed extent when no workspace is known
    hand_check: str = "fingers"  # "fingers": u_xi and the open fingers at pick and placement; "objects": u_xi only (the paper)
    # The finger geometry below matches envs.robot (tests/envs/robot/test_hand_geometry.py):
    finger_gap: float = 0.013  # m, object side to the open pad's inner face: ExecutorConfig.finger_margin + open_extra
    finger_thickness: float = 0.012  # m, pad thickness across the fingers: 2 x half y of envs.world.panda's finger box
    finger_half_width: float = 0.01  # m, pad half width along the hand x: half x of envs.world.panda's finger box
    finger_reach_below_top: float = 0.044  # m, lowest finger tip below the object's top: ExecutorConfig.hand_clearance_below_top + envs.robot.grasp.PAD_TIP_BELOW_TCP
    max_grasp_width: float = 0.078  # m, widest object across the fingers: envs.robot.grasp.MAX_GRIPPER_GAP - 2 ExecutorConfig.finger_margin
    grasp_axes: int = 2  # closing directions considered per object, narrowest first (the executor tries ExecutorConfig.max_grasp_axes)
    axis_separation: float = 40.0  # deg, least angle between two considered axes: ExecutorConfig.axis_separation
    grasp_directions: int = 36  # closing directions sampled over [0, 180) deg to find the object's widths
    lookalike_tolerance: float = 0.0  # descriptor distance below which objects are interchangeable in the matching (0: strict identities, the paper)

    def __post_init__(self):
        positive = ("n_rollouts", "num_candidates", "max_objects")
        for name in positive:
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"PlanConfig.{name} must be a positive integer")
        for name in ("num_placements", "pair_budget", "collision_chunk"):
            value = getattr(self, name)
            if value is not None and (int(value) != value or value < 1):
                raise ValueError(f"PlanConfig.{name} must be None or a positive integer")
        if self.horizon_mode not in HORIZON_MODES:
            raise ValueError(f"PlanConfig.horizon_mode must be one of {HORIZON_MODES}, got "
                             f"{self.horizon_mode!r}")
        if not 0.0 < self.collision_threshold < 1.0:
            raise ValueError("PlanConfig.collision_threshold must lie in (0, 1)")
        for name in ("goal_tolerance", "placement_radius", "sphere_margin"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"PlanConfig.{name} must be >= 0")
        if self.collision_dtype not in COLLISION_DTYPES:
            raise ValueError(f"PlanConfig.collision_dtype must be one of {COLLISION_DTYPES}")
        if self.collision_precision not in COLLISION_PRECISIONS:
            raise ValueError(
                f"PlanConfig.collision_precision must be one of {COLLISION_PRECISIONS}"
            )
        if not isinstance(self.model, ModelConfig):
            raise ValueError("PlanConfig.model must be a ModelConfig")
        for name in ("goal_snap_radius", "step_cost", "min_move"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"PlanConfig.{name} must be >= 0")
        if not self.lookalike_tolerance >= 0.0:
            raise ValueError("PlanConfig.lookalike_tolerance must be >= 0")
        if self.collision_points is not None and self.collision_points < 1:
            raise ValueError("PlanConfig.collision_points must be None or >= 1")
        self._check_storage()
        self._check_hand()

    def _check_hand(self):
        if self.hand_check not in HAND_CHECKS:
            raise ValueError(f"PlanConfig.hand_check must be one of {HAND_CHECKS}, got "
                             f"{self.hand_check!r}")
        for name in ("finger_gap", "finger_thickness", "finger_half_width",
                     "finger_reach_below_top", "max_grasp_width"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"PlanConfig.{name} must be >= 0")
        for name in ("grasp_axes", "grasp_directions"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"PlanConfig.{name} must be a positive integer")
        if self.grasp_directions < 3:
            raise ValueError("PlanConfig.grasp_directions must be >= 3")
        if not 0.0 <= self.axis_separation <= 90.0:
            raise ValueError("PlanConfig.axis_separation must lie in [0, 90] degrees")

    def _check_storage(self):
        s = self.storage_samples
        if s is not None and (int(s) != s or not 0 <= s < self.num_candidates):
            raise ValueError("PlanConfig.storage_samples must be None or an integer in "
                             f"[0, num_candidates = {self.num_candidates}), got {s!r}")
        if int(self.storage_grid) != self.storage_grid or self.storage_grid < 2:
            raise ValueError("PlanConfig.storage_grid must be an integer >= 2")
        check_region(self.storage_region, "PlanConfig.storage_region")
        for name in ("storage_margin", "storage_gap", "storage_temperature"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"PlanConfig.{name} must be >= 0")

    @property
    def num_storage(self) -> int:
        """S, the storage candidates among the B of each imagined step."""
        if self.storage_samples is None:
            return self.num_candidates // 4
        return int(self.storage_samples)

    @classmethod
    def paper(cls, **overrides) -> "PlanConfig":
        """The paper's setting (10 rollouts x 64 candidates); sized for a GPU."""
        return cls(**{"n_rollouts": 10, "num_candidates": 64, **overrides})

    @classmethod
    def gpu(cls, **overrides) -> "PlanConfig":
        """The paper's 10 rollouts x 64 candidates with the collision net trimmed: at most
        64 sphere-culled u_xi pairs per rollout step, bfloat16 layers, 64 points per
        object. On an H100 at 8 objects: 76 ms per plan (dense float32: 602 ms), the same
        decision as dense float32 for 6 of 6 keys (untrained params; measured when only
        u_xi's parameters and points were rounded to bfloat16). The bfloat16 layers agree
        with float32 on 99.7 % of the validation pairs (shipped u_xi)."""
        base = {"n_rollouts": 10, "num_candidates": 64, "pair_budget": 64,
                "collision_dtype": "bfloat16", "collision_points": 64}
        return cls(**{**base, **overrides})

    @classmethod
    def cpu(cls, **overrides) -> "PlanConfig":
        """A CPU-sized setting: fewer rollouts and candidates, culled collision pairs, and
        64 u_xi points per object (8 objects plan in about 1.5 s on 2 CPU cores)."""
        base = {"n_rollouts": 4, "num_candidates": 16, "pair_budget": 16, "collision_points": 64}
        return cls(**{**base, **overrides})


def device_checks(params, current, target, horizon, config, workspace=None):
    """The value checks of `plan` inside traced code (see `nerp_jax.validate`); returns
    (current, target) with float32 clouds and padding zeroed. `horizon` is int32[...],
    `workspace` None or f32[..., 4]."""
    diag = validate.diagnose(current, target, aligned=not config.align_objects)
    diag.update(validate.diagnose_workspace(workspace))
    diag["params_nonfinite"] = ~validate.params_finite(params)
    max_horizon = horizon_steps(config.horizon_mode, current.num_slots)
    diag["horizon_range"] = jnp.any((horizon < 0) | (horizon > max_horizon))
    diag["max_horizon"] = jnp.int32(max_horizon)
    validate.raise_on_device(diag)
    return validate.clean_padding(current), validate.clean_padding(target)


def _plan_one(params, current, target, key, horizon, avoid, workspace, config, checked):
    if checked:
        current, target = device_checks(params, current, target, horizon, config, workspace)
    return plan_core(params, current, target, key, horizon, avoid, config, workspace)


def _plan_many(params, current, target, keys, horizons, avoid, workspace, config, checked):
    if checked:
        current, target = device_checks(params, current, target, horizons, config, workspace)
    return plan_core_batch(params, current, target, keys, horizons, avoid, config, workspace)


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
    needed = config.collision_points or config.model.collision_points
    if current.num_points < needed:
        raise ValueError(
            f"observations have P = {current.num_points} points per object, fewer than the "
            f"{needed} that u_xi samples (PlanConfig.collision_points or the model's)")


def check_inputs(params, current: Observation, target: Observation, key: jax.Array,
                 config: "PlanConfig", horizon=None, avoid=None, batched: bool = False,
                 workspace=None):
    """Every check of `plan` (or `plan_batch` with batched=True) on the host.

    Raises ValueError naming the first problem found. Returns the inputs as the jitted
    core takes them: (current, target, key, horizon int32[] or int32[M], avoid bool[N] or
    bool[M, N], workspace None or f32[4] / f32[M, 4]), float32 clouds with padding
    zeroed. Eager `plan` calls run it first.
    """
    _check_config(config)
    validate.check_params(params)
    current, target = validate.check_observation_pair(
        current, target, config.max_objects, aligned=not config.align_objects,
        batched=batched)
    _check_points_for_collision_net(current, config)
    num = current.points.shape[0] if batched else None
    key = validate.check_key(key, batch_size=num)
    steps = horizon_steps(config.horizon_mode, current.num_slots)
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
    current, target = validate.check_pair_static(current, target, config.max_objects,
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
      current, target: Observations with N <= config.max_objects slots (points f32[N,P,3]
        in metres, world frame); target is aligned inside unless config.align_objects is off.
      key: PRNG key; the same key gives the same plan.
      config: static PlanConfig (each distinct config compiles once).
      horizon: remaining planning budget in steps (None: 2K or K+1 per config); inside a
        user's trace an int32 array, where 0 also means the config's rule.
      avoid: None or bool[N], slots of `current` the returned action must not move (e.g.
        objects the robot just failed to pick); ignored if it covers every valid object.
        Later imagined steps may still move them.
      workspace: None or f32[4] (x_min, x_max, y_min, y_max; m, world frame), the table
        top where objects may be put (storage spots keep the moved cloud inside it).
        None: `config.storage_region` if set, else the observed extent of the clouds.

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
      workspace: None, f32[4] for all problems, or f32[M, 4], per problem as `plan`.

    Returns:
      PlanResult with a leading axis M on every field.
    """
    current, target, keys, horizons, avoid, workspace, traced = _inputs(
        params, current, target, keys, config, horizon, avoid, True, workspace)
    return call_checked(_plan_batch_jit, params, current, target, keys, horizons, avoid,
                        workspace, config=config, checked=traced)
