"""Dense placements: exhaustive lattice search for where a footprint fits, and coverage.

Random sequential scatter (`envs.world.problems.scatter`) tries a few hundred random
positions per object and jams far below the densities that make storage scarce. Here
every point of a lattice over the table (with a random sub-cell phase per object, so
positions are continuous in distribution) is tested at once with a vectorised
separating-axis test, and the object goes to one of the positions that fit, drawn
uniformly. Tests are exact for overlap and conservative for clearance: a candidate is
accepted when, along some footprint normal, the gap to each placed footprint is at
least the clearance, which implies a Euclidean gap at least that large.

`pack` places a set of objects this way (the dense suite's starts and goals).

Usable top: the part of the table top where a footprint may lie, i.e. the top shrunk by
`edge_margin` on every side, less the disc of radius `min_reach` around the Panda base
(object centres stay outside it). Coverage = total footprint area / usable area.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from envs.world.objects import ObjectShape
from envs.world.problems import Problem, ProblemConfig, layout_ok, placed_footprint

AREA_GRID_M = 0.001  # cell size of the grid that measures the usable area (m)


def polygon_area(poly: np.ndarray) -> float:
    """Area (m^2) of a simple polygon f[K,2] (shoelace formula)."""
    x, y = poly[:, 0], poly[:, 1]
    return float(abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) / 2.0)


def usable_area(table_center, table_half_extents, config: ProblemConfig) -> float:
    """Area (m^2) of the usable top (module docstring), measured on a 1 mm grid."""
    lo = np.asarray(table_center, float) - np.asarray(table_half_extents, float) \
        + config.edge_margin
    hi = np.asarray(table_center, float) + np.asarray(table_half_extents, float) \
        - config.edge_margin
    if np.any(hi <= lo):
        return 0.0
    xs = np.arange(lo[0] + AREA_GRID_M / 2, hi[0], AREA_GRID_M)
    ys = np.arange(lo[1] + AREA_GRID_M / 2, hi[1], AREA_GRID_M)
    reach = np.hypot(xs[:, None], ys[None, :]) >= config.min_reach
    return float(reach.mean() * np.prod(hi - lo))


def footprint_coverage(problem: Problem, config: ProblemConfig) -> float:
    """Total footprint area of `problem`'s objects / the usable top of its table."""
    area = sum(polygon_area(s.footprint()) for s in problem.shapes)
    return area / usable_area(problem.table_center, problem.table_half_extents, config)


def _unit_normals(poly: np.ndarray) -> np.ndarray:
    """f[K,2] outward unit edge normals of a CCW polygon f[K,2]."""
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def separated(poly: np.ndarray, offsets: np.ndarray, other: np.ndarray,
              gap: float) -> np.ndarray:
    """bool[C]: `poly` f[K,2] translated by each of `offsets` f[C,2] is at least `gap`
    (m) from the polygon `other` f[M,2] along one of the two polygons' edge normals
    (gap 0: exact separation; gap < 0: their overlap along some normal is less than
    -gap, so True unless they overlap by -gap along every normal)."""
    normals = np.concatenate([_unit_normals(poly), _unit_normals(other)])  # [A,2]
    a, b = poly @ normals.T, other @ normals.T  # [K,A], [M,A]
    shift = offsets @ normals.T  # [C,A]
    a_lo, a_hi = a.min(0) + shift, a.max(0) + shift
    return np.any((a_lo >= b.max(0) + gap) | (b.min(0) >= a_hi + gap), axis=1)


def fitting_positions(shape: ObjectShape, yaw: float, candidates: np.ndarray,
                      center, half, config: ProblemConfig,
                      placed: Sequence[np.ndarray], clearance: float) -> np.ndarray:
    """bool[C]: the object at each candidate xy f[C,2] lies inside the table shrunk by
    `edge_margin`, its centre at least `min_reach` from the base, and at least
    `clearance` (m) from every footprint polygon of `placed` (world xy)."""
    local = placed_footprint(shape, np.zeros(3), yaw)
    lo = np.asarray(center) - np.asarray(half) + config.edge_margin - local.min(0)
    hi = np.asarray(center) + np.asarray(half) - config.edge_margin - local.max(0)
    ok = np.all((candidates >= lo) & (candidates <= hi), axis=1)
    ok &= np.linalg.norm(candidates, axis=1) >= config.min_reach
    for other in placed:
        ok[ok] &= separated(local, candidates[ok], other, clearance)
    return ok


def lattice(rng: np.random.Generator, center, half, step: float) -> np.ndarray:
    """f[C,2] points of a square lattice of `step` (m) over the table top, shifted by a
    random phase within one cell."""
    lo = np.asarray(center) - np.asarray(half) + rng.uniform(0.0, step, 2)
    hi = np.asarray(center) + np.asarray(half)
    xs, ys = np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)


def pack(rng: np.random.Generator, shapes: Sequence[ObjectShape], yaw: np.ndarray, center,
         half, config: ProblemConfig, step: float, blocked_by: np.ndarray | None = None,
         block_depth: float = 0.0, min_shift: float = 0.0) -> np.ndarray | None:
    """Packed positions f64[n,3] (bottom-centres, m) of `shapes` at `yaw` f[n], or None
    when an object finds no place.

    Objects go largest footprint first, each to a uniformly drawn point of a fresh
    `lattice` of `step` where it fits (`fitting_positions`, `config.clearance` from the
    objects placed before). With `blocked_by` f[n,3] (the starts, when packing goals),
    object i's place must also overlap the footprint of some other object j at
    `blocked_by[j]` by at least `block_depth` along every axis of the separating-axis
    test, and lie at least `min_shift` from `blocked_by[i]`.
    """
    order = np.argsort([-polygon_area(s.footprint()) for s in shapes], kind="stable")
    pos = np.zeros((len(shapes), 3))
    pos[:, 2] = config.table_height
    placed = []
    blockers = None if blocked_by is None else [
        placed_footprint(s, p, y) for s, p, y in zip(shapes, blocked_by, yaw)]
    for i in order:
        cands = lattice(rng, center, half, step)
        ok = fitting_positions(shapes[i], yaw[i], cands, center, half, config, placed,
                               config.clearance)
        if blockers is not None:
            local = placed_footprint(shapes[i], np.zeros(3), yaw[i])
            blocked = np.zeros(len(cands), bool)
            for j, other in enumerate(blockers):
                if j != i:
                    blocked[ok] |= ~separated(local, cands[ok], other, -block_depth)
            ok &= blocked & (np.linalg.norm(cands - blocked_by[i, :2], axis=1) >= min_shift)
        choices = np.flatnonzero(ok)
        if not len(choices):
            return None
        pos[i, :2] = cands[rng.choice(choices)]
        placed.append(placed_footprint(shapes[i], pos[i], yaw[i]))
    # the lattice test is exact for overlap and conservative for clearance: a safeguard
    return pos if layout_ok(shapes, pos, yaw, center, half, config) else None
