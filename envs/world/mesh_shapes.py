"""User meshes as tabletop objects: any mesh file trimesh reads, turned into a convex
`ObjectShape`, and the faces a convex hull rests on stably.
"""

from __future__ import annotations

import os

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from envs.world.hull_geometry import rotation_to_down
from envs.world.objects import ObjectShape, hull_shape

MAX_MESH_FILE_BYTES = 512 * 2**20  # load_mesh_shape refuses larger files.
HULL_INPUT_LIMIT = 50_000  # Above this many vertices a mesh is thinned before its hull.
HULL_GRID_CELLS = 64  # Thinning grid per axis: the hull is kept to within 1/64 of the size.
MIN_THICKNESS = 1e-4  # A user mesh thinner than this fraction of its size (2 V / A) is flat.
MESH_RGBA = (0.35, 0.55, 0.8, 1.0)  # Colour of a mesh without colours until a problem gives it one.


def _thin_for_hull(points: np.ndarray, cells: int = HULL_GRID_CELLS) -> np.ndarray:
    """At most one point per cell of a cells^3 grid over the bounding box (the point of
    each cell farthest from the centroid): the convex hull of the result is within one
    cell of the full hull, and computing it takes a fraction of a second."""
    lo, hi = points.min(0), points.max(0)
    index = np.minimum(((points - lo) / (hi - lo) * cells).astype(np.int64), cells - 1)
    code = (index[:, 0] * cells + index[:, 1]) * cells + index[:, 2]
    centred = points - points.mean(0)
    dist = np.einsum("ij,ij->i", centred, centred)
    best = np.full(cells**3, -np.inf)
    np.maximum.at(best, code, dist)
    keep = np.flatnonzero(dist == best[code])
    _, first = np.unique(code[keep], return_index=True)  # one point per cell on ties
    return points[keep[first]]


def _mesh_rgba(mesh) -> tuple[float, float, float, float] | None:
    """Mean colour of a mesh's vertex or face colours, or its material's main colour;
    None when the file has none."""
    visual = getattr(mesh, "visual", None)
    kind = getattr(visual, "kind", None)
    try:
        if kind == "vertex":
            colours = np.asarray(visual.vertex_colors, np.float64)
        elif kind == "face":
            colours = np.asarray(visual.face_colors, np.float64)
        elif kind == "texture" and getattr(visual.material, "main_color", None) is not None:
            colours = np.asarray(visual.material.main_color, np.float64)[None]
        else:
            return None
    except Exception:  # noqa: BLE001 - a malformed colour table is no colour
        return None
    if colours.ndim != 2 or colours.shape[1] < 3 or not np.all(np.isfinite(colours)):
        return None
    rgb = np.clip(colours[:, :3].mean(0) / 255.0, 0.0, 1.0)
    return (*map(float, rgb), 1.0)


def tipping_angles(hull: "trimesh.Trimesh") -> tuple[list[np.ndarray], np.ndarray]:
    """The faces a convex hull can rest on and how stably: (outward unit normals, one
    per planar face, tipping angle f64[F] in rad). The tipping angle of a face is
    atan(margin / height) of the solid's centre of mass (uniform density): how far the
    resting object must tilt before it falls (negative: it falls at once)."""
    com = np.asarray(hull.center_mass, np.float64)
    groups = [list(f) for f in hull.facets]
    in_facet = np.zeros(len(hull.faces), bool)
    for g in groups:
        in_facet[g] = True
    groups += [[f] for f in np.flatnonzero(~in_facet)]
    normals, angles = [], []
    for g in groups:
        n = np.asarray(hull.face_normals[g[0]], np.float64)
        pts = np.asarray(hull.vertices[np.unique(hull.faces[g])], np.float64)
        rot = rotation_to_down(n)
        local, c = pts @ rot.T, com @ rot.T
        height = c[2] - local[:, 2].min()
        try:
            face = ConvexHull(local[:, :2])
        except (QhullError, ValueError):
            continue
        margin = -(face.equations[:, :2] @ c[:2] + face.equations[:, 2]).max()
        normals.append(n)
        angles.append(np.arctan2(margin, height))
    return normals, np.array(angles)


def stable_rest_rotation(hull) -> np.ndarray:
    """f64[3,3] rotation that turns a convex hull (trimesh) onto its most stable face (the
    largest tipping angle, `tipping_angles`), that face down, and about z so that the
    smallest rectangle around its footprint is axis-aligned (its bounding box is tight)."""
    normals, angles = tipping_angles(hull)
    rot = rotation_to_down(normals[int(np.argmax(angles))])
    v = np.asarray(hull.vertices, np.float64) @ rot.T
    ring = v[ConvexHull(v[:, :2]).vertices, :2]
    edges = np.roll(ring, -1, axis=0) - ring
    yaws = np.arctan2(edges[:, 1], edges[:, 0])
    c, s = np.cos(yaws), np.sin(yaws)
    u = ring @ np.stack([c, s])  # [K, E] coordinates along each edge direction
    w = ring @ np.stack([-s, c])
    area = np.ptp(u, axis=0) * np.ptp(w, axis=0)
    yaw = -yaws[int(np.argmin(area))]
    turn = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    return turn @ rot


