"""`PlanConfig`, the planner's static settings in sections, and its presets (`PRESETS`:
cpu, gpu, dense, paper).

A PlanConfig is hashable: `plan` and `plan_batch` take it as a jit static argument, so
each distinct config compiles once. Its sections are frozen dataclasses:

- `model`: the `ModelConfig` the params were built with;
- `sizes` (`Sizes`): rollouts, candidates, object slots, horizon rule;
- `rules` (`Rules`): how a step and a rollout are judged: Algorithm 1's own settings and
  every departure from it;
- `ablations` (`Ablations`): Table III's switches of the three nets;
- `collision` (`CollisionSettings`): how u_xi runs at plan time;
- `storage` (`StorageSettings`): the storage candidates (`nerp_jax.storage`);
- `hand` (`nerp_jax.hand.HandGeometry`): the open gripper, the one definition the
  executor (`envs.robot`) shares.

One convention switches every departure from Algorithm 1 (each a field of `rules`, or
`storage.samples`): the field's comment ends with "(off: VALUE)", and that value is
Algorithm 1's behaviour. The defaults are today's planner; `PAPER_SETTINGS` is the one
diff from them to Algorithm 1 as published, every departure at its off value.

Settings are named by dotted paths ("rules.step_cost", "storage.samples"):
`PlanConfig.with_settings` applies a mapping of them (`PAPER_SETTINGS`,
`NO_PACKED_TABLE_RULES`, eval's planner overrides). The constructor, the presets and
`PlanConfig.replace` also take the flat keyword names of earlier versions (`FLAT_NAMES`:
`PlanConfig.cpu(n_rollouts=4)`, `PlanConfig(num_candidates=16)`), each set on its section.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping

from nerp_jax.hand import HandGeometry
from nerp_jax.horizon import HORIZON_MODES
from nerp_jax.models import ModelConfig

COLLISION_DTYPES = ("float32", "bfloat16")
COLLISION_PRECISIONS = ("default", "tensorfloat32", "float32")
PRESETS = ("cpu", "gpu", "dense", "paper")  # PlanConfig class methods, each a named setting


def _positive_int(value) -> bool:
    return int(value) == value and value >= 1


def _check_bools(section, prefix: str) -> None:
    for f in dataclasses.fields(section):
        if f.type in ("bool", bool) and getattr(section, f.name) not in (True, False):
            raise ValueError(f"{prefix}.{f.name} must be a bool")


def _check_nonnegative(section, prefix: str, names) -> None:
    for name in names:
        if not getattr(section, name) >= 0.0:
            raise ValueError(f"{prefix}.{name} must be >= 0")


@dataclass(frozen=True)
class Sizes:
    """How much the planner imagines (PlanConfig.sizes)."""

    n_rollouts: int = 10  # stochastic rollouts imagined per plan call
    num_candidates: int = 64  # B, candidate moves per imagined step
    max_objects: int = 12  # largest number of object slots N accepted
    horizon_mode: str = "2K"  # horizon rule: "2K" (simulation) or "K+1" (real robot)

    def __post_init__(self):
        for name in ("n_rollouts", "num_candidates", "max_objects"):
            if not _positive_int(getattr(self, name)):
                raise ValueError(f"PlanConfig.sizes.{name} must be a positive integer")
        if self.horizon_mode not in HORIZON_MODES:
            raise ValueError(f"PlanConfig.sizes.horizon_mode must be one of {HORIZON_MODES}, "
                             f"got {self.horizon_mode!r}")


@dataclass(frozen=True)
class Rules:
    """How imagined steps and rollouts are judged (PlanConfig.rules). The fields marked
    "(off: VALUE)" depart from Algorithm 1, which VALUE restores (see `PAPER_SETTINGS`)."""

    goal_tolerance: float = 0.004  # m, observed-centroid distance at which an object is at its goal
    planar_goal: bool = True  # an object is at its goal by the xy distance of its reference points, which planar moves change: an object seen a few mm higher among other neighbours stays pending by the 3D one however it is placed (off: False, the 3D distance)
    placement_radius: float = 0.05  # m, ball around p_best holding the returned placements
    align_objects: bool = True  # match target objects to current ones inside plan
    lookalike_tolerance: float = 0.0  # descriptor distance below which objects are interchangeable in the matching (off: 0.0, strict identities)
    hand_check: bool = True  # objects and moves must leave the open hand room at pick and placement, nerp_jax.hand_check (off: False, u_xi only)
    hand_fallback: bool = True  # with the hand check: where no free move fits the hand, take a free move all the same (False: none, as for an executor that pays for a refused grasp)
    hand_select_share: float = 0.5  # with the hand check and its fallback: share of imagined steps that select only among objects the open hand can reach, while any can (1.0: every step)
    goal_snap_radius: float = 0.02  # m; a chosen move (first or imagined) this close to the target centroid snaps onto it (off: 0.0)
    step_cost: float = 0.005  # m added to a rollout's error per imagined step, so shorter plans win (off: 0.0)
    min_move: float = 0.01  # m, shortest candidate move kept, the exact goal move excepted (off: 0.0)
    stay_in_workspace: bool = True  # drop moves that take the cloud out of the workspace (off: False)
    goal_first: bool = True  # select among objects whose goal is free while any is, and take a free exact goal move (off: False)
    goal_keepout: float = 0.02  # m; a move other than the exact goal move may not land this close to the object's target (off: 0.0)
    error_cap: float = 0.02  # m; each object adds at most this to an imagined scene's error, so a move near but not onto its goal gains nothing (off: 0.0, the plain sum)
    blocked_goal_cost: float = 0.02  # m added to an imagined scene's score per pending goal another cloud covers (off: 0.0)
    storage_off_goals: bool = True  # grid storage spots on a pending goal are taken only when no other candidate parks (off: False, before the packed-table fix)
    goal_over_hand: bool = True  # with the hand check's fallback: a u_xi-free exact goal move stays free where the open hand does not fit it, rather than lose to a park the hand fits (off: False)
    park_blockers: bool = True  # with goal_first, where no goal is free: select among the pending objects that stand on another's pending goal, first those alone on one (their park frees it), while any does (off: False, any pending object)
    park_frees: bool = False  # with goal_first: storage spots off the pending goals the object stands on rank next after those off every pending goal, a spot on a pending goal is no park off them, and where no free move parks off the pending goals, the free moves that take the object off one it stands on are kept, while any is (off: False)
    park_cycles: bool = False  # with park_blockers: of those, the ones on a cycle of "stands on the goal of" among the pending objects (a blocker off every cycle can go to its own goal once the cycles are broken), then those on the most cycles of 2-3 objects, while any is (off: False)

    def __post_init__(self):
        _check_bools(self, "PlanConfig.rules")
        _check_nonnegative(self, "PlanConfig.rules", (
            "goal_tolerance", "placement_radius", "lookalike_tolerance", "goal_snap_radius",
            "step_cost", "min_move", "goal_keepout", "error_cap", "blocked_goal_cost"))
        if not 0.0 <= self.hand_select_share <= 1.0:
            raise ValueError(f"PlanConfig.rules.hand_select_share must lie in [0, 1], "
                             f"got {self.hand_select_share}")


@dataclass(frozen=True)
class Ablations:
    """Table III's ablation switches (PlanConfig.ablations): True is Algorithm 1."""

    use_dropout: bool = True  # stochastic pi_Omega at plan time (False: deterministic proposals)
    use_selector: bool = True  # h_Phi picks the object (False: uniform over objects not at goal)
    use_goal_net: bool = True  # r_Psi ranks the candidates (False: random collision-free candidate)

    def __post_init__(self):
        _check_bools(self, "PlanConfig.ablations")


