"""Rearrangement problems: a randomised table, N objects scattered on it, a blocked goal.

World frame: metres, z up. The Panda base stands at (0, 0, table_height) facing +x; the
table top spans x in [near_edge, near_edge + depth], y in [-width/2, width/2], sized per
problem so that every point of it lies within `max_reach` of the base.

The goal permutes the start placements with a derangement sigma: object i goes to where
object sigma(i) stood (keeping its own yaw), so at the start every goal is occupied by
another object (both footprints contain that point). Objects of different sizes must
still fit at their goals: the goal layout is checked with the same clearance and another
derangement, or a new scatter, is drawn when it does not.

Seeds: the generator for problem `seed` of split `s` is seeded with (SPLIT_TAGS[s], seed),
so train and test draw from separate streams for every seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from envs.world.families import SPLITS
from envs.world.objects import (STAND_MARGIN, ObjectShape, sample_shape, standing_margin,
                                with_distinct_colors)

SPLIT_TAGS = {"train": 0x7A41, "test": 0x7E57}  # First seed word of each split's stream.
_MAX_DENSITY = 0.5  # Random sequential scatters jam well below this area fraction.


@dataclass(frozen=True)
class ProblemConfig:
    """How problems are drawn (metres, radians)."""

    table_near_edge_x: float = 0.10  # x of the table's near edge, in front of the base.
    table_depth_range: tuple[float, float] = (0.40, 0.55)  # Table extent along x.
    table_width_range: tuple[float, float] = (0.55, 0.85)  # Table extent along y.
    table_height: float = 0.40  # z of the table top (the Panda base height).
    max_reach: float = 0.78  # Every table point lies within this xy distance of the base.
    min_reach: float = 0.30  # Object centres stay at least this far from the base (xy).
    edge_margin: float = 0.03  # Footprints stay this far inside the table edges.
    clearance: float = 0.02  # Minimum gap between two footprints, at start and goal.
    max_attempts: int = 40  # Full resamples (table, shapes, scatter) before giving up.
    placement_tries: int = 200  # Random positions tried per object within one attempt.
    derangement_tries: int = 30  # Derangements tried per scatter for a feasible goal.


@dataclass(frozen=True, eq=False)
class Problem:
    """One rearrangement problem (see module docstring for the frame).

    Attributes:
      table_half_extents: f64[2] x, y half sizes of the table top (m).
      table_height: z of the table top (m).
      shapes: n objects.
      start_pos: f64[n,3] bottom-centre of each object at the start (z = table_height).
      goal_pos: f64[n,3] bottom-centre of each object at the goal.
      yaw: f64[n] rotation of each object about z (rad), the same at start and goal.
      seed: the seed it was generated from (-1 for hand-made problems).
      split: "train" or "test".
      table_center: f64[2] xy of the table top's centre (m).
      groups: int64[n] group of each object (None: arange(n), every object its own). Any
        member of a group may fill a goal of that group (identical look-alike objects);
        success is judged group-wise (`eval.loop.metrics.displacement_stats`).
    """

    table_half_extents: np.ndarray
    table_height: float
    shapes: tuple[ObjectShape, ...]
    start_pos: np.ndarray
    goal_pos: np.ndarray
    yaw: np.ndarray
    seed: int
    split: str
    table_center: np.ndarray
    groups: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.shapes)
        arrays = {}
        for name, shape in (("table_half_extents", (2,)), ("table_center", (2,)),
                            ("start_pos", (n, 3)), ("goal_pos", (n, 3)), ("yaw", (n,))):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"Problem.{name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"Problem.{name} has non-finite values")
            arrays[name] = a
        if n < 1 or not all(isinstance(s, ObjectShape) for s in self.shapes):
            raise ValueError("Problem.shapes must be a non-empty sequence of ObjectShape")
        if np.any(arrays["table_half_extents"] <= 0):
            raise ValueError("Problem.table_half_extents must be positive")
        if self.split not in SPLITS:
            raise ValueError(f"Problem.split must be one of {SPLITS}, got {self.split!r}")
        groups = np.arange(n) if self.groups is None else np.asarray(self.groups)
        if groups.shape != (n,) or not np.issubdtype(groups.dtype, np.integer):
            raise ValueError(f"Problem.groups must be integers of shape {(n,)}, got "
                             f"{groups.dtype} {groups.shape}")
        arrays["groups"] = groups.astype(np.int64)
        for name, a in arrays.items():
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "shapes", tuple(self.shapes))
        object.__setattr__(self, "table_height", float(self.table_height))
        object.__setattr__(self, "seed", int(self.seed))

    @property
    def num_objects(self) -> int:
        """n, the number of objects."""
        return len(self.shapes)

    @property
    def grouped(self) -> bool:
        """Whether some objects share a group (look-alikes: goals are filled group-wise)."""
        return len(np.unique(self.groups)) < self.num_objects


def placed_footprint(shape: ObjectShape, pos, yaw: float) -> np.ndarray:
    """f64[K,2] world xy footprint polygon (CCW) of `shape` at bottom-centre `pos`, `yaw`."""
    c, s = np.cos(yaw), np.sin(yaw)
    return shape.footprint() @ np.array([[c, s], [-s, c]]) + np.asarray(pos, float)[:2]


def _separated(pa: np.ndarray, pb: np.ndarray) -> bool:
    """Separating-axis test for two convex polygons (touching counts as overlapping)."""
    for poly in (pa, pb):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        proj_a, proj_b = pa @ normals.T, pb @ normals.T
        if np.any((proj_a.min(0) > proj_b.max(0)) | (proj_b.min(0) > proj_a.max(0))):
            return True
    return False


def _point_segment_distance(points: np.ndarray, poly: np.ndarray) -> float:
    """Smallest distance from any of points[K,2] to any edge of poly[M,2]."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None]
    t = np.clip(np.sum(ap * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-18), 0.0, 1.0)
    return float(np.linalg.norm(ap - t[..., None] * ab, axis=-1).min())


