"""Convex-hull geometry of object vertices (numpy, metres): hulls with outward faces,
centres of mass, polygon centroids, farthest-point simplification and rotations.

Shared by the object shapes (`envs.world.objects`), user meshes (`envs.world.mesh_shapes`),
real objects and their convex decompositions.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

BASE_TOLERANCE = 1e-4  # Vertices this close above the bottom form the base (m).
MAX_BASE_VERTICES = 16  # Simplification keeps at most this many base vertices.


def solid_center_of_mass(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray]:
    """(6 x volume, centre of mass f64[3]) of a convex solid: tetrahedra from the vertex
    mean (inside the hull) to each face."""
    inner, tri = vertices.mean(0), vertices[faces]
    weight = np.abs(np.linalg.det(tri - inner))
    return float(weight.sum()), ((inner + tri.sum(1)) / 4.0 * weight[:, None]).sum(0) / weight.sum()


def convex_hull(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices f64[V,3], faces int[F,3]) of the hull, faces wound outward."""
    hull = ConvexHull(points)
    index = np.full(len(points), -1)
    index[hull.vertices] = np.arange(len(hull.vertices))
    faces = index[hull.simplices]
    vertices = points[hull.vertices]
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("fk,fk->f", normals, hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, ::-1]
    return vertices, faces


def polygon_centroid(poly: np.ndarray) -> np.ndarray:
    """Area centroid of a simple polygon f[K,2] (shoelace formula)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def farthest_point_subset(points: np.ndarray, k: int, initial=None) -> np.ndarray:
    """Indices of k points chosen by farthest-point sampling, starting at the extremes
    (or after the indices `initial`, which are kept)."""
    if initial is None:
        start = int(np.argmax(np.linalg.norm(points - points.mean(0), axis=1)))
        chosen = [start]
        dist = np.linalg.norm(points - points[start], axis=1)
    else:
        chosen = [int(i) for i in initial]
        dist = np.linalg.norm(points[:, None] - points[chosen][None], axis=-1).min(1)
    for _ in range(k - len(chosen)):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.array(sorted(set(chosen)))


def base_preserving_subset(vertices: np.ndarray, k: int) -> np.ndarray:
    """Indices of k hull vertices (farthest-point sampling) that keep the base: the
    corners of the footprint of the vertices within BASE_TOLERANCE of the bottom, which
    are flattened onto it (in place), at most MAX_BASE_VERTICES of them."""
    z0 = vertices[:, 2].min()
    base = np.flatnonzero(vertices[:, 2] <= z0 + BASE_TOLERANCE)
    try:
        corners = base[ConvexHull(vertices[base, :2]).vertices]
    except (QhullError, ValueError):  # fewer than 3 base points or no area: no base
        return farthest_point_subset(vertices, k)
    vertices[base, 2] = z0
    if len(corners) > MAX_BASE_VERTICES:
        corners = corners[farthest_point_subset(vertices[corners, :2], MAX_BASE_VERTICES)]
    return farthest_point_subset(vertices, k, initial=corners)


def rotation_to_down(normal: np.ndarray) -> np.ndarray:
    """f64[3,3] rotation taking the unit vector `normal` to (0, 0, -1) (Rodrigues)."""
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(normal, down)
    sin, cos = np.linalg.norm(axis), float(normal @ down)
    if sin < 1e-12:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / sin
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * skew + (1 - cos) * skew @ skew