@dataclass(frozen=True)
class CollisionSettings:
    """How the collision net u_xi runs at plan time (PlanConfig.collision)."""

    threshold: float = 0.5  # epsilon: sigmoid(u_xi) > epsilon means collision
    pair_budget: int | None = None  # u_xi pairs per rollout step after sphere culling, best-valued candidates first (None: all)
    sphere_margin: float = 0.02  # m, slack added to bounding spheres before culling a pair
    dtype: str = "float32"  # u_xi layers' compute dtype: "float32" or "bfloat16" (geometry stays float32)
    precision: str = "default"  # u_xi matmul precision: default/tensorfloat32/float32
    points: int | None = None  # u_xi points per object at plan time (None: the model's)

    def __post_init__(self):
        if not 0.0 < self.threshold < 1.0:
            raise ValueError("PlanConfig.collision.threshold must lie in (0, 1)")
        if self.pair_budget is not None and not _positive_int(self.pair_budget):
            raise ValueError("PlanConfig.collision.pair_budget must be None or a positive integer")
        _check_nonnegative(self, "PlanConfig.collision", ("sphere_margin",))
        if self.dtype not in COLLISION_DTYPES:
            raise ValueError(f"PlanConfig.collision.dtype must be one of {COLLISION_DTYPES}")
        if self.precision not in COLLISION_PRECISIONS:
            raise ValueError(
                f"PlanConfig.collision.precision must be one of {COLLISION_PRECISIONS}")
        if self.points is not None and not _positive_int(self.points):
            raise ValueError("PlanConfig.collision.points must be None or >= 1")