def polygon_distance(pa: np.ndarray, pb: np.ndarray) -> float:
    """Euclidean distance between two convex polygons f[K,2] (0 if they intersect)."""
    if not _separated(pa, pb):
        return 0.0
    return min(_point_segment_distance(pa, pb), _point_segment_distance(pb, pa))


def objects_overlap(shape_a: ObjectShape, pos_a, yaw_a: float, shape_b: ObjectShape,
                    pos_b, yaw_b: float, margin: float = 0.0) -> bool:
    """Whether two placed objects' footprints intersect or lie closer than `margin` (m).

    Exact 2-D convex polygon test on the xy footprints (heights are ignored: objects
    rest on the table). Positions are bottom-centres (world, m), yaws in rad.
    """
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    gap = np.linalg.norm(np.asarray(pos_a, float)[:2] - np.asarray(pos_b, float)[:2])
    if gap > shape_a.footprint_radius + shape_b.footprint_radius + margin:
        return False
    pa, pb = placed_footprint(shape_a, pos_a, yaw_a), placed_footprint(shape_b, pos_b, yaw_b)
    if margin == 0.0:
        return not _separated(pa, pb)
    return polygon_distance(pa, pb) < margin


def footprint_inside_table(table_center, table_half_extents, shape: ObjectShape, pos,
                           yaw: float, margin: float = 0.0) -> bool:
    """Whether the placed footprint lies inside the table top shrunk by `margin` (m)."""
    poly = placed_footprint(shape, pos, yaw) - np.asarray(table_center, float)
    return bool(np.all(np.abs(poly) <= np.asarray(table_half_extents, float) - margin))


def sample_table(rng, config):
    depth = rng.uniform(*config.table_depth_range)
    far = config.table_near_edge_x + depth
    max_half_width = np.sqrt(max(config.max_reach**2 - far**2, 0.0))
    lo, hi = config.table_width_range[0] / 2, config.table_width_range[1] / 2
    half_width = rng.uniform(lo, max(lo, min(hi, max_half_width)))
    return (np.array([config.table_near_edge_x + depth / 2, 0.0]),
            np.array([depth / 2, half_width]))


