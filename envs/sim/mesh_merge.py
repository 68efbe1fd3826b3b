"""One MJX narrowphase call per geom-type pair for canonical models (opt-in).

MJX groups the geom pairs it collides by (geom types, mesh ids, condim): a mesh's
collision arrays have their own shapes, so every distinct pair of meshes gets its own
traced and compiled collision call. With 8 object meshes that is 28 mesh-mesh calls, 8
mesh-plane calls and one per arm geom and mesh, which is most of the settle program's
trace and XLA time (7.5 MB of HLO for 8 objects), and MJX's own broadphase
(`max_geom_pairs`, which keeps the closest pairs of each group) cannot cull groups of one
pair.

A canonical model (envs.sim.mjx_stack) pads every convex mesh to one shape, so the
pairs of one type pair and condim can share a call: a canonical model built with
`merge_mesh_pairs=True` carries the numeric MERGE_NUMERIC, and for such models this
module's grouping puts those pairs into one group (mesh id MERGED) and its collider
gathers each pair's padded mesh arrays by the geoms' mesh ids. Other models collide as
MJX does. `install_merging` installs both (process-wide, for marked models only); it is
one of the patches of envs.sim.patches, installed by `envs.sim.patches.install()`, never on
import.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.sim.mjx_import import mjx  # noqa: F401  (loads mujoco.mjx quietly first)
from mujoco.mjx._src import collision_convex, collision_driver
from mujoco.mjx._src.collision_types import ConvexInfo, GeomInfo
from mujoco.mjx._src.types import GeomType

MERGE_NUMERIC = "nerp_merged_mesh_pairs"  # numeric marking a model whose mesh pairs merge
MERGED = -2  # mesh id of a merged group's mesh slot (MJX uses -1 for "not a mesh")

_MJX_GEOM_GROUPS = collision_driver._geom_groups


def _marked(m) -> bool:
    return collision_driver._numeric(m, MERGE_NUMERIC) > 0


def _geom_groups(m):
    """MJX's geom-pair groups, with the mesh ids of a marked model's groups merged."""
    groups = _MJX_GEOM_GROUPS(m)
    if not _marked(m):
        return groups
    merged: dict = {}
    for key, pairs in groups.items():
        ids = tuple(MERGED if int(t) == int(GeomType.MESH) else int(i)
                    for t, i in zip(key.types, key.data_ids))
        merged.setdefault(dataclasses.replace(key, data_ids=ids), []).extend(pairs)
    return merged


def _gathered_convex(m, geom):
    """The padded convex-mesh arrays of each geom of `geom` int[P] (leading axis P)."""
    meshes = m._impl.mesh_convex
    if any(c is None for c in meshes):
        raise ValueError("merged mesh pairs need a convex collision mesh for every mesh")
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *meshes)
    mesh_of = jnp.asarray(np.asarray(m.geom_dataid))[geom]
    return jax.tree_util.tree_map(lambda x: x[mesh_of], stacked)


def _merging(collide):
    """`collide` (an MJX collider) that also handles merged mesh groups."""
    cells = dict(zip(collide.__code__.co_freevars, (c.cell_contents for c in collide.__closure__)))
    collision_fn, ncon = cells["collision_fn"], cells["ncon"]

    def merged_collide(m, d, key, geom):
        if MERGED not in key.data_ids:
            return collide(m, d, key, geom)
        g = geom.T
        infos = [GeomInfo(d.geom_xpos[g[i]], d.geom_xmat[g[i]], m.geom_size[g[i]])
                 for i in (0, 1)]
        in_axes = [0, 0]
        for i in (0, 1):
            if key.types[i] == GeomType.BOX:
                infos[i] = collision_convex.mesh.box(infos[i])
                in_axes[i] = jax.tree_util.tree_map(lambda x: None, infos[i]).replace(
                    pos=0, mat=0, size=0, face=0, vert=0)
            elif key.types[i] == GeomType.MESH:
                convex = _gathered_convex(m, g[i])
                infos[i] = ConvexInfo(**vars(infos[i]), **vars(convex))
                in_axes[i] = jax.tree_util.tree_map(lambda x: 0, infos[i])
        dist, pos, frame = jax.vmap(collision_fn, in_axes=in_axes)(*infos)
        if ncon > 1:
            return jax.tree_util.tree_map(jnp.concatenate, (dist, pos, frame))
        return dist, pos, frame

    merged_collide.ncon = ncon
    merged_collide.merging = True
    return merged_collide


def install_merging() -> None:
    """Installs the merged grouping and colliders into MJX (idempotent)."""
    collision_driver._geom_groups = _geom_groups
    for types, collide in list(collision_driver._COLLISION_FUNC.items()):
        if GeomType.MESH in types and not getattr(collide, "merging", False):
            collision_driver._COLLISION_FUNC[types] = _merging(collide)


def merging_installed() -> bool:
    """MJX groups and collides marked models' mesh pairs merged."""
    return collision_driver._geom_groups is _geom_groups and all(
        getattr(collide, "merging", False)
        for types, collide in collision_driver._COLLISION_FUNC.items() if GeomType.MESH in types)