@dataclass(frozen=True)
class StorageSettings:
    """The storage candidates: free spots of the workspace's grid (PlanConfig.storage)."""

    samples: int | None = None  # S of the B candidates are free-space storage spots, None: B // 4 (off: 0, pi_Omega only)
    grid: int = 64  # G, occupancy-grid cells (and storage spots) along each workspace side
    gap: float = 0.01  # m, footprint clearance from other clouds at which a storage spot is free
    temperature: float = 0.005  # m, Gumbel noise scale of the storage spots' scores (variety)
    margin: float = 0.0  # m, growth of the observed extent when no workspace is known

    def __post_init__(self):
        s = self.samples
        if s is not None and (int(s) != s or s < 0):
            raise ValueError(f"PlanConfig.storage.samples must be None or an integer >= 0, "
                             f"got {s!r}")
        if not _positive_int(self.grid) or self.grid < 2:
            raise ValueError("PlanConfig.storage.grid must be an integer >= 2")
        _check_nonnegative(self, "PlanConfig.storage", ("gap", "temperature", "margin"))


SECTIONS = {"sizes": Sizes, "rules": Rules, "ablations": Ablations,
            "collision": CollisionSettings, "storage": StorageSettings, "hand": HandGeometry}
# The flat keyword names of earlier versions, each the dotted path of its setting now.
FLAT_NAMES = {
    **{n: f"sizes.{n}" for n in ("n_rollouts", "num_candidates", "max_objects", "horizon_mode")},
    **{n: f"rules.{n}" for n in ("goal_tolerance", "placement_radius", "align_objects",
                                 "lookalike_tolerance", "goal_snap_radius", "step_cost",
                                 "min_move", "stay_in_workspace", "goal_first", "goal_keepout",
                                 "blocked_goal_cost")},
    **{n: f"ablations.{n}" for n in ("use_dropout", "use_selector", "use_goal_net")},
    "collision_threshold": "collision.threshold", "pair_budget": "collision.pair_budget",
    "sphere_margin": "collision.sphere_margin", "collision_dtype": "collision.dtype",
    "collision_precision": "collision.precision", "collision_points": "collision.points",
    **{f"storage_{n}": f"storage.{n}" for n in ("samples", "grid", "gap", "temperature",
                                                "margin")},
    **{n: f"hand.{n}" for n in ("finger_gap", "finger_thickness", "finger_half_width",
                                "finger_reach_below_top", "max_grasp_width", "grasp_axes",
                                "axis_separation", "grasp_directions")},
}
# Flat names whose setting changed form: name -> (dotted path, old value -> new value).
_CHANGED_FLAT = {
    "hand_check": ("rules.hand_check",
                   lambda v: {"fingers": True, "objects": False}.get(v, v)),
    "storage_blocks_goals": ("rules.storage_off_goals",
                             lambda v: (not v) if isinstance(v, bool) else v),
}

