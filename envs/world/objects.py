"""Unknown tabletop objects: convex meshes of a few procedural families, plus user meshes.

Every object is a convex hull of at most `MAX_VERTICES` vertices (MJX-friendly) in its
object frame: the centroid of its footprint (the xy convex hull) at x = y = 0, its
bottom face at z = 0, metres. Sizes suit tabletop grasping: footprint 3-8 cm across,
height 3-10 cm.

Train/test split. `sample_shape(rng, split)` draws from split-specific families and
parameter ranges, so test objects are never seen in training:

| family   | train                          | test                              |
|----------|--------------------------------|-----------------------------------|
| box      | aspect (long/short) 1.0-1.5    | aspect 1.6-2.4                    |
| prism    | regular 8 or 10 sides          | regular 9 or 11 sides             |
| capsule  | length/diameter 1.1-1.5        | length/diameter 1.6-2.1           |
| hull     | 10-16 random points            | 18-26 random points               |
| frustum  | -                              | 5-7 sided tapered prism (test only)|

Seed streams are separated by the caller (see `envs.world.problems.generate_problem`, which
seeds the generator from `(split tag, seed)`), so the same integer seed never gives the
same random draws in both splits.
"""

from __future__ import annotations

import colorsys
import dataclasses
import os
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

MAX_VERTICES = 32  # MJX handles convex meshes of up to this many vertices well.
STAND_MARGIN = 0.003  # A drawn shape's centre of mass lies this far inside its base (m).
MAX_SHAPE_DRAWS = 100  # Draws of a family's shape before sample_shape gives up.
SPLITS = ("train", "test")
FAMILIES = {
    "train": ("box", "prism", "capsule", "hull"),
    "test": ("box", "prism", "capsule", "hull", "frustum"),
}
FOOTPRINT_RANGE = (0.03, 0.08)  # Extent of the footprint's longest side (m).
HEIGHT_RANGE = (0.03, 0.10)  # Object height (m).
MAX_MESH_FILE_BYTES = 512 * 2**20  # load_mesh_shape refuses larger files.
HULL_INPUT_LIMIT = 50_000  # Above this many vertices a mesh is thinned before its hull.
HULL_GRID_CELLS = 64  # Thinning grid per axis: the hull is kept to within 1/64 of the size.
MIN_THICKNESS = 1e-4  # A user mesh thinner than this fraction of its size (2 V / A) is flat.
BASE_TOLERANCE = 1e-4  # Vertices this close above the bottom form the base (m).
MAX_BASE_VERTICES = 16  # Simplification keeps at most this many base vertices.
MESH_RGBA = (0.35, 0.55, 0.8, 1.0)  # Colour of a mesh without colours until a problem gives it one.


@dataclass(frozen=True, eq=False)
class ObjectShape:
    """A convex object in its object frame (bottom-centre origin, metres).

    Attributes:
      name: unique-ish readable name, e.g. "box_3fa2".
      family: shape family ("box", "prism", "capsule", "hull", "frustum", "mesh").
      vertices: f64[V, 3] convex hull vertices, V <= 32.
      faces: int[F, 3] triangles of the hull, outward winding.
      rgba: colour in [0, 1].
      has_color: False for a mesh loaded without colours; `generate_problem` gives such
        shapes distinct colours.
      parts: convex collision parts f64[V_k, 3] (V_k <= 32, object frame) of a
        non-convex object (`envs.world.real_objects`); empty: the hull is the collision
        geometry. The hull above stays the object's footprint, height and grasp shape.
      visual: (vertices f64[W,3], faces int[G,3]) of the mesh the camera sees, or None
        (the hull).
    """

    name: str
    family: str
    vertices: np.ndarray
    faces: np.ndarray
    rgba: tuple[float, float, float, float]
    has_color: bool = True
    parts: tuple = ()
    visual: tuple | None = None

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or not 4 <= v.shape[0] <= MAX_VERTICES:
            raise ValueError(f"ObjectShape {self.name!r}: vertices must be [V,3] with "
                             f"4 <= V <= {MAX_VERTICES}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"ObjectShape {self.name!r}: vertices are not finite")
        if f.ndim != 2 or f.shape[1] != 3 or f.size == 0 or f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"ObjectShape {self.name!r}: faces must be [F,3] indices into "
                             f"{len(v)} vertices")
        if len(self.rgba) != 4 or not all(0.0 <= c <= 1.0 for c in self.rgba):
            raise ValueError(f"ObjectShape {self.name!r}: rgba must be 4 values in [0,1]")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "rgba", tuple(float(c) for c in self.rgba))
        v.setflags(write=False)
        f.setflags(write=False)
        xy = v[:, :2]
        try:
            footprint = xy[ConvexHull(xy).vertices]
        except Exception as exc:  # qhull rejects degenerate (collinear) footprints.
            raise ValueError(f"ObjectShape {self.name!r}: footprint is degenerate") from exc
        footprint.setflags(write=False)
        object.__setattr__(self, "_footprint", footprint)
        object.__setattr__(self, "parts", tuple(_checked_part(self.name, p) for p in self.parts))
        if self.visual is not None:
            object.__setattr__(self, "visual", _checked_visual(self.name, self.visual))

    @property
    def height(self) -> float:
        """Height of the top above the bottom face (m)."""
        return float(self.vertices[:, 2].max())

    @property
    def footprint_radius(self) -> float:
        """Largest xy distance of a vertex from the object origin (m)."""
        return float(np.linalg.norm(self.vertices[:, :2], axis=1).max())

    def footprint(self) -> np.ndarray:
        """f64[K, 2] counter-clockwise convex polygon of the xy projection (object frame)."""
        return self._footprint

    def volume(self) -> float:
        """Volume of the solid (m^3): the hull's, or the sum of the parts' when it has parts."""
        if self.parts:
            return float(sum(ConvexHull(p).volume for p in self.parts))
        return float(ConvexHull(self.vertices).volume)

    def center_of_mass(self) -> np.ndarray:
        """f64[3] centre of mass of the solid at uniform density (object frame, m): of the
        hull, or of the convex parts together when it has parts."""
        if not self.parts:
            return _solid_com(self.vertices, self.faces)[1]
        masses = [_solid_com(*_convex_hull(p)) for p in self.parts]
        weight = np.array([m for m, _ in masses])
        return (np.stack([c for _, c in masses]) * weight[:, None]).sum(0) / weight.sum()


