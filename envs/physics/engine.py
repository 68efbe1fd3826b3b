"""What a simulation builds once per scene: its own MuJoCo model and the ids it runs with.

`Engine` is the part every simulation of a scene shares: its MuJoCo model (a copy of the
scene's, which stays untouched), the objects' joint addresses and heights, and the
Panda's base. The settle (envs.physics.settle_model.SettleModel) and the executor
(envs.robot.sim.ExecutorModel) extend it with what they need. `world_of` turns engines
of one layout into a World of the world runner.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

from envs.physics import world as world_lib
from envs.sim.runner import World
from envs.world import panda
from envs.world.scene import table_top_as_plane


@dataclass(frozen=True, eq=False)
class Engine:
    """A scene's simulation model and the ids the world runner needs (built once)."""

    model: mujoco.MjModel  # copy of the scene's model, the table top a plane
    qpos_adr: np.ndarray  # int[n] object free-joint qpos starts
    dof_adr: np.ndarray  # int[n] object free-joint dof starts
    heights: np.ndarray  # f64[n] object heights (m)
    base_pos: np.ndarray  # f64[3] Panda base position (world)
    base_rot: np.ndarray  # f64[3,3] Panda base orientation (world)


def scene_model(scene, timestep: float = 0.0) -> mujoco.MjModel:
    """A copy of the scene's model with the table top as a plane (envs.world.scene:
    MJX misjudges mesh contacts with the box); timestep > 0 replaces the model's (s)."""
    model = copy.deepcopy(scene.mj_model)
    table_top_as_plane(model, scene.table_geom_id)
    if timestep > 0:
        model.opt.timestep = timestep
    return model


def engine_fields(scene, model: mujoco.MjModel, data: mujoco.MjData) -> dict:
    """The Engine fields of `scene` simulated with `model`, whose kinematics `data` holds.

    Raises:
      ValueError: the model has no Panda.
    """
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, panda.BODY_NAMES[0])
    if base < 0:
        raise ValueError("scene model has no Panda (body 'panda_link0')")
    return dict(model=model, qpos_adr=np.asarray(scene.obj_qpos_adr),
                dof_adr=np.asarray(scene.obj_dof_adr),
                heights=np.array([s.height for s in scene.problem.shapes], np.float64),
                base_pos=data.xpos[base].copy(), base_rot=data.xmat[base].reshape(3, 3).copy())


def world_of(engines: Sequence[Engine], backend: str, cached: bool = False,
             **options) -> World:
    """The World of engines of one layout (envs.physics.world.make_world's options;
    cached: kept while their models live, envs.physics.world.cached_world)."""
    make = world_lib.cached_world if cached else world_lib.make_world
    return make([e.model for e in engines], [e.qpos_adr for e in engines],
                [e.dof_adr for e in engines], backend, **options)
