"""The MJX runner is two pure functions over a pytree State (traced only: no compile)."""

import jax
import mujoco
import numpy as np

from envs.physics import world as world_lib
from envs.sim import patches, runner
from tests.envs.physics.test_world import XML


def test_init_and_step_chunk_are_pure_over_a_pytree_state():
    model = mujoco.MjModel.from_xml_string(XML)
    joints = [model.body_jntadr[model.body(name).id] for name in "ab"]
    qadr = np.array([model.jnt_qposadr[j] for j in joints])
    dadr = np.array([model.jnt_dofadr[j] for j in joints])
    world = world_lib.make_world([model], [qadr], [dadr], "mjx")
    assert all(p.installed() for p in patches.PATCHES)  # building an MJX World installs them
    rows = world_lib.make_rows(np.zeros(2), np.repeat(model.qpos0[None], 2, 0),
                               np.zeros((2, 1)), np.ones((2, model.ngeom), bool))
    spec = runner.RunSpec(max_steps=20, check_every=10, record=True)
    models, qpos_adr, dof_adr, padded = world_lib.mjx_arguments(world, rows, 1)
    world = world.replace(mjx_models=models, qpos_adr=qpos_adr, dof_adr=dof_adr)
    start = jax.eval_shape(lambda w, r: runner.init(w, r, spec), world, padded)
    after = jax.eval_shape(runner.step_chunk, start)
    assert isinstance(after, runner.State) and after.spec == spec
    assert jax.tree_util.tree_structure(after) == jax.tree_util.tree_structure(start)
    rows_padded = len(padded.qpos)
    assert after.done.shape == (rows_padded,) and after.record[0].shape == (rows_padded, 20)
    assert jax.eval_shape(runner.running, after).dtype == bool