def _solid_com(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray]:
    """(6 x volume, centre of mass f64[3]) of a convex solid: tetrahedra from the vertex
    mean (inside the hull) to each face."""
    inner, tri = vertices.mean(0), vertices[faces]
    weight = np.abs(np.linalg.det(tri - inner))
    return float(weight.sum()), ((inner + tri.sum(1)) / 4.0 * weight[:, None]).sum(0) / weight.sum()


def _checked_part(name: str, part) -> np.ndarray:
    """A read-only f64[V,3] convex part of 4..MAX_VERTICES finite vertices."""
    v = np.array(part, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or not 4 <= len(v) <= MAX_VERTICES \
            or not np.all(np.isfinite(v)):
        raise ValueError(f"ObjectShape {name!r}: a part must be [V,3] finite vertices with "
                         f"4 <= V <= {MAX_VERTICES}, got {v.shape}")
    v.setflags(write=False)
    return v


def _checked_visual(name: str, visual) -> tuple[np.ndarray, np.ndarray]:
    """Read-only (vertices f64[W,3], faces int[G,3]) of a visual mesh."""
    try:
        v, f = (np.array(a) for a in visual)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"ObjectShape {name!r}: visual must be (vertices, faces)") from exc
    v, f = v.astype(np.float64), f.astype(np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.all(np.isfinite(v)) \
            or f.ndim != 2 or f.shape[1] != 3 or f.size == 0 or f.min() < 0 \
            or f.max() >= len(v):
        raise ValueError(f"ObjectShape {name!r}: visual must be finite vertices [W>=4,3] and "
                         f"faces [G,3] indexing them")
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


def _convex_hull(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def _hull_shape(points: np.ndarray, name: str, family: str, rgba,
                keep_base: bool = False) -> ObjectShape:
    """Convex hull of `points`, recentred to the footprint centroid with bottom at z=0.

    A hull of more than MAX_VERTICES vertices is simplified by farthest-point sampling;
    with `keep_base`, the vertices within BASE_TOLERANCE of the bottom are flattened onto
    it and their footprint polygon is kept first (at most MAX_BASE_VERTICES of its
    corners), so the simplified object stands on the same base."""
    vertices, faces = _convex_hull(np.asarray(points, dtype=np.float64))
    if len(vertices) > MAX_VERTICES:
        keep = (_base_preserving_subset(vertices, MAX_VERTICES) if keep_base
                else _farthest_point_subset(vertices, MAX_VERTICES))
        vertices, faces = _convex_hull(vertices[keep])
    vertices = vertices.copy()
    vertices[:, 2] -= vertices[:, 2].min()
    vertices[:, :2] -= _polygon_centroid(vertices[:, :2][ConvexHull(vertices[:, :2]).vertices])
    return ObjectShape(name, family, vertices, faces, rgba)


def _polygon_centroid(poly: np.ndarray) -> np.ndarray:
    """Area centroid of a simple polygon f[K,2] (shoelace formula)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def _farthest_point_subset(points: np.ndarray, k: int, initial=None) -> np.ndarray:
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


def _base_preserving_subset(vertices: np.ndarray, k: int) -> np.ndarray:
    """Indices of k hull vertices (farthest-point sampling) that keep the base: the
    corners of the footprint of the vertices within BASE_TOLERANCE of the bottom, which
    are flattened onto it (in place), at most MAX_BASE_VERTICES of them."""
    z0 = vertices[:, 2].min()
    base = np.flatnonzero(vertices[:, 2] <= z0 + BASE_TOLERANCE)
    try:
        corners = base[ConvexHull(vertices[base, :2]).vertices]
    except (QhullError, ValueError):  # fewer than 3 base points or no area: no base
        return _farthest_point_subset(vertices, k)
    vertices[base, 2] = z0
    if len(corners) > MAX_BASE_VERTICES:
        corners = corners[_farthest_point_subset(vertices[corners, :2], MAX_BASE_VERTICES)]
    return _farthest_point_subset(vertices, k, initial=corners)


def distinct_rgba(count: int) -> list[tuple[float, float, float, float]]:
    """`count` saturated colours with hues a golden-ratio step apart (far from grey)."""
    return [colorsys.hsv_to_rgb((0.08 + 0.6180339887 * k) % 1.0, 0.8, 0.9) + (1.0,)
            for k in range(count)]


def with_distinct_colors(shapes) -> tuple[ObjectShape, ...]:
    """`shapes` with those that have no colour (`has_color` False) given distinct ones."""
    plain = [k for k, s in enumerate(shapes) if not s.has_color]
    out = list(shapes)
    for k, rgba in zip(plain, distinct_rgba(len(plain))):
        out[k] = dataclasses.replace(out[k], rgba=rgba, has_color=True)
    return tuple(out)


def _random_rgba(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A saturated colour, far from the table's grey."""
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.55, 1.0), rng.uniform(0.55, 1.0))
    return (r, g, b, 1.0)


