"""Checked mesh files and their convex decomposition, cached on disk by the mesh's digest.

`read_mesh(path)` loads a triangle mesh and refuses, with an error naming the file, one
that is missing, larger than `MeshLimits`, unreadable, empty, non-finite or non-manifold
(an edge shared by more than two triangles; open boundaries are allowed). `decompose`
splits a non-convex mesh into at most `DecomposeConfig.max_parts` convex parts of at most
`max_hull_vertices` vertices each (MJX-friendly) with CoACD (the optional `coacd`
package, needed only to decompose, not to load the packaged objects). With a cache
folder, the parts are stored there as `<digest>.npz`, the digest covering the mesh and
the settings; an entry is written to a temporary file and renamed, so a failed or
interrupted decomposition leaves nothing behind, and an entry whose stored digest does
not match its contents is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from envs.world.hull_geometry import farthest_point_subset
from envs.world.objects import MAX_VERTICES

CACHE_FORMAT = "nerp_convex_parts_v1"


@dataclass(frozen=True)
class MeshLimits:
    """What `read_mesh` accepts."""

    max_file_bytes: int = 32 * 2**20  # larger files are refused (bytes)
    max_faces: int = 200_000  # meshes with more triangles are refused
    max_extent: float = 2.0  # a mesh larger than this along any axis is refused (m)


@dataclass(frozen=True)
class DecomposeConfig:
    """CoACD settings and the budget of the parts."""

    threshold: float = 0.1  # CoACD concavity threshold (fraction of the mesh size)
    max_parts: int = 8  # at most this many convex parts per object
    max_hull_vertices: int = 24  # vertices per part after simplification (<= 32)
    resolution: int = 500  # CoACD surface samples (its default 2000 takes minutes a mug)
    search_iterations: int = 30  # CoACD tree-search iterations
    search_nodes: int = 10  # CoACD tree-search children per node
    search_depth: int = 2  # CoACD tree-search depth
    preprocess_resolution: int = 30  # CoACD manifold-repair voxel resolution
    seed: int = 0  # CoACD's random seed

    def __post_init__(self):
        if not 0 < self.threshold < 1:
            raise ValueError(f"decompose.threshold must be in (0, 1), got {self.threshold}")
        if self.max_parts < 1:
            raise ValueError(f"decompose.max_parts must be >= 1, got {self.max_parts}")
        if not 4 <= self.max_hull_vertices <= MAX_VERTICES:
            raise ValueError(f"decompose.max_hull_vertices must be in 4..{MAX_VERTICES}, got "
                             f"{self.max_hull_vertices}")


def read_mesh(path, limits: MeshLimits = MeshLimits()) -> tuple[np.ndarray, np.ndarray]:
    """(vertices f64[V,3], faces int64[F,3]) of a mesh file, duplicate vertices merged.

    Raises:
      ValueError naming the file: missing, over `limits` (bytes, triangles, extent),
      unreadable, without triangles, with NaN/inf vertices, or non-manifold.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"mesh file {path!r} does not exist")
    size = os.path.getsize(path)
    if size > limits.max_file_bytes:
        raise ValueError(f"mesh file {path!r} is {size} bytes, more than the "
                         f"{limits.max_file_bytes} accepted")
    try:
        mesh = trimesh.load(path, force="mesh")
        vertices = np.asarray(mesh.vertices, np.float64)
        faces = np.asarray(mesh.faces, np.int64)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise ValueError(f"mesh file {path!r} could not be read: {exc}") from exc
    return check_mesh(vertices, faces, path, limits)


