"""Unknown tabletop objects: the convex `ObjectShape`, and drawing one of a split.

Every object is a convex hull of at most `MAX_VERTICES` vertices (MJX-friendly) in its
object frame: the centroid of its footprint (the xy convex hull) at x = y = 0, its
bottom face at z = 0, metres. Sizes suit tabletop grasping: footprint 3-8 cm across,
height 3-10 cm.

Train/test split. `sample_shape(rng, split)` draws from split-specific families and
parameter ranges (`envs.world.families`), so test objects are never seen in training.
User meshes become objects through `envs.world.mesh_shapes.load_mesh_shape`.

Seed streams are separated by the caller (see `envs.world.problems.generate_problem`, which
seeds the generator from `(split tag, seed)`), so the same integer seed never gives the
same random draws in both splits.
"""

from __future__ import annotations

import colorsys
import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from envs.world.families import FAMILIES, FOOTPRINT_RANGE, GENERATORS, SPLITS, random_rgba
from envs.world.hull_geometry import (base_preserving_subset, convex_hull, farthest_point_subset,
                                      polygon_centroid, solid_center_of_mass)

MAX_VERTICES = 32  # MJX handles convex meshes of up to this many vertices well.
STAND_MARGIN = 0.003  # A drawn shape's centre of mass lies this far inside its base (m).
MAX_SHAPE_DRAWS = 100  # Draws of a family's shape before sample_shape gives up.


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
            return solid_center_of_mass(self.vertices, self.faces)[1]
        masses = [solid_center_of_mass(*convex_hull(p)) for p in self.parts]
        weight = np.array([m for m, _ in masses])
        return (np.stack([c for _, c in masses]) * weight[:, None]).sum(0) / weight.sum()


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


def hull_shape(points: np.ndarray, name: str, family: str, rgba,
                keep_base: bool = False) -> ObjectShape:
    """Convex hull of `points`, recentred to the footprint centroid with bottom at z=0.

    A hull of more than MAX_VERTICES vertices is simplified by farthest-point sampling;
    with `keep_base`, the vertices within BASE_TOLERANCE of the bottom are flattened onto
    it and their footprint polygon is kept first (at most MAX_BASE_VERTICES of its
    corners), so the simplified object stands on the same base."""
    vertices, faces = convex_hull(np.asarray(points, dtype=np.float64))
    if len(vertices) > MAX_VERTICES:
        keep = (base_preserving_subset(vertices, MAX_VERTICES) if keep_base
                else farthest_point_subset(vertices, MAX_VERTICES))
        vertices, faces = convex_hull(vertices[keep])
    vertices = vertices.copy()
    vertices[:, 2] -= vertices[:, 2].min()
    vertices[:, :2] -= polygon_centroid(vertices[:, :2][ConvexHull(vertices[:, :2]).vertices])
    return ObjectShape(name, family, vertices, faces, rgba)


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


def sample_shape(rng: np.random.Generator, split: str, family: str | None = None) -> ObjectShape:
    """Draws a random object of the given split.

    Args:
      rng: numpy generator (the caller owns the seed stream).
      split: "train" or "test" (families and parameter ranges differ, see `envs.world.families`).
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
        points = np.asarray(GENERATORS[family](rng, split), dtype=np.float64)
        # Random hulls and odd polygons can fall just outside the footprint range: rescale xy.
        extent = np.ptp(points[:, :2], axis=0).max()
        points[:, :2] *= np.clip(extent, *FOOTPRINT_RANGE) / extent
        shape = hull_shape(points, family, family, (1.0, 1.0, 1.0, 1.0))
        if standing_margin(shape) >= STAND_MARGIN:
            break
    else:
        raise RuntimeError(f"no {family!r} shape of split {split!r} that stands in "
                           f"{MAX_SHAPE_DRAWS} draws")
    name = f"{family}_{split}_{int(rng.integers(16**6)):06x}"
    return dataclasses.replace(shape, name=name, rgba=random_rgba(rng))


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