def _regular_polygon(sides: int, radius: float, phase: float = 0.0) -> np.ndarray:
    """f[sides, 2] vertices of a regular polygon of circumradius `radius`."""
    angles = phase + 2.0 * np.pi * np.arange(sides) / sides
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _box(rng, split):
    lo, hi = (1.0, 1.5) if split == "train" else (1.6, 2.4)
    aspect = rng.uniform(lo, hi)
    long_side = rng.uniform(max(FOOTPRINT_RANGE[0] * aspect, 0.045), FOOTPRINT_RANGE[1])
    sx, sy, sz = long_side, long_side / aspect, rng.uniform(*HEIGHT_RANGE)
    corners = np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
                        for z in (0.0, sz)])
    return corners


def _prism(rng, split):
    sides = int(rng.choice([8, 10] if split == "train" else [9, 11]))
    radius = rng.uniform(*FOOTPRINT_RANGE) / 2.0
    ring = _regular_polygon(sides, radius, rng.uniform(0, 2 * np.pi / sides))
    h = rng.uniform(*HEIGHT_RANGE)
    return np.concatenate([np.c_[ring, np.zeros(sides)], np.c_[ring, np.full(sides, h)]])


def _capsule(rng, split):
    """A capsule lying along x: octagonal cylinder rings plus a hexagonal ring and a
    tip per hemispherical cap (30 points), with a flat face at the bottom."""
    lo, hi = (1.1, 1.5) if split == "train" else (1.6, 2.1)
    ratio = rng.uniform(lo, hi)
    radius = rng.uniform(0.0165, min(FOOTPRINT_RANGE[1] / (2 * ratio), 0.035))
    half_cyl = max(radius * ratio - radius, 0.002)
    ring8 = _regular_polygon(8, radius, np.pi / 8)  # Flat edges at top and bottom.
    ring6 = _regular_polygon(6, radius * np.cos(np.pi / 4), 0.0)
    cap_x = half_cyl + radius * np.sin(np.pi / 4)
    pts = []
    for sign in (-1.0, 1.0):
        pts.append(np.c_[np.full(8, sign * half_cyl), ring8])
        pts.append(np.c_[np.full(6, sign * cap_x), ring6])
        pts.append(np.array([[sign * (half_cyl + radius), 0.0, 0.0]]))
    pts = np.concatenate(pts)  # (x, y, z) with the ring's 2-D coords as (y, z).
    return pts


