"""Scene-independent MJX models: one compiled program for every scene of a layout.

MJX keeps much of a model as static metadata (numpy arrays hashed by value: mesh vertex
data, mesh addresses, frame flags), and each convex mesh's collision arrays have their
own shapes. Two scenes with different object meshes therefore trace and compile
separately, which costs minutes per scene. `canonical_model` removes both differences:

- every convex mesh's collision arrays are padded to CONVEX_SHAPE (vertices, faces,
  face polygon size, edges) by repeating their last entry. Repeated vertices, faces and
  edges change no support point, separating axis or clipping result (MJX itself pads
  face polygons this way when it collides two meshes);
- static fields that physics programs never read (the raw mesh data, used only by
  `mjx.put_model` and by mesh ray casting; names; the same-frame flags) get one fixed
  value, so they no longer distinguish scenes.

Scenes with the same layout (same bodies, joints, geom types and collision filters: in
this project, the same object count) then share one program, and `stack_models` stacks
their models along a leading axis for programs that `jax.vmap` over scenes. The
canonical model is for stepping physics: do not ray-cast meshes with it or look up names
in it (use the MuJoCo model's ids).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.sim import patches
from envs.sim.cache import CACHE
from envs.sim.mesh_merge import MERGE_NUMERIC
from envs.sim.mjx_import import mjx


class ConvexShape(NamedTuple):
    """Padded sizes of a convex mesh's MJX collision arrays."""

    vertices: int  # hull vertices
    faces: int  # faces after MJX merges coplanar triangles
    face_vertices: int  # vertices per face polygon
    edges: int  # hull edges


# A convex hull of V <= 32 vertices (envs.world.objects.MAX_VERTICES) has at most 2V - 4 faces
# and 3V - 6 edges, and no face has more than V vertices.
CONVEX_SHAPE = ConvexShape(vertices=32, faces=60, face_vertices=32, edges=90)

# Numeric model fields that only `mjx.put_model` (and mesh ray casting) reads.
_MESH_SIZE_FIELDS = ("nmeshvert", "nmeshnormal", "nmeshtexcoord", "nmeshface", "nmeshgraph",
                     "nmeshpoly", "nmeshpolyvert", "nmeshpolymap")
_FRAME_FLAG_FIELDS = ("body_sameframe", "geom_sameframe")


def _pad_rows(x: jax.Array, rows: int, axis: int = 0) -> jax.Array:
    """x padded along `axis` to `rows` entries by repeating its last entry."""
    extra = rows - x.shape[axis]
    if extra < 0:
        raise ValueError(f"a convex mesh array has {x.shape[axis]} entries along axis {axis}, "
                         f"more than the padded size {rows} (CONVEX_SHAPE)")
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, extra)
    return jnp.pad(x, widths, mode="edge") if extra else x


def pad_convex(convex, shape: ConvexShape = CONVEX_SHAPE):
    """An MJX ConvexMesh with its arrays padded to `shape` (same collisions)."""
    face = _pad_rows(_pad_rows(convex.face, shape.face_vertices, axis=1), shape.faces)
    return convex.replace(
        vert=_pad_rows(convex.vert, shape.vertices),
        face=face,
        face_normal=_pad_rows(convex.face_normal, shape.faces),
        edge=_pad_rows(convex.edge, shape.edges),
        edge_face_normal=_pad_rows(convex.edge_face_normal, shape.edges),
    )


