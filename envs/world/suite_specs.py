"""The problem suites' specs: a frozen dataclass per distribution, its docstring stating it.

`Suite` is their base: a name, a version raised whenever the distribution changes, an
extra seed word (`stream`), an object range and the table parameters. The registry of
named suites and the evaluation seeds are `envs.world.suites`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np

from envs.world import packing, problems
from envs.world.objects import ObjectShape, sample_shape
from envs.world.problems import Problem, ProblemConfig


@dataclasses.dataclass(frozen=True)
class Suite:
    """A named, versioned family of problems (the base of the specs in SUITES)."""

    name: ClassVar[str] = ""
    version: ClassVar[int] = 1
    stream: ClassVar[int | None] = None  # extra seed word (None: the paper's streams)
    object_range: ClassVar[tuple[int, int]] = (2, 12)  # fewest and most objects
    config: ProblemConfig = ProblemConfig()  # table and placement parameters

    def generate(self, seed: int, num_objects: int, split: str = "test") -> Problem:
        """Problem `seed` of this suite with `num_objects` objects of `split`."""
        raise NotImplementedError

    def check_objects(self, num_objects: int) -> None:
        """ValueError naming the suite when `num_objects` is outside its range."""
        lo, hi = self.object_range
        if isinstance(num_objects, bool) or not isinstance(num_objects, (int, np.integer)) \
                or not lo <= num_objects <= hi:
            raise ValueError(f"suite {self.name!r} has {lo}..{hi} objects per problem, got "
                             f"{num_objects!r}")

    def objects_of(self, index: int) -> int:
        """Objects in problem `index` when none are asked for: the range in turn."""
        lo, hi = self.object_range
        return lo + index % (hi - lo + 1)

    def _rng(self, seed: int, num_objects: int, split: str) -> np.random.Generator:
        self.check_objects(num_objects)
        problems.check_problem_args(seed, num_objects, split)
        return problems.problem_rng(split, seed, self.stream)

    def _problem(self, seed, split, shapes, yaw, center, half, start, goal,
                 groups=None) -> Problem:
        """The Problem of a drawn table (`center`, `half`), objects and placements."""
        return Problem(table_half_extents=half, table_height=self.config.table_height,
                       shapes=shapes, start_pos=start, goal_pos=goal, yaw=yaw,
                       seed=int(seed), split=split, table_center=center, groups=groups)


@dataclasses.dataclass(frozen=True)
class PaperSuite(Suite):
    """The paper's problems: 2-12 unseen objects (test split) scattered at random with
    2 cm gaps on a 0.40-0.55 x 0.55-0.85 m table; every object goes where another stood
    (a derangement of the start placements). The footprints cover about 6 % of the
    usable top at 5 objects and 9 % at 8 (3-16 %)."""

    name: ClassVar[str] = "paper"

    def generate(self, seed, num_objects, split="test"):
        self.check_objects(num_objects)
        return problems.generate_problem(seed, num_objects, split, self.config)


@dataclasses.dataclass(frozen=True)
class CrowdSuite(Suite):
    """Crowds: 10-16 objects on the paper's tables, scattered with 2 cm gaps, goals a
    derangement of the start placements (the paper's rule). Long horizons and many
    pairs for the collision checks; the footprints cover about 14 % of the usable top
    (6-22 %)."""

    name: ClassVar[str] = "crowd"
    stream: ClassVar[int | None] = 0xC40D
    object_range: ClassVar[tuple[int, int]] = (10, 16)
    config: ProblemConfig = ProblemConfig(max_attempts=200, derangement_tries=200)

    def generate(self, seed, num_objects, split="test"):
        self.check_objects(num_objects)
        return problems.generate_problem(seed, num_objects, split, self.config,
                                         stream=self.stream)


@dataclasses.dataclass(frozen=True)
class SmallSuite(Suite):
    """Small problems: 2-3 objects on the paper's tables. In a `close_fraction` share of
    problems objects 0 and 1 stand close together (footprint gap drawn uniformly in
    [clearance, clearance + close_gap]) and swap places, a third object going to a free
    spot of its own; the other problems are the paper's (a derangement of scattered
    starts). A swap of two needs a storage move whatever the gap."""

    name: ClassVar[str] = "small"
    stream: ClassVar[int | None] = 0x5A11
    object_range: ClassVar[tuple[int, int]] = (2, 3)
    close_fraction: float = 0.5  # share of problems with a close pair that swaps
    close_gap: float = 0.03  # the close pair's gap exceeds the clearance by at most this (m)

    def generate(self, seed, num_objects, split="test"):
        rng = self._rng(seed, num_objects, split)
        config = self.config
        close = rng.uniform() < self.close_fraction
        for _ in range(config.max_attempts):
            center, half = problems.sample_table(rng, config)
            shapes = tuple(sample_shape(rng, split) for _ in range(num_objects))
            yaw = rng.uniform(-np.pi, np.pi, num_objects)
            if close:
                start, goal = self._close_swap(rng, shapes, yaw, center, half)
            else:
                start = problems.scatter(rng, shapes, yaw, center, half, config)
                goal = None if start is None else problems.deranged_goals(
                    rng, shapes, start, yaw, center, half, config)
            if goal is not None:
                return self._problem(seed, split, shapes, yaw, center, half, start, goal)
        raise ValueError(f"suite 'small'': no problem for seed {seed} in "
                         f"{config.max_attempts} attempts")

    def _close_swap(self, rng, shapes, yaw, center, half):
        """(start, goal) f64[n,3] with objects 0 and 1 close and swapping, or (None, None)."""
        config = self.config
        first = problems.scatter(rng, shapes[:1], yaw[:1], center, half, config)
        if first is None:
            return None, None
        gap = rng.uniform(config.clearance, config.clearance + self.close_gap)
        angle = rng.uniform(-np.pi, np.pi)
        pos = np.repeat(first, 2, axis=0)
        pos[1, :2] += _distance_for_gap(shapes[0], shapes[1], yaw[0], yaw[1], angle, gap) \
            * np.array([np.cos(angle), np.sin(angle)])
        if not problems.layout_ok(shapes[:2], pos, yaw[:2], center, half, config):
            return None, None
        start = problems.scatter(rng, shapes, yaw, center, half, config, fixed=pos)
        if start is None:
            return None, None
        swapped = start[[1, 0]]
        goal = problems.scatter(rng, shapes, yaw, center, half, config, fixed=swapped)
        if goal is None or not problems.layout_ok(shapes, goal, yaw, center, half, config):
            return None, None
        return start, goal


def _distance_for_gap(shape_a: ObjectShape, shape_b: ObjectShape, yaw_a: float,
                      yaw_b: float, angle: float, gap: float) -> float:
    """Centre distance (m) along direction `angle` at which the two footprints are `gap`
    apart (bisection: the gap of two convex sets grows monotonically along a ray from
    overlap)."""
    pa = problems.placed_footprint(shape_a, np.zeros(3), yaw_a)
    direction = np.array([np.cos(angle), np.sin(angle)])
    lo, hi = 0.0, shape_a.footprint_radius + shape_b.footprint_radius + gap
    for _ in range(40):
        mid = (lo + hi) / 2
        pb = problems.placed_footprint(shape_b, np.r_[mid * direction, 0.0], yaw_b)
        lo, hi = (mid, hi) if problems.polygon_distance(pa, pb) < gap else (lo, mid)
    return hi


DENSE_CONFIG = ProblemConfig(table_near_edge_x=0.27, clearance=0.01, max_attempts=60)


@dataclasses.dataclass(frozen=True)
class DenseSuite(Suite):
    """Dense tables: 5-10 unseen objects whose footprints cover a share of the usable top
    (see `envs.world.packing`) drawn uniformly in `coverage_draw`, inside the stated band
    `coverage_band` (25-40 %, the densities of the classical buffer-rearrangement
    benchmarks), so storage spots are scarce. The table is sized from the drawn coverage:
    its near edge lies `edge_margin` short of `min_reach`, so all of it beyond the margins
    is within the Panda's reach, and the usable top's width / depth is drawn in
    `aspect_range`. Starts are packed, largest footprint first, each object at a
    uniformly drawn lattice point where it fits with `clearance` (1 cm) gaps; goals are
    packed the same way, independently of the starts, with every goal overlapping another
    object's start by at least `block_depth` and lying at least `min_shift` from the
    object's own start, so every goal is blocked."""

    name: ClassVar[str] = "dense"
    stream: ClassVar[int | None] = 0xDE45
    object_range: ClassVar[tuple[int, int]] = (5, 10)
    config: ProblemConfig = DENSE_CONFIG
    coverage_band: tuple[float, float] = (0.25, 0.40)  # stated coverage band
    coverage_draw: tuple[float, float] = (0.26, 0.39)  # drawn target coverage
    aspect_range: tuple[float, float] = (1.0, 2.0)  # usable width / depth
    lattice_step: float = 0.004  # candidate lattice spacing (m)
    block_depth: float = 0.005  # a goal overlaps another start at least this deep (m)
    min_shift: float = 0.02  # a goal lies at least this far from its own start (m)
    goal_tries: int = 5  # goal packings tried per start packing

    def generate(self, seed, num_objects, split="test"):
        rng = self._rng(seed, num_objects, split)
        config = self.config
        for _ in range(config.max_attempts):
            shapes = tuple(sample_shape(rng, split) for _ in range(num_objects))
            yaw = rng.uniform(-np.pi, np.pi, num_objects)
            table = self._table(rng, shapes)
            if table is None:
                continue
            center, half = table
            start = self._pack(rng, shapes, yaw, center, half)
            if start is None:
                continue
            for _ in range(self.goal_tries):
                goal = self._pack(rng, shapes, yaw, center, half, start)
                if goal is not None:
                    return self._problem(seed, split, shapes, yaw, center, half, start, goal)
        raise ValueError(f"suite 'dense': no problem for seed {seed} ({num_objects} objects) "
                         f"in {config.max_attempts} attempts")

    def _table(self, rng, shapes):
        """(center, half) of a table whose usable top the footprints cover at a drawn
        share, or None when it would reach beyond `max_reach` or the paper's table volume."""
        config = self.config
        area = sum(packing.polygon_area(s.footprint()) for s in shapes)
        usable = area / rng.uniform(*self.coverage_draw)
        aspect = rng.uniform(*self.aspect_range)
        depth = np.sqrt(usable / aspect) + 2 * config.edge_margin
        width = aspect * np.sqrt(usable / aspect) + 2 * config.edge_margin
        near = config.table_near_edge_x
        paper = ProblemConfig()
        if np.hypot(near + depth, width / 2) > config.max_reach \
                or near + depth > paper.table_near_edge_x + paper.table_depth_range[1] \
                or width > paper.table_width_range[1]:
            return None
        return np.array([near + depth / 2, 0.0]), np.array([depth / 2, width / 2])

    def _pack(self, rng, shapes, yaw, center, half, start=None):
        """Packed positions f64[n,3], or None; with `start`, goals (see the docstring)."""
        return packing.pack(rng, shapes, yaw, center, half, self.config, self.lattice_step,
                            start, self.block_depth, self.min_shift)


