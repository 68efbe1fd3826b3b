"""Vectorised footprint tests of one problem, for the expert's buffer search.

Objects only translate (fixed yaws), so object j placed at xy point s meets object k at
xy point p exactly when s - p lies in the Minkowski difference C_jk = F_k + (-F_j) of
their placed footprints F (convex polygons about the bottom centre). C_jk is built once
per ordered pair; then testing K candidate points against m obstacles is one batched
point-in-convex-polygon (and point-to-polygon distance) computation, with the same
answer as `envs.world.problems.objects_overlap` (touching counts as overlapping; with a
margin, closer than the margin counts).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from envs.world.problems import Problem, placed_footprint


def _minkowski_difference(fa: np.ndarray, fb: np.ndarray) -> np.ndarray:
    """f64[E,2] CCW convex polygon {a - b : a in fa, b in fb} of two convex polygons."""
    points = (fa[:, None, :] - fb[None, :, :]).reshape(-1, 2)
    return points[ConvexHull(points).vertices]  # scipy lists 2-D hulls counter-clockwise


class FootprintGeometry:
    """Minkowski differences of every ordered object pair of `problem`.

    Attributes:
      polygons: f64[n,n,E,2] C_jk (row j = the object placed, column k = the obstacle),
        padded to E vertices by repeating the last one (a zero-length edge changes
        neither the inside test nor the distance).
    """

    def __init__(self, problem: Problem):
        n = problem.num_objects
        feet = [placed_footprint(problem.shapes[i], np.zeros(3), problem.yaw[i])
                for i in range(n)]
        hulls = [[_minkowski_difference(feet[k], feet[j]) if j != k else feet[j][:1]
                  for k in range(n)] for j in range(n)]
        size = max(len(h) for row in hulls for h in row)
        self.polygons = np.stack([np.stack([np.concatenate([h, np.repeat(h[-1:], size - len(h),
                                                                          0)])
                                            for h in row]) for row in hulls])
        self.num_objects = n

    def conflicts(self, j: int, points: np.ndarray, others: np.ndarray, centres: np.ndarray,
                  margin: float) -> np.ndarray:
        """bool[K,m]: object j at points[K] (xy or xyz, m) overlaps object others[m] at
        centres[m] (xy or xyz), or comes closer than `margin` (m) when margin > 0."""
        return self.pair_conflicts(np.full(len(others), j), points, others, centres,
                                   margin)

    def pair_gaps(self, placed: np.ndarray, points: np.ndarray, others: np.ndarray,
                  centres: np.ndarray, exact: bool = True) -> np.ndarray:
        """f64[K,m] footprint distance (m, 0 when they meet) of object placed[m] at points[K]
        to object others[m] at centres[m].

        Points are shared by the columns (K,2 or K,3), or per column (f[K,m,2|3]). With
        exact=False only the zero test is made (1.0 stands for "apart").
        """
        poly = self.polygons[np.asarray(placed, int), np.asarray(others, int)]  # [m,E,2]
        points = np.asarray(points, np.float64)
        pts = points[..., :2] if points.ndim == 3 else points[:, None, :2]  # [K,m|1,2]
        q = pts - np.asarray(centres, np.float64)[None, :, :2]  # [K,m,2]
        return _polygon_gaps(poly[None], q, exact)

    def gaps_of_pairs(self, placed: np.ndarray, points: np.ndarray, others: np.ndarray,
                      centres: np.ndarray) -> np.ndarray:
        """f64[P] footprint distance (m, 0 when they meet) of object placed[p] at points[p]
        to object others[p] at centres[p] (all of length P)."""
        poly = self.polygons[np.asarray(placed, int), np.asarray(others, int)]  # [P,E,2]
        q = np.asarray(points, np.float64)[:, :2] - np.asarray(centres, np.float64)[:, :2]
        return _polygon_gaps(poly, q, True)

    def pair_conflicts(self, placed: np.ndarray, points: np.ndarray, others: np.ndarray,
                       centres: np.ndarray, margin: float) -> np.ndarray:
        """bool[K,m]: object placed[m] at points[K] meets object others[m] at centres[m],
        or comes closer than `margin` (m) when margin > 0 (points as for `pair_gaps`)."""
        gaps = self.pair_gaps(placed, points, others, centres, exact=margin > 0.0)
        return gaps <= 0.0 if margin <= 0.0 else gaps < margin

    def goal_blockers(self, goal_pos: np.ndarray, positions: np.ndarray, pending: np.ndarray,
                      margin: float) -> np.ndarray:
        """bool[n,n] dependency graph: [i,k] when pending object i's goal and object k
        (k != i) at its current position are within `margin` (m)."""
        n = self.num_objects
        rows, cols = np.nonzero(~np.eye(n, dtype=bool) & pending[:, None])
        adj = np.zeros((n, n), bool)
        if len(rows):
            adj[rows, cols] = self.pair_conflicts(rows, goal_pos[rows][None], cols,
                                                  positions[cols], margin)[0]
        return adj


def _polygon_gaps(poly: np.ndarray, q: np.ndarray, exact: bool) -> np.ndarray:
    """f64[...] distance of points q[...,2] to the convex CCW polygons poly[...,E,2]
    (broadcast together; 0 inside or on the boundary; 1.0 outside when not exact)."""
    ab = np.roll(poly, -1, axis=-2) - poly
    aq = q[..., None, :] - poly  # [...,E,2]
    cross = ab[..., 0] * aq[..., 1] - ab[..., 1] * aq[..., 0]
    inside = np.all(cross >= 0.0, axis=-1)
    if not exact:
        return np.where(inside, 0.0, 1.0)
    t = np.clip(np.sum(aq * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-18), 0.0, 1.0)
    gap = np.linalg.norm(aq - t[..., None] * ab, axis=-1).min(-1)
    return np.where(inside, 0.0, gap)