def canonical_model(model: mujoco.MjModel, shape: ConvexShape = CONVEX_SHAPE,
                    max_geom_pairs: int = -1, merge_mesh_pairs: bool = False) -> mjx.Model:
    """mjx.put_model(model) with padded convex meshes and scene-independent metadata.

    Args:
      model: a MuJoCo model without height fields.
      shape: padded convex-mesh sizes.
      max_geom_pairs: > 0: MJX's own broadphase (its `max_geom_pairs` numeric) runs the
        narrowphase only on this many geom pairs of each pair type (mesh-mesh, capsule-mesh,
        ...), those whose bounding spheres are closest; every step, so pairs far apart
        cost nothing. Exact while no more pairs of a type are that close; -1: every pair.
      merge_mesh_pairs: the mesh pairs of one geom-type pair and condim collide in one
        MJX call (envs.sim.mesh_merge; installs envs.sim.patches) instead of one call per pair of meshes.
    Returns:
      an mjx.Model that steps like mjx.put_model(model) and whose static metadata and
      array shapes depend only on the model's layout, not on its mesh shapes.
    Raises:
      ValueError: the model has height fields, or a mesh larger than `shape`.
    """
    if model.nhfield:
        raise ValueError("canonical_model does not support height fields")
    if merge_mesh_pairs:
        patches.install()
    m = mjx.put_model(model)
    impl = m._impl
    convex = tuple(None if c is None else pad_convex(c, shape) for c in impl.mesh_convex)
    impl = impl.replace(mesh_convex=convex,
                        geom_rbound_hfield=np.zeros_like(impl.geom_rbound_hfield))
    fixed = {}
    for field in dataclasses.fields(m):
        value = getattr(m, field.name)
        if field.name.startswith("mesh_") and isinstance(value, np.ndarray):
            fixed[field.name] = np.zeros((0,) + value.shape[1:], value.dtype)
        elif field.name.startswith("name_") and isinstance(value, np.ndarray):
            fixed[field.name] = np.zeros_like(value)
    fixed.update({name: 0 for name in _MESH_SIZE_FIELDS if hasattr(m, name)})
    fixed["names"] = b""  # names (the model's own name differs per scene) stay in mj_model
    # 0 ("not the same frame") is always correct: it only disables a shortcut.
    fixed.update({name: np.zeros_like(getattr(m, name)) for name in _FRAME_FLAG_FIELDS})
    numerics = {"max_geom_pairs": max_geom_pairs, MERGE_NUMERIC: 1 if merge_mesh_pairs else 0}
    numerics = {k: v for k, v in numerics.items() if v > 0}
    if numerics:  # the only names kept: MJX looks these numerics up by name
        names = [k.encode() + b"\x00" for k in numerics]
        fixed.update(names=b"".join(names), nnumeric=len(numerics),
                     numeric_adr=np.arange(len(numerics), dtype=np.int32),
                     numeric_data=np.array([float(v) for v in numerics.values()]),
                     name_numericadr=np.cumsum([0] + [len(n) for n in names[:-1]]).astype(np.int32))
    return m.replace(_impl=impl, **fixed)


def _same(x, y) -> bool:
    """Two values of a model field have the same layout: equal static values, and arrays
    (traced leaves) of the same shapes and dtypes."""
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                and np.array_equal(x, y))
    if isinstance(x, jax.Array) or isinstance(y, jax.Array):
        return np.shape(x) == np.shape(y) and getattr(x, "dtype", None) == getattr(y, "dtype", None)
    if dataclasses.is_dataclass(x) and type(x) is type(y):
        return all(_same(getattr(x, f.name), getattr(y, f.name)) for f in dataclasses.fields(x))
    if isinstance(x, (tuple, list)) and isinstance(y, (tuple, list)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    return type(x) is type(y) and x == y


def cached_canonical_model(model: mujoco.MjModel, max_geom_pairs: int = -1,
                           merge_mesh_pairs: bool = False) -> mjx.Model:
    """`canonical_model(model, ...)`, built on first use and kept while `model` lives (kind
    "canonical" of envs.sim.cache.CACHE; backends that never run MJX never pay for
    `mjx.put_model`)."""
    key = (int(max_geom_pairs), bool(merge_mesh_pairs))
    return CACHE.get_or_build("canonical", key, lambda: canonical_model(
        model, max_geom_pairs=key[0], merge_mesh_pairs=key[1]), (model,))


def layout_difference(a: mjx.Model, b: mjx.Model) -> str | None:
    """The first field in which two canonical models' layouts differ (None: they share
    compiled programs and stack)."""
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name == "_impl":
            for sub in dataclasses.fields(x):
                if not _same(getattr(x, sub.name), getattr(y, sub.name)):
                    return f"_impl.{sub.name}"
        elif not _same(x, y):
            return field.name
    if jax.tree_util.tree_structure(a) != jax.tree_util.tree_structure(b):
        return "(pytree structure)"
    return None


def stack_models(models: Sequence[mjx.Model], size: int | None = None) -> mjx.Model:
    """Canonical models of one layout stacked along a new leading axis (for jax.vmap).

    Args:
      models: S >= 1 models from `canonical_model` of scenes with the same layout.
      size: length of the stacked axis (default S); S < size repeats the last model, so
        calls with varying numbers of scenes share one compiled program.
    Returns:
      an mjx.Model whose array leaves have a leading axis of size `size` (or S).
    Raises:
      ValueError: empty input, size < S, or two layouts differ (the message names the field).
    """
    if not models:
        raise ValueError("stack_models needs at least one model")
    size = len(models) if size is None else size
    if size < len(models):
        raise ValueError(f"stack_models: size {size} is smaller than the {len(models)} models")
    for i, m in enumerate(models[1:], start=1):
        field = layout_difference(models[0], m)
        if field is not None:
            raise ValueError(f"model {i} has another layout than model 0 (field {field!r}); "
                             "only scenes with the same objects count and collision setup stack")
    padded = list(models) + [models[-1]] * (size - len(models))
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *padded)