# Algorithm 1 as published, against today's defaults: every departure whose default is
# on, at its off value (pi_Omega's proposals only, u_xi's object-only check, no goal snap,
# step cost, least move, workspace bound, goal-first selection, goal keep-out, error cap,
# blocked-goal cost, storage rule, blocker parking, the goal move over the hand or the
# goal judged in the plane).
PAPER_SETTINGS = {"storage.samples": 0, "rules.hand_check": False,
                  "rules.goal_snap_radius": 0.0, "rules.step_cost": 0.0,
                  "rules.min_move": 0.0, "rules.goal_first": False,
                  "rules.stay_in_workspace": False, "rules.goal_keepout": 0.0,
                  "rules.error_cap": 0.0, "rules.blocked_goal_cost": 0.0,
                  "rules.storage_off_goals": False, "rules.park_blockers": False,
                  "rules.goal_over_hand": False, "rules.planar_goal": False}
# The planner before the packed-table rules (goal keep-out, error cap, storage off pending
# goals, blocked-goal cost, blocker parking, goal move over the hand): the settings of
# eval's `nerp_no_packing` row.
NO_PACKED_TABLE_RULES = {"rules.goal_keepout": 0.0, "rules.error_cap": 0.0,
                         "rules.blocked_goal_cost": 0.0, "rules.storage_off_goals": False,
                         "rules.park_blockers": False, "rules.goal_over_hand": False}


def check_widening_factor(factor, name: str) -> None:
    """Raises ValueError naming `name` unless `factor` (a multiple a search is widened by,
    `PlanConfig.wider`) is an integer >= 0 (a bool is not)."""
    if isinstance(factor, bool) or int(factor) != factor or factor < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {factor!r}")


def setting_path(name: str) -> tuple[str, str, object]:
    """(section, field, value converter) of a dotted setting name ("rules.step_cost") or
    a flat name of `FLAT_NAMES`; raises ValueError for an unknown name."""
    convert = None
    if name in _CHANGED_FLAT:
        name, convert = _CHANGED_FLAT[name]
    dotted = FLAT_NAMES.get(name, name)
    section, _, leaf = dotted.partition(".")
    if section in SECTIONS and leaf in {f.name for f in dataclasses.fields(SECTIONS[section])}:
        return section, leaf, convert
    if name == "storage_region":
        raise ValueError("PlanConfig.storage_region was removed: pass the table as "
                         "plan(..., workspace=(x_min, x_max, y_min, y_max))")
    raise ValueError(f"PlanConfig has no setting {name!r} (a section field such as "
                     "'rules.step_cost', or a name of nerp_jax.config.FLAT_NAMES)")