def _hull(rng, split):
    n = int(rng.integers(10, 17) if split == "train" else rng.integers(18, 27))
    a, b = rng.uniform(*FOOTPRINT_RANGE, size=2) / 2.0
    h = rng.uniform(*HEIGHT_RANGE)
    n_base = max(4, n // 3)
    t = np.sort(rng.uniform(0, 2 * np.pi, n_base))
    base = np.c_[a * np.cos(t), b * np.sin(t), np.zeros(n_base)]
    u = rng.normal(size=(n - n_base, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    upper = np.c_[a * u[:, 0], b * u[:, 1], h * np.abs(u[:, 2])]
    upper[np.argmax(upper[:, 2]), 2] = h  # The requested height is reached.
    return np.concatenate([base, upper])


def _frustum(rng, split):
    sides = int(rng.integers(5, 8))
    radius = rng.uniform(*FOOTPRINT_RANGE) / 2.0
    phase = rng.uniform(0, 2 * np.pi / sides)
    top = _regular_polygon(sides, radius * rng.uniform(0.45, 0.8), phase)
    h = rng.uniform(*HEIGHT_RANGE)
    return np.concatenate([np.c_[_regular_polygon(sides, radius, phase), np.zeros(sides)],
                           np.c_[top, np.full(sides, h)]])


_GENERATORS = {"box": _box, "prism": _prism, "capsule": _capsule, "hull": _hull,
               "frustum": _frustum}


def sample_shape(rng: np.random.Generator, split: str, family: str | None = None) -> ObjectShape:
    """Draws a random object of the given split.

    Args:
      rng: numpy generator (the caller owns the seed stream).
      split: "train" or "test" (families and parameter ranges differ, see module doc).
      family: force one family of the split; None picks one uniformly.
    Returns:
      an ObjectShape, footprint 3-8 cm, height 3-10 cm, <= 32 vertices, that stands on
      its base (`standing_margin` >= STAND_MARGIN).
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if family is None:
        family = str(rng.choice(FAMILIES[split]))
    elif family not in FAMILIES[split]:
        raise ValueError(f"family {family!r} is not in split {split!r}: {FAMILIES[split]}")
    # A shape that cannot stand on its base is drawn again (only random hulls can fail);
    # a shape that stands at its first draw consumes the same draws as without the check.
    for _ in range(MAX_SHAPE_DRAWS):
        points = np.asarray(_GENERATORS[family](rng, split), dtype=np.float64)
        # Random hulls and odd polygons can fall just outside the footprint range: rescale xy.
        extent = np.ptp(points[:, :2], axis=0).max()
        points[:, :2] *= np.clip(extent, *FOOTPRINT_RANGE) / extent
        shape = _hull_shape(points, family, family, (1.0, 1.0, 1.0, 1.0))
        if standing_margin(shape) >= STAND_MARGIN:
            break
    else:
        raise RuntimeError(f"no {family!r} shape of split {split!r} that stands in "
                           f"{MAX_SHAPE_DRAWS} draws")
    name = f"{family}_{split}_{int(rng.integers(16**6)):06x}"
    return dataclasses.replace(shape, name=name, rgba=_random_rgba(rng))


def standing_margin(shape: ObjectShape) -> float:
    """How far (m) the centre of mass of the solid `shape` (uniform density) lies inside
    its base, the convex hull of the vertices within 0.1 mm of its bottom; negative
    outside, -inf for a base of fewer than 3 points or no area. An object whose margin
    is negative falls over from upright; near 0 it tips at the slightest push."""
    v = shape.vertices
    base = v[v[:, 2] <= v[:, 2].min() + 1e-4, :2]
    if len(base) < 3:
        return -np.inf
    try:
        hull = ConvexHull(base)
    except QhullError:  # collinear points: no area
        return -np.inf
    com = shape.center_of_mass()
    return float(-(hull.equations[:, :2] @ com[:2] + hull.equations[:, 2]).max())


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


def _rotation_to_down(normal: np.ndarray) -> np.ndarray:
    """f64[3,3] rotation taking the unit vector `normal` to (0, 0, -1) (Rodrigues)."""
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(normal, down)
    sin, cos = np.linalg.norm(axis), float(normal @ down)
    if sin < 1e-12:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / sin
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * skew + (1 - cos) * skew @ skew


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
        rot = _rotation_to_down(n)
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
    rot = _rotation_to_down(normals[int(np.argmax(angles))])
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
    shape = _hull_shape(vertices, name or stem, "mesh", colour or MESH_RGBA, keep_base=True)
    # Farthest-point simplification may shrink the hull slightly: restore the size.
    ext = shape.vertices.max(0) - shape.vertices.min(0)
    return ObjectShape(shape.name, "mesh", shape.vertices * (float(size) / ext.max()),
                       shape.faces, shape.rgba, has_color=colour is not None)