@dataclasses.dataclass(frozen=True)
class LookalikeSuite(Suite):
    """Look-alikes: 4-8 unseen objects in groups of 2 or 3 copies of one shape and one
    colour (group sizes drawn uniformly from `group_sizes`, the last cut to fit, so an
    odd count may leave one object alone; no group holds more than half the objects), on
    the paper's tables, scattered with 2 cm gaps, each copy at its own yaw. Goals permute
    the start placements so that every object goes where an object of another group
    stood. Any member of a group may fill a goal of that group (`Problem.groups`):
    success is judged group-wise (`eval.loop.metrics.displacement_stats`), and the planner's
    matching is free within a group (`nerp_jax.alignment`). The paper's real-world "sort
    into categories" task."""

    name: ClassVar[str] = "lookalike"
    stream: ClassVar[int | None] = 0x100C
    object_range: ClassVar[tuple[int, int]] = (4, 8)
    config: ProblemConfig = ProblemConfig(derangement_tries=200)
    group_sizes: tuple[int, ...] = (2, 3)  # copies per group

    def generate(self, seed, num_objects, split="test"):
        rng = self._rng(seed, num_objects, split)
        config = self.config
        for _ in range(config.max_attempts):
            sizes = self._group_sizes(rng, num_objects)
            groups = np.repeat(np.arange(len(sizes)), sizes)
            models = [sample_shape(rng, split) for _ in sizes]
            shapes = tuple(dataclasses.replace(models[g], name=f"{models[g].name}_{k}")
                           for k, g in enumerate(groups))
            center, half = problems.sample_table(rng, config)
            yaw = rng.uniform(-np.pi, np.pi, num_objects)
            start = problems.scatter(rng, shapes, yaw, center, half, config)
            if start is None:
                continue
            goal = problems.deranged_goals(rng, shapes, start, yaw, center, half, config,
                                           groups)
            if goal is not None:
                return self._problem(seed, split, shapes, yaw, center, half, start, goal,
                                     groups)
        raise ValueError(f"suite 'lookalike': no problem for seed {seed} in "
                         f"{config.max_attempts} attempts")

    def _group_sizes(self, rng, n: int) -> list[int]:
        """Group sizes drawn from `group_sizes` until they reach n (the last one cut to
        fit, so it may be 1), none larger than n / 2 so that every object can go where
        another group stood; pairs (and a single object for odd n) if no draw of 20 fits."""
        for _ in range(20):
            sizes: list[int] = []
            while sum(sizes) < n:
                sizes.append(int(rng.choice(self.group_sizes)))
            sizes[-1] -= sum(sizes) - n
            if max(sizes) <= n / 2:
                return sizes
        return [2] * (n // 2) + [1] * (n % 2)


@dataclasses.dataclass(frozen=True)
class RealSuite(Suite):
    """Real household objects: 4-8 objects drawn uniformly, with repeats, from the packaged
    meshes of `split` (`envs.world.real_objects`: test mug, can, milk carton, bread; train
    cup), each at its real size resting on its most stable face, in distinct colours,
    on the paper's tables, scattered with 2 cm gaps; every object goes where another stood
    (the paper's derangement). Collisions use each object's convex parts, the camera its
    visual mesh."""

    name: ClassVar[str] = "real"
    stream: ClassVar[int | None] = 0x4EA1
    object_range: ClassVar[tuple[int, int]] = (4, 8)

    def generate(self, seed, num_objects, split="test"):
        from envs.world.real_objects import sample_real_shape

        rng = self._rng(seed, num_objects, split)
        shapes = []
        for k in range(num_objects):
            shape = sample_real_shape(rng, split)
            shapes.append(dataclasses.replace(shape, name=f"{shape.name}_{k}"))
        return problems.generate_problem(seed, num_objects, split, self.config,
                                         shapes=shapes, stream=self.stream + 1)
