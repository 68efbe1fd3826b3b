"""The settle's model of a scene, built once: the Panda held at home, far arm geoms culled.

Broadphase of the held arm: the settle model is a copy of the scene's model in which
Panda geoms that, at home, are farther than `cull_margin` from the culling box do not
collide. The box holds the table's object volume (the table top up to twice the tallest
object) and the box the caller passes, `cull_box` (the settle's callers pass the largest
table their problems are drawn on, `problem_cull_box`, so that every generated scene culls
the same arm geoms and shares one MJX program). The arm is held at home, so those geoms
never meet an object; this removes most arm-object pairs, which MJX (no dynamic
broadphase) would otherwise evaluate every step. The floor plane is culled too: it only
catches objects that already fell off the table (flagged by their height).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.physics.engine import Engine, engine_fields, scene_model
from envs.sim.cache import CACHE
from envs.world import panda
from envs.world.problems import ProblemConfig

MAX_OBJECT_HEIGHT = 0.10  # the tallest generated object (m), for the culling box

CullBox = tuple  # ((x, y, z) low corner, (x, y, z) high corner), world, m


@dataclass(frozen=True, eq=False)
class SettleModel(Engine):
    """A scene's settle model and ids (Engine's fields, plus these)."""

    obj_geom_mask: np.ndarray  # bool[ngeom] geoms that belong to objects
    ctrl: np.ndarray  # f64[nu] actuator targets holding the Panda at home
    table_height: float  # z of the table top (m)
    culled_arm_geoms: int  # arm geoms removed from collision


def problem_cull_box(config: ProblemConfig = ProblemConfig(),
                     max_object_height: float = MAX_OBJECT_HEIGHT) -> CullBox:
    """The largest table `config` draws, up to twice `max_object_height` above its top."""
    widest = 0.5 * config.table_width_range[1]
    lo = (config.table_near_edge_x, -widest, config.table_height)
    hi = (config.table_near_edge_x + config.table_depth_range[1], widest,
          config.table_height + 2.0 * max_object_height)
    return tuple(map(float, lo)), tuple(map(float, hi))


def _object_volume(problem, heights, cull_box: CullBox) -> tuple[np.ndarray, np.ndarray]:
    """Corners (lo, hi) of a box holding every object of `problem` and `cull_box`."""
    centre, half = np.asarray(problem.table_center), np.asarray(problem.table_half_extents)
    lo = np.array([*(centre - half), problem.table_height])
    hi = np.array([*(centre + half), problem.table_height + 2.0 * heights.max()])
    return np.minimum(lo, np.asarray(cull_box[0])), np.maximum(hi, np.asarray(cull_box[1]))


def _cull_arm(model: mujoco.MjModel, data: mujoco.MjData, lo, hi, margin: float) -> int:
    """Stops the arm geoms whose bounding sphere at home stays `margin` clear of the box
    [lo, hi] from colliding (in place); returns how many."""
    panda_bodies = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
                    for name in panda.BODY_NAMES}
    culled = 0
    for g in range(model.ngeom):
        if model.geom_bodyid[g] not in panda_bodies:
            continue
        p, radius = data.geom_xpos[g], model.geom_rbound[g]
        gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo - p, p - hi))) - radius
        if gap > margin:
            model.geom_contype[g] = 0
            model.geom_conaffinity[g] = 0
            culled += 1
    return culled


def build_settle_model(scene, cull_margin: float, cull_box: CullBox,
                       timestep: float = 0.0) -> SettleModel:
    """The SettleModel of `scene` (module docstring; no cache). timestep > 0: the settle
    model's physics step (s)."""
    model = scene_model(scene, timestep)
    data = mujoco.MjData(model)
    data.qpos[:] = scene.home_qpos
    mujoco.mj_forward(model, data)
    fields = engine_fields(scene, model, data)
    lo, hi = _object_volume(scene.problem, fields["heights"], cull_box)
    culled = _cull_arm(model, data, lo, hi, cull_margin)
    floor = getattr(scene, "floor_geom_id", -1)
    if floor is not None and floor >= 0:
        model.geom_contype[floor] = 0
        model.geom_conaffinity[floor] = 0
    ctrl = np.zeros(model.nu)
    for i, name in enumerate(panda.ACTUATOR_NAMES):
        act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        if act < 0:
            raise ValueError(f"scene model lacks actuator {name!r}")
        ctrl[act] = scene.home_qpos[scene.panda_qpos_adr[i]]
    obj_geom_mask = np.zeros(model.ngeom, bool)
    obj_geom_mask[scene.object_geom_ids()] = True  # every part of multi-part objects
    return SettleModel(**fields, obj_geom_mask=obj_geom_mask, ctrl=ctrl,
                       table_height=float(scene.problem.table_height), culled_arm_geoms=culled)


def settle_model(scene, cull_margin: float, cull_box: CullBox,
                 timestep: float = 0.0) -> SettleModel:
    """`build_settle_model(...)`, kept while `scene` lives (kind "settle" of
    envs.sim.cache.CACHE)."""
    key = (float(cull_margin), tuple(map(tuple, cull_box)), float(timestep))
    return CACHE.get_or_build("settle", key, lambda: build_settle_model(
        scene, key[0], cull_box, key[2]), (scene,))