def _rest_on_stable_face(hull) -> np.ndarray:
    """Vertices f64[V,3] of a convex hull turned by `stable_rest_rotation`."""
    return np.asarray(hull.vertices, np.float64) @ stable_rest_rotation(hull).T


def load_mesh_shape(path, size: float = 0.06, rgba=None, name: str | None = None,
                    rest_on_stable_face: bool = False) -> ObjectShape:
    """Turns any mesh file trimesh loads (OBJ, STL, PLY, GLB, ...) into a tabletop object.

    The mesh keeps its orientation (z up), or with `rest_on_stable_face` is turned to
    rest on the face of its convex hull it stands on most stably (largest tipping angle,
    see `tipping_angles`). It is replaced by the convex hull of its vertices, simplified
    to <= 32 vertices by farthest-point sampling of the hull vertices after keeping its
    base (the vertices within BASE_TOLERANCE of the bottom, flattened onto it; at most
    MAX_BASE_VERTICES of them), so that a mesh that stands still stands; recentred to the
    object frame and uniformly scaled so that its largest bounding-box extent is `size`.
    Whether it can stand is checked by `generate_problem` (`standing_margin`).

    Only the vertices matter: a mesh that is not watertight, has holes, inverted or
    missing faces, or is a bare triangle soup or vertex list gives the hull of its
    vertices. Large meshes load in bounded time: with more than HULL_INPUT_LIMIT vertices
    the cloud is first thinned to one point per cell of a 64^3 grid (a 10^6-face mesh
    takes a few seconds, mostly parsing); files over MAX_MESH_FILE_BYTES are refused.

    Args:
      path: mesh file.
      size: largest extent after scaling (m), in [0.02, 0.15].
      rgba: colour; None: the mean of the file's vertex or face colours (or its
        material's), and for a file without colours a placeholder (`has_color` False)
        that `generate_problem` replaces with a colour distinct from the others'.
      name: shape name; the file's stem when None.
      rest_on_stable_face: turn the mesh onto its most stable face first.
    Raises:
      ValueError naming the file if it is missing, too large, not a mesh trimesh can
      read (random bytes, text), empty, has NaN/inf vertices or fewer than 4, or has zero
      volume (all vertices on a point, line or plane, up to MIN_THICKNESS).
    """
    path = os.fspath(path)
    if not 0.02 <= float(size) <= 0.15:
        raise ValueError(f"size must be in [0.02, 0.15] m, got {size}")
    if not os.path.isfile(path):
        raise ValueError(f"mesh file {path!r} does not exist")
    if os.path.getsize(path) > MAX_MESH_FILE_BYTES:
        raise ValueError(f"mesh file {path!r} is {os.path.getsize(path) / 2**20:.0f} MB, more "
                         f"than the {MAX_MESH_FILE_BYTES // 2**20} MB load_mesh_shape reads")
    try:
        # process=False: no vertex merging or repair (only the vertices' hull is used)
        loaded = trimesh.load(path, force="mesh", process=False)
        points = np.asarray(loaded.vertices, dtype=np.float64)
    except Exception as exc:  # trimesh raises many types for malformed files.
        raise ValueError(f"mesh file {path!r} could not be read: {exc}") from exc
    if points.ndim != 2 or points.shape[1:] != (3,) or points.shape[0] == 0:
        raise ValueError(f"mesh file {path!r} is empty or not a mesh (no vertices read)")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"mesh file {path!r} has NaN or inf vertices")
    if len(points) < 4 or (len(points) <= HULL_INPUT_LIMIT
                           and len(np.unique(points, axis=0)) < 4):
        raise ValueError(f"mesh file {path!r} has fewer than 4 distinct vertices")
    extent = points.max(0) - points.min(0)
    if not np.all(np.isfinite(extent)) or extent.max() <= 0 \
            or extent.min() < 1e-6 * extent.max():
        raise ValueError(f"mesh file {path!r} has zero volume (flat or degenerate)")
    points = (points - points.mean(0)) * (float(size) / extent.max())
    if len(points) > HULL_INPUT_LIMIT:
        points = _thin_for_hull(points)
    try:
        hull = trimesh.convex.convex_hull(points)
    except Exception as exc:
        raise ValueError(f"mesh file {path!r} has no 3-D convex hull: {exc}") from exc
    # 2 V / A is the thickness of a slab: a plane stored in float32 far from the origin
    # gets a hull a fraction of a micrometre thick, which is no object to simulate
    if not hull.volume > 0 or not 2 * hull.volume / hull.area > MIN_THICKNESS * float(size):
        raise ValueError(f"mesh file {path!r} has zero volume (flat or degenerate: thinner "
                         f"than {MIN_THICKNESS:g} of its size)")
    stem = os.path.splitext(os.path.basename(path))[0]
    colour = _mesh_rgba(loaded) if rgba is None else tuple(rgba)
    vertices = _rest_on_stable_face(hull) if rest_on_stable_face else np.asarray(hull.vertices)
    shape = hull_shape(vertices, name or stem, "mesh", colour or MESH_RGBA, keep_base=True)
    # Farthest-point simplification may shrink the hull slightly: restore the size.
    ext = shape.vertices.max(0) - shape.vertices.min(0)
    return ObjectShape(shape.name, "mesh", shape.vertices * (float(size) / ext.max()),
                       shape.faces, shape.rgba, has_color=colour is not None)