def check_mesh(vertices, faces, name: str, limits: MeshLimits = MeshLimits()):
    """`read_mesh`'s checks on arrays; `name` names the mesh in the errors."""
    vertices, faces = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if vertices.ndim != 2 or vertices.shape[1:] != (3,) or faces.ndim != 2 \
            or faces.shape[1:] != (3,) or len(faces) == 0 or len(vertices) < 4:
        raise ValueError(f"mesh {name!r} is empty (no triangles read)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"mesh {name!r} has faces indexing missing vertices")
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"mesh {name!r} has NaN or inf vertices")
    if len(faces) > limits.max_faces:
        raise ValueError(f"mesh {name!r} has {len(faces)} triangles, more than the "
                         f"{limits.max_faces} accepted")
    extent = np.ptp(vertices, axis=0)
    if extent.max() > limits.max_extent:
        raise ValueError(f"mesh {name!r} is {extent.max():.3g} m across, more than the "
                         f"{limits.max_extent} m accepted (is it in millimetres?)")
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    edges = np.sort(mesh.edges, axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    if np.any(uses > 2):
        raise ValueError(f"mesh {name!r} is non-manifold: {int((uses > 2).sum())} edges are "
                         f"shared by more than two triangles")
    if len(mesh.faces) == 0 or not mesh.area > 0:
        raise ValueError(f"mesh {name!r} is empty (no triangle has an area)")
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def mesh_digest(vertices, faces, config: DecomposeConfig) -> str:
    """Hex sha256 of the mesh (float64 vertices, int64 faces) and the decomposition settings."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, np.int64).tobytes())
    h.update(json.dumps(dataclasses.asdict(config), sort_keys=True).encode())
    return h.hexdigest()


def parts_digest(parts) -> str:
    """Hex sha256 of a list of parts f64[V_k,3] (their shapes and values)."""
    h = hashlib.sha256()
    for p in parts:
        p = np.ascontiguousarray(p, np.float64)
        h.update(np.array(p.shape, np.int64).tobytes())
        h.update(p.tobytes())
    return h.hexdigest()


def simplify_hull(points, max_vertices: int) -> np.ndarray:
    """f64[V,3] (V <= max_vertices) vertices of the convex hull of `points`, thinned by
    farthest-point sampling; ValueError for points with no 3-D hull."""
    points = np.asarray(points, np.float64)
    try:
        hull = points[ConvexHull(points).vertices]
        if len(hull) > max_vertices:
            hull = hull[farthest_point_subset(hull, max_vertices)]
            hull = hull[ConvexHull(hull).vertices]
    except (QhullError, ValueError) as exc:
        raise ValueError(f"points of {len(points)} have no 3-D convex hull") from exc
    return hull


def _run_coacd(vertices, faces, config: DecomposeConfig) -> list[np.ndarray]:
    """The vertices of each convex part CoACD finds (the `coacd` package)."""
    try:
        import coacd
    except ImportError as exc:
        raise ImportError("decomposing a mesh needs the optional package coacd "
                          "(pip install coacd)") from exc
    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    out = coacd.run_coacd(mesh, threshold=config.threshold, max_convex_hull=config.max_parts,
                          resolution=config.resolution, seed=config.seed, decimate=True,
                          mcts_iterations=config.search_iterations,
                          mcts_nodes=config.search_nodes, mcts_max_depth=config.search_depth,
                          preprocess_resolution=config.preprocess_resolution,
                          max_ch_vertex=max(config.max_hull_vertices, 8))
    return [np.asarray(v, np.float64) for v, _ in out]


def decompose(vertices, faces, config: DecomposeConfig = DecomposeConfig(),
              cache_dir=None, name: str = "mesh") -> list[np.ndarray]:
    """Convex parts f64[V_k,3] (k < max_parts, V_k <= max_hull_vertices) of a mesh.

    Args:
      vertices, faces: the mesh (as `read_mesh` returns it; metres).
      config: CoACD settings and the budget.
      cache_dir: folder of cached decompositions (created if missing), or None.
      name: the mesh's name (its file) in errors.
    Raises:
      ValueError naming the mesh when the decomposition fails (CoACD raises, returns no
      part, or a part has no volume) or a cache entry is corrupt (its digest does not
      match); nothing is written to the cache then.
    """
    key = mesh_digest(vertices, faces, config)
    path = None if cache_dir is None else os.path.join(os.fspath(cache_dir), f"{key}.npz")
    if path is not None and os.path.exists(path):
        return read_cache(path, key)
    try:
        raw = _run_coacd(vertices, faces, config)
        if not raw:
            raise ValueError("no part returned")
        if len(raw) > config.max_parts:
            raise ValueError(f"{len(raw)} parts, more than the budget of {config.max_parts}")
        parts = [simplify_hull(p, config.max_hull_vertices) for p in raw]
    except ImportError:
        raise
    except Exception as exc:  # CoACD's own errors have many types
        raise ValueError(f"convex decomposition of {name!r} failed: {exc}") from exc
    if path is not None:
        write_cache(path, key, parts)
    return parts


def write_cache(path, key: str, parts) -> None:
    """Writes a cache entry atomically (a temporary file in the same folder, renamed)."""
    folder = os.path.dirname(os.fspath(path)) or "."
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, format=np.array(CACHE_FORMAT), key=np.array(key),
                     digest=np.array(parts_digest(parts)),
                     counts=np.array([len(p) for p in parts], np.int64),
                     vertices=np.concatenate(parts))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def read_cache(path, key: str | None = None) -> list[np.ndarray]:
    """The parts of a cache entry; ValueError naming the file when it is unreadable, of
    another mesh (`key`), or its stored digest does not match its parts."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt, stored_key, digest = str(z["format"]), str(z["key"]), str(z["digest"])
            counts, vertices = z["counts"], z["vertices"]
        parts = np.split(vertices, np.cumsum(counts)[:-1])
    except Exception as exc:
        raise ValueError(f"cache entry {path!r} is unreadable: {exc}") from exc
    if fmt != CACHE_FORMAT or (key is not None and stored_key != key):
        raise ValueError(f"cache entry {path!r} belongs to another mesh or format")
    if parts_digest(parts) != digest:
        raise ValueError(f"cache entry {path!r} is corrupt: its digest does not match its "
                         f"parts; delete it to decompose again")
    return parts
