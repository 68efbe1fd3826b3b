"""`PlanConfig`, the planner's static settings, and its presets (`PRESETS`: cpu, gpu, dense, paper).

A PlanConfig is hashable: `plan` and `plan_batch` take it as a jit static argument, so
each distinct config compiles once. The defaults are today's planner; `PAPER_SETTINGS`
are the fields on which the paper's planner (Algorithm 1 as published) differs from them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from nerp_jax.horizon import HORIZON_MODES
from nerp_jax.models import ModelConfig
from nerp_jax.storage import check_region

COLLISION_DTYPES = ("float32", "bfloat16")
COLLISION_PRECISIONS = ("default", "tensorfloat32", "float32")
HAND_CHECKS = ("fingers", "objects")
# Where the paper's planner differs from the defaults: pi_Omega's proposals only (no
# storage spots), u_xi's object-only check, no goal snap, goal keep-out, blocked-goal
# cost, step cost, least move, goal-first selection or workspace bound.
PAPER_SETTINGS = {"storage_samples": 0, "hand_check": "objects", "goal_snap_radius": 0.0,
                  "step_cost": 0.0, "min_move": 0.0, "goal_first": False,
                  "stay_in_workspace": False, "goal_keepout": 0.0, "blocked_goal_cost": 0.0}
# The planner before the packed-table rules (goal keep-out, storage off pending goals,
# blocked-goal cost): the settings of eval's `nerp_no_packing` row.
NO_PACKED_TABLE_RULES = {"goal_keepout": 0.0, "blocked_goal_cost": 0.0,
                         "storage_blocks_goals": True}
PRESETS = ("cpu", "gpu", "dense", "paper")  # PlanConfig class methods, each a named setting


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
    max_objects: int = 12  # largest number of object slots N accepted
    align_objects: bool = True  # match target objects to current ones inside plan
    use_dropout: bool = True  # ablation switch: stochastic pi_Omega at plan time
    use_selector: bool = True  # ablation switch: h_Phi (off: uniform over objects not at goal)
    use_goal_net: bool = True  # ablation switch: r_Psi (off: random collision-free candidate)
    pair_budget: int | None = None  # u_xi pairs per rollout step after sphere culling, best-valued candidates first (None: all)
    sphere_margin: float = 0.02  # m, slack added to bounding spheres before culling a pair
    collision_dtype: str = "float32"  # u_xi layers' compute dtype: "float32" or "bfloat16" (geometry stays float32)
    collision_precision: str = "default"  # u_xi matmul precision: default/tensorfloat32/float32
    collision_points: int | None = None  # u_xi points per object at plan time (None: model's)
    goal_snap_radius: float = 0.02  # m; a chosen move (first or imagined) this close to the target centroid snaps onto it (0: paper)
    step_cost: float = 0.005  # m added to a rollout's error per imagined step, so shorter plans win (0: paper)
    min_move: float = 0.01  # m, shortest candidate move kept (the exact goal move excepted; 0: paper)
    stay_in_workspace: bool = True  # drop moves that take the cloud out of the workspace (False: paper)
    goal_first: bool = True  # select among objects whose goal is free while any is, and take a free exact goal move (False: paper)
    goal_keepout: float = 0.02  # m; a move other than the exact goal move may not land this close to the object's target (0: paper)
    blocked_goal_cost: float = 0.02  # m added to an imagined scene's score per pending goal another cloud covers (0: paper)
    storage_blocks_goals: bool = False  # grid storage spots on a pending goal are allowed like any other (True: before the packed-table fix)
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
        for name in ("pair_budget",):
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
        for name in ("goal_snap_radius", "step_cost", "min_move", "goal_keepout",
                     "blocked_goal_cost"):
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
        """The paper's planner: 10 rollouts x 64 candidates, dense float32 u_xi, and
        Algorithm 1's own rules (`PAPER_SETTINGS`); sized for a GPU."""
        return cls(**{"n_rollouts": 10, "num_candidates": 64, **PAPER_SETTINGS, **overrides})

    @classmethod
    def dense(cls, **overrides) -> "PlanConfig":
        """Today's planner at its default sizes (10 rollouts x 64 candidates, dense
        float32 u_xi): `PlanConfig(**overrides)`, named beside the other presets."""
        return cls(**overrides)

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