def _inflated_area(shapes, clearance: float) -> float:
    """Total footprint area grown by clearance/2 on every side (Minkowski sum, m^2)."""
    total = 0.0
    for s in shapes:
        poly = s.footprint()
        nxt = np.roll(poly, -1, axis=0)
        area = 0.5 * np.sum(poly[:, 0] * nxt[:, 1] - nxt[:, 0] * poly[:, 1])
        perimeter = np.linalg.norm(nxt - poly, axis=1).sum()
        total += area + perimeter * clearance / 2 + np.pi * (clearance / 2) ** 2
    return float(total)


def layout_ok(shapes, pos, yaw, center, half, config) -> bool:
    """All footprints inside the table, far enough from the base and from each other."""
    for i, s in enumerate(shapes):
        if np.linalg.norm(pos[i, :2]) < config.min_reach:
            return False
        if not footprint_inside_table(center, half, s, pos[i], yaw[i], config.edge_margin):
            return False
        for j in range(i):
            if objects_overlap(s, pos[i], yaw[i], shapes[j], pos[j], yaw[j], config.clearance):
                return False
    return True


def scatter(rng, shapes, yaw, center, half, config, fixed=None):
    """Rejection-samples collision-free positions f64[n,3] (random sequential scatter);
    None when an object won't fit. `fixed` f64[k,3] (k < n): the first k objects' given
    positions, which the others avoid."""
    pos = np.zeros((len(shapes), 3))
    pos[:, 2] = config.table_height
    first = 0 if fixed is None else len(fixed)
    if first:
        pos[:first] = fixed
    radii = np.array([s.footprint_radius for s in shapes])
    for i, s in enumerate(shapes):
        if i < first:
            continue
        for _ in range(config.placement_tries):
            pos[i, :2] = center + rng.uniform(-1.0, 1.0, 2) * (half - config.edge_margin)
            if np.linalg.norm(pos[i, :2]) < config.min_reach:
                continue
            if not footprint_inside_table(center, half, s, pos[i], yaw[i], config.edge_margin):
                continue
            gaps = np.linalg.norm(pos[:i, :2] - pos[i, :2], axis=1)
            near = np.flatnonzero(gaps <= radii[:i] + radii[i] + config.clearance)
            if not any(objects_overlap(s, pos[i], yaw[i], shapes[j], pos[j], yaw[j],
                                       config.clearance) for j in near):
                break
        else:
            return None
    return pos


def _random_derangement(rng, n: int) -> np.ndarray:
    """Uniform random permutation without fixed points (rejection; P(accept) ~ 1/e)."""
    while True:
        perm = rng.permutation(n)
        if np.all(perm != np.arange(n)):
            return perm


def deranged_goals(rng, shapes, start, yaw, center, half, config, groups=None):
    """Goals f64[n,3] that permute the start placements so that every object goes where an
    object of another group stood (groups None: another object), with a valid layout;
    None after `config.derangement_tries` permutations."""
    groups = np.arange(len(shapes)) if groups is None else np.asarray(groups)
    for _ in range(config.derangement_tries):
        sigma = _random_derangement(rng, len(shapes))
        if np.any(groups[sigma] == groups):
            continue
        goal = start[sigma]
        if layout_ok(shapes, goal, yaw, center, half, config):
            return goal
    return None


def _validate_config(config: ProblemConfig):
    for name in ("table_depth_range", "table_width_range"):
        lo, hi = getattr(config, name)
        if not 0 < lo <= hi:
            raise ValueError(f"ProblemConfig.{name} must satisfy 0 < lo <= hi, got {(lo, hi)}")
    if config.clearance < 0 or config.edge_margin < 0:
        raise ValueError("ProblemConfig.clearance and edge_margin must be >= 0")
    if min(config.max_attempts, config.placement_tries, config.derangement_tries) < 1:
        raise ValueError("ProblemConfig attempt counts must be >= 1")
    if config.table_near_edge_x + config.table_depth_range[0] >= config.max_reach:
        raise ValueError("ProblemConfig: the table's far edge is beyond max_reach")