@dataclass(frozen=True, init=False)
class PlanConfig:
    """Static planner settings in sections (hashable: a jit static argument).

    `PlanConfig(sizes=Sizes(...), rules=..., ...)`: each section a section instance (its
    defaults where left out); further keywords are flat names (`FLAT_NAMES`,
    `PlanConfig(num_candidates=16)`) or dotted paths, set on top of those sections.
    """

    model: ModelConfig  # sizes the params were built with
    sizes: Sizes  # rollouts, candidates, object slots, horizon rule
    rules: Rules  # Algorithm 1's settings and its departures, each with its off value
    ablations: Ablations  # Table III's switches of pi_Omega's dropout, h_Phi and r_Psi
    collision: CollisionSettings  # u_xi at plan time: threshold, pair budget, dtype, points
    storage: StorageSettings  # the storage candidates' count and occupancy grid
    hand: HandGeometry  # the open gripper, as the executor (envs.robot) has it

    def __init__(self, model: ModelConfig | None = None, sizes: Sizes | None = None,
                 rules: Rules | None = None, ablations: Ablations | None = None,
                 collision: CollisionSettings | None = None,
                 storage: StorageSettings | None = None, hand: HandGeometry | None = None,
                 **settings):
        given = {"model": model, "sizes": sizes, "rules": rules, "ablations": ablations,
                 "collision": collision, "storage": storage, "hand": hand}
        if model is not None and not isinstance(model, ModelConfig):
            raise ValueError("PlanConfig.model must be a ModelConfig")
        values = {"model": ModelConfig() if model is None else model}
        for name, kind in SECTIONS.items():
            value = given[name]
            if value is not None and not isinstance(value, kind):
                raise ValueError(f"PlanConfig.{name} must be a {kind.__name__}")
            values[name] = kind() if value is None else value
        changes: dict[str, dict] = {}
        for name, value in settings.items():
            section, leaf, convert = setting_path(name)
            changes.setdefault(section, {})[leaf] = value if convert is None else convert(value)
        for section, fields in changes.items():
            values[section] = dataclasses.replace(values[section], **fields)
        for name, value in values.items():
            object.__setattr__(self, name, value)
        self.__post_init__()

    def __post_init__(self):
        s, num = self.storage.samples, self.sizes.num_candidates
        if s is not None and not s < num:
            raise ValueError("PlanConfig.storage.samples must be None or an integer in "
                             f"[0, sizes.num_candidates = {num}), got {s!r}")
        self._check_hand()

    def _check_hand(self):
        h = self.hand
        _check_nonnegative(h, "PlanConfig.hand", (
            "finger_gap", "finger_thickness", "finger_half_width", "finger_reach_below_top",
            "max_grasp_width", "cloud_error_fingers", "cloud_error_hand"))
        for name in ("grasp_axes", "grasp_directions"):
            if not _positive_int(getattr(h, name)):
                raise ValueError(f"PlanConfig.hand.{name} must be a positive integer")
        if h.grasp_directions < 3:
            raise ValueError("PlanConfig.hand.grasp_directions must be >= 3")
        if not 0.0 <= h.axis_separation <= 90.0:
            raise ValueError("PlanConfig.hand.axis_separation must lie in [0, 90] degrees")

    @property
    def num_storage(self) -> int:
        """S, the storage candidates among the B of each imagined step."""
        if self.storage.samples is None:
            return self.sizes.num_candidates // 4
        return int(self.storage.samples)

    def replace(self, **changes) -> "PlanConfig":
        """This config with `changes`: whole sections (`rules=Rules(...)`), flat names
        (`FLAT_NAMES`) or dotted paths, as the constructor takes them."""
        return dataclasses.replace(self, **changes)

    def with_settings(self, settings: Mapping[str, object]) -> "PlanConfig":
        """This config with `settings`, a mapping of dotted paths ("rules.step_cost")
        or flat names to values (e.g. `PAPER_SETTINGS`)."""
        return dataclasses.replace(self, **dict(settings))

    def wider(self, pair_factor: int = 8, rollout_factor: int = 4) -> "PlanConfig":
        """The search to retry a stuck call (`PlanResult.no_free_candidate`) with:
        `pair_factor` times the u_xi pair budget (where there is one), `rollout_factor`
        times the rollouts, and every imagined step selecting among all the objects the
        rules allow (`rules.hand_select_share` 0 and, where no goal is free, every pending
        object rather than the blockers: `rules.park_blockers` off). A factor of 0 or 1
        leaves its size, and the rules then stay; a factor that is not an integer >= 0 is
        a ValueError."""
        check_widening_factor(pair_factor, "pair_factor")
        check_widening_factor(rollout_factor, "rollout_factor")
        settings = {}
        if pair_factor > 1 and self.collision.pair_budget is not None:
            settings["collision.pair_budget"] = self.collision.pair_budget * int(pair_factor)
        if rollout_factor > 1:
            settings["sizes.n_rollouts"] = self.sizes.n_rollouts * int(rollout_factor)
            settings["rules.hand_select_share"] = 0.0
            settings["rules.park_blockers"] = False
        return self.with_settings(settings)

    @classmethod
    def paper(cls, **overrides) -> "PlanConfig":
        """The paper's planner: 10 rollouts x 64 candidates, dense float32 u_xi, and
        Algorithm 1's own rules (`PAPER_SETTINGS`); sized for a GPU."""
        return cls(**PAPER_SETTINGS).replace(**overrides)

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
        collision = CollisionSettings(pair_budget=64, dtype="bfloat16", points=64)
        return cls(sizes=Sizes(n_rollouts=10, num_candidates=64),
                   collision=collision).replace(**overrides)

    @classmethod
    def cpu(cls, **overrides) -> "PlanConfig":
        """A CPU-sized setting: fewer rollouts and candidates, culled collision pairs, and
        64 u_xi points per object (8 objects plan in about 1.5 s on 2 CPU cores)."""
        return cls(sizes=Sizes(n_rollouts=4, num_candidates=16),
                   collision=CollisionSettings(pair_budget=16, points=64)).replace(**overrides)
