"""Real household objects: packaged visual meshes and convex parts, split train / test.

The objects are package data (`envs/world/data/real/`): `objects.json` lists each
object's source (package, version, files, licence), its split and the sha256 of its
`<name>.npz` (visual mesh and convex parts, metres, object frame, already resting on its
most stable face). They were made once by `python -m envs.world.extract_objects` from
meshes of MIT-licensed packages (docs/objects.md); loading them needs neither those
packages nor coacd.

`make_real_shape` turns a visual mesh and its convex parts into an `ObjectShape`: it
rests the mesh on the face of its convex hull it stands on most stably (issue 26's rule,
`envs.world.mesh_shapes.stable_rest_rotation`), puts the object frame at the footprint centre of the
bottom, and rejects, with `RejectedObject` giving the reason, an object that cannot stand
(its parts' centre of mass is less than STAND_MARGIN inside the base) or cannot be
grasped (narrower than the gripper's opening less `GRASP_MARGIN` in no direction).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from importlib import resources

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from envs.world.families import SPLITS
from envs.world.hull_geometry import base_preserving_subset, convex_hull, polygon_centroid
from envs.world.mesh_shapes import MESH_RGBA, stable_rest_rotation
from envs.world.objects import MAX_VERTICES, STAND_MARGIN, ObjectShape, standing_margin

GRIPPER_OPENING = 0.08  # the Panda's open fingers (m)
GRASP_MARGIN = 0.003  # free gap each side of a grasped object (m)
DATA_PACKAGE = "envs.world"  # the package whose data/real/ folder holds the objects
MANIFEST = "objects.json"
MANIFEST_FORMAT = "nerp_real_objects_v1"
REAL_FAMILY = "real"


class RejectedObject(ValueError):
    """An object that cannot stand or cannot be grasped; the message gives the reason."""


def min_width(footprint: np.ndarray) -> float:
    """Narrowest width (m) of a convex CCW polygon f[K,2] over all directions (rotating
    calipers: the minimum is across one of its edges)."""
    edges = np.roll(footprint, -1, axis=0) - footprint
    normals = np.stack([-edges[:, 1], edges[:, 0]], 1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    proj = footprint @ normals.T
    return float((proj.max(0) - proj.min(0)).min())


def make_real_shape(name: str, visual_vertices, visual_faces, parts, rgba=None,
                    rest: bool = True) -> ObjectShape:
    """An ObjectShape of a non-convex object from its visual mesh and convex parts.

    Args:
      name: the object's name.
      visual_vertices, visual_faces: f[W,3], int[G,3] the mesh the camera sees (metres).
      parts: convex parts f[V_k,3] in the same frame (at most 32 vertices each).
      rgba: colour; None: none (`has_color` False, problems give distinct ones).
      rest: turn everything onto the hull's most stable face first (else keep z up).
    Returns:
      the shape in its object frame: bottom at z = 0, footprint centroid at x = y = 0;
      `vertices` the hull of the visual mesh (<= 32 vertices, base kept).
    Raises:
      RejectedObject: it cannot stand on its base, or is too wide to grasp.
    """
    visual = np.asarray(visual_vertices, np.float64)
    parts = [np.asarray(p, np.float64) for p in parts]
    if rest:
        rot = stable_rest_rotation(trimesh.convex.convex_hull(visual))
        visual, parts = visual @ rot.T, [p @ rot.T for p in parts]
    vertices, _ = convex_hull(visual - [0.0, 0.0, visual[:, 2].min()])
    if len(vertices) > MAX_VERTICES:
        vertices = vertices[base_preserving_subset(vertices, MAX_VERTICES)]
    vertices, faces = convex_hull(vertices)
    ring = vertices[ConvexHull(vertices[:, :2]).vertices, :2]
    offset = np.r_[polygon_centroid(ring), visual[:, 2].min()]
    parts = [p - offset for p in parts]
    for p in parts:  # parts resting a little below the mesh's bottom rest on it
        np.maximum(p[:, 2], 0.0, out=p[:, 2])
    shape = ObjectShape(name, REAL_FAMILY, vertices - [*offset[:2], 0.0], faces,
                        rgba or MESH_RGBA, has_color=rgba is not None,
                        parts=tuple(parts), visual=(visual - offset, visual_faces))
    margin = standing_margin(shape)
    if not margin >= STAND_MARGIN:
        raise RejectedObject(f"object {name!r} cannot stand: its centre of mass lies "
                             f"{margin * 1000:.1f} mm inside its base, less than "
                             f"{STAND_MARGIN * 1000:.0f} mm")
    width, limit = min_width(shape.footprint()), GRIPPER_OPENING - 2 * GRASP_MARGIN
    if width > limit:
        raise RejectedObject(f"object {name!r} cannot be grasped: it is {width * 100:.1f} cm "
                             f"across at its narrowest, more than the gripper's "
                             f"{limit * 100:.1f} cm")
    return shape


def data_dir() -> str:
    """The folder of the packaged objects."""
    return str(resources.files(DATA_PACKAGE).joinpath("data", "real"))


def file_digest(path) -> str:
    """Hex sha256 of a file's bytes."""
    with open(os.fspath(path), "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def read_manifest(folder: str | None = None) -> dict:
    """The parsed `objects.json` of `folder` (default the packaged one); ValueError naming
    the file when it is missing or malformed."""
    path = os.path.join(folder or data_dir(), MANIFEST)
    try:
        with open(path) as f:
            manifest = json.load(f)
        if manifest.get("format") != MANIFEST_FORMAT or not isinstance(
                manifest.get("objects"), list):
            raise ValueError(f"not a {MANIFEST_FORMAT} manifest")
    except Exception as exc:
        raise ValueError(f"object manifest {path!r} is unreadable: {exc}") from exc
    return manifest


def save_object(path, shape: ObjectShape) -> str:
    """Writes a real shape's visual mesh and parts to `path` (.npz) atomically; returns
    the file's sha256."""
    tmp = f"{os.fspath(path)}.tmp"
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f, visual_vertices=shape.visual[0].astype(np.float32),
                visual_faces=shape.visual[1].astype(np.int32),
                part_counts=np.array([len(p) for p in shape.parts], np.int32),
                part_vertices=np.concatenate(shape.parts).astype(np.float32))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return file_digest(path)