def check_problem_args(seed, num_objects, split, shapes=None, require_standing=True):
    """ValueError naming the problem for a bad seed, object count, split or shape list
    (with `require_standing`: a shape whose centre of mass is not STAND_MARGIN inside its
    base, which would fall over or tip at the slightest push)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(num_objects, bool) or not isinstance(num_objects, (int, np.integer)) \
            or num_objects < 2:
        raise ValueError(f"num_objects must be an integer >= 2, got {num_objects!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if shapes is None:
        return
    if len(shapes) != num_objects:
        raise ValueError(f"got {len(shapes)} shapes for num_objects={num_objects}")
    for k, s in enumerate(shapes):
        if not isinstance(s, ObjectShape):
            raise ValueError(f"shapes[{k}] must be an ObjectShape, got {type(s).__name__}")
        margin = standing_margin(s) if require_standing else np.inf
        if margin < STAND_MARGIN:
            raise ValueError(
                f"shapes[{k}] ({s.name!r}) cannot stand on its base: its centre of mass lies "
                f"{margin * 1000:.1f} mm inside the base (negative: outside), less than the "
                f"{STAND_MARGIN * 1000:.0f} mm needed; rest it on a stable face "
                f"(load_mesh_shape(path, rest_on_stable_face=True)) or pass "
                f"require_standing=False")


def problem_rng(split: str, seed: int, stream: int | None = None) -> np.random.Generator:
    """The generator of problem `seed` of `split`; `stream` separates other problem
    families (suites) from the paper's problems, which have none."""
    words = [SPLIT_TAGS[split], int(seed)] + ([] if stream is None else [int(stream)])
    return np.random.default_rng(words)


def generate_problem(seed: int, num_objects: int, split: str = "train",
                     config: ProblemConfig = ProblemConfig(),
                     shapes: Sequence[ObjectShape] | None = None, *,
                     require_standing: bool = True, stream: int | None = None) -> Problem:
    """Draws a reproducible rearrangement problem.

    Args:
      seed: non-negative integer; same (seed, num_objects, split, config) -> same problem.
      num_objects: n >= 2.
      split: "train" or "test" (object families and the seed stream).
      config: table and placement parameters.
      shapes: optional n user objects (e.g. from `load_mesh_shape`) instead of sampled ones;
        those without a colour (`has_color` False) get distinct ones.
      require_standing: reject user shapes that cannot stand on their base (ValueError).
      stream: an extra seed word for problem families other than the paper's (None).
    Raises:
      ValueError for bad arguments, or when n objects do not fit after
      `config.max_attempts` full resamples.
    """
    check_problem_args(seed, num_objects, split, shapes, require_standing)
    _validate_config(config)
    rng = problem_rng(split, seed, stream)
    user = None if shapes is None else with_distinct_colors(shapes)
    for _ in range(config.max_attempts):
        center, half = sample_table(rng, config)
        objs = user if user is not None else tuple(
            sample_shape(rng, split) for _ in range(num_objects))
        yaw = rng.uniform(-np.pi, np.pi, num_objects)
        if _inflated_area(objs, config.clearance) > _MAX_DENSITY * np.prod(
                2 * (half - config.edge_margin)):
            continue  # Random scattering cannot reach this density: skip the search.
        start = scatter(rng, objs, yaw, center, half, config)
        if start is None:
            continue
        goal = deranged_goals(rng, objs, start, yaw, center, half, config)
        if goal is not None:
            return Problem(table_half_extents=half, table_height=config.table_height,
                           shapes=objs, start_pos=start, goal_pos=goal, yaw=yaw,
                           seed=int(seed), split=split, table_center=center)
    raise ValueError(
        f"could not fit {num_objects} objects (clearance {config.clearance} m) on a table "
        f"within {config.max_attempts} attempts (seed {seed}, split {split!r}); use fewer "
        f"objects, a larger table or a smaller clearance")
