"""Canonical MJX models: scenes of one layout share a program, stack, and step like C."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.sim.programs import compiled_program, signature
from envs.sim.mjx_stack import (CONVEX_SHAPE, canonical_model, layout_difference, pad_convex,
                            stack_models)
from envs.world.objects import sample_shape
from envs.sim.precision import float32_matmuls
from envs.world.problems import generate_problem
from envs.world.scene import build_scene


def _tabletop(seed: int) -> mujoco.MjModel:
    """A small scene without the arm: a table and two convex objects resting on it."""
    rng = np.random.default_rng(seed)
    spec = mujoco.MjSpec()
    spec.modelname = f"tabletop_{seed}"  # names differ per scene, as in envs.world.scene
    spec.option.timestep = 0.004
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.02],
                            pos=[0.0, 0.0, -0.02])
    for i in range(2):
        shape = sample_shape(rng, "train")
        spec.add_mesh(name=f"mesh_{i}", uservert=shape.vertices.ravel().tolist(),
                      userface=shape.faces.ravel().tolist())
        body = spec.worldbody.add_body(pos=[0.1 * i, 0.0, 0.002 * (i + 1)])
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"mesh_{i}", density=400.0)
    return spec.compile()


def test_scenes_with_other_meshes_share_one_layout():
    scenes = [build_scene(generate_problem(s, 3)) for s in (0, 1)]
    raw = [mjx.put_model(s.mj_model) for s in scenes]
    assert signature(raw[0]) != signature(raw[1])  # what makes MJX compile per scene
    canon = [canonical_model(s.mj_model) for s in scenes]
    assert layout_difference(*canon) is None
    assert signature(canon[0]) == signature(canon[1])
    stacked = stack_models(canon)
    assert stacked.geom_size.shape == (2,) + canon[0].geom_size.shape
    np.testing.assert_array_equal(stacked.body_mass[1], canon[1].body_mass)  # values kept


def test_stack_pads_to_a_fixed_size_with_the_last_model():
    canon = [canonical_model(build_scene(generate_problem(s, 3)).mj_model) for s in (0, 1)]
    padded = stack_models(canon, size=4)
    assert padded.body_mass.shape == (4,) + canon[0].body_mass.shape
    for k, source in enumerate([0, 1, 1, 1]):
        np.testing.assert_array_equal(padded.body_mass[k], canon[source].body_mass)
    assert signature(padded) == signature(stack_models(canon[:1] * 3, size=4))
    with pytest.raises(ValueError, match="smaller"):
        stack_models(canon, size=1)


def test_other_object_counts_do_not_stack():
    two = canonical_model(build_scene(generate_problem(0, 2)).mj_model)
    three = canonical_model(build_scene(generate_problem(0, 3)).mj_model)
    assert layout_difference(two, three) is not None
    with pytest.raises(ValueError, match="layout"):
        stack_models([two, three])
    with pytest.raises(ValueError, match="at least one"):
        stack_models([])


def test_padded_convex_has_the_same_support_and_fixed_shapes():
    model = _tabletop(0)
    convex = mjx.put_model(model)._impl.mesh_convex[0]
    padded = pad_convex(convex)
    assert padded.vert.shape == (CONVEX_SHAPE.vertices, 3)
    assert padded.face.shape == (CONVEX_SHAPE.faces, CONVEX_SHAPE.face_vertices, 3)
    assert padded.edge.shape == (CONVEX_SHAPE.edges, 2)
    directions = np.random.default_rng(0).normal(size=(64, 3))
    np.testing.assert_allclose((np.asarray(padded.vert) @ directions.T).max(0),
                               (np.asarray(convex.vert) @ directions.T).max(0))
    # every padded face and edge repeats one of the mesh's own
    assert {tuple(n) for n in np.round(np.asarray(padded.face_normal), 6)} == {
        tuple(n) for n in np.round(np.asarray(convex.face_normal), 6)}
    with pytest.raises(ValueError, match="CONVEX_SHAPE"):
        pad_convex(convex, CONVEX_SHAPE._replace(vertices=3))


@float32_matmuls
def _drop(m):
    """Object positions f[2,3] after 25 steps from the model's initial state."""
    d = jax.lax.fori_loop(0, 25, lambda _, d: mjx.step(m, d), mjx.make_data(m))
    return d.qpos.reshape(2, 7)[:, :3]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_stacked_scenes_step_like_c_mujoco():
    models = [_tabletop(s) for s in (1, 2)]
    canon = [canonical_model(m) for m in models]
    stacked = stack_models(canon)
    run = compiled_program("test-drop", jax.vmap(_drop), (stacked,), fast_compile=True)
    got = np.asarray(run(stacked))
    for k, model in enumerate(models):
        data = mujoco.MjData(model)
        mujoco.mj_step(model, data, nstep=25)
        np.testing.assert_allclose(got[k], data.qpos.reshape(2, 7)[:, :3], atol=1e-3)
    assert np.isfinite(got).all()
    # a third scene of the layout reuses the compiled program
    again = compiled_program("test-drop", jax.vmap(_drop),
                             (stack_models([canonical_model(_tabletop(3))] * 2),), True)
    assert again is run


def test_height_fields_are_rejected():
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><asset><hfield name="h" nrow="2" ncol="2" size="1 1 0.1 0.1"/></asset>'
        '<worldbody><geom type="hfield" hfield="h"/></worldbody></mujoco>')
    with pytest.raises(ValueError, match="height fields"):
        canonical_model(model)