def load_object(path, name: str, digest: str | None = None) -> ObjectShape:
    """The shape stored at `path` by `save_object` (no rest turn: it is stored resting).

    Raises:
      ValueError naming the file when it is missing or unreadable, or its sha256 is not
      `digest`.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"object file {path!r} does not exist")
    if digest is not None and file_digest(path) != digest:
        raise ValueError(f"object file {path!r} is corrupt: its sha256 does not match the "
                         f"manifest")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        parts = np.split(data["part_vertices"].astype(np.float64),
                         np.cumsum(data["part_counts"])[:-1])
        return make_real_shape(name, data["visual_vertices"].astype(np.float64),
                               data["visual_faces"].astype(np.int64), parts, rest=False)
    except RejectedObject:
        raise
    except Exception as exc:
        raise ValueError(f"object file {path!r} is not a valid object: {exc}") from exc


@functools.lru_cache(maxsize=None)
def _packaged(split: str) -> tuple[ObjectShape, ...]:
    folder = data_dir()
    entries = [e for e in read_manifest(folder)["objects"] if e["split"] == split]
    return tuple(load_object(os.path.join(folder, e["file"]), e["name"], e["sha256"])
                 for e in entries)


def real_shapes(split: str) -> tuple[ObjectShape, ...]:
    """The packaged objects of `split` ("train" or "test"), in manifest order."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    shapes = _packaged(split)
    if not shapes:
        raise ValueError(f"no packaged real object in split {split!r}")
    return shapes


def sample_real_shape(rng: np.random.Generator, split: str) -> ObjectShape:
    """A packaged object of `split` drawn uniformly, without a colour (`has_color` False)."""
    shapes = real_shapes(split)
    return shapes[int(rng.integers(len(shapes)))]
