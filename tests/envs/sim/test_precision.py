"""Geometry and physics trace their matmuls at full float32 precision (GPUs default to TF32)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.world import kinematics
from envs.physics import reach, settle
from envs.world.camera import CameraConfig, make_observer
from envs.robot.config import ExecutorConfig
from envs.physics import world as world_lib
from envs.robot import sim as executor_sim
from envs.robot.sim import executor_model as executor_engine
from envs.sim import patches
from envs.sim.precision import float32_matmuls
from envs.world.problems import generate_problem
from envs.world.scene import build_scene
from tests.jaxprs import dot_generals

HIGHEST = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)


def _dot_precisions(jaxpr) -> list:
    """precision of every dot_general in a (closed) jaxpr and the jaxprs nested in it."""
    return [eqn.params["precision"] for eqn in dot_generals(jaxpr)]


def _assert_all_highest(precisions):
    assert precisions, "no matmul traced: the check would pass vacuously"
    assert all(p == HIGHEST for p in precisions), precisions


def _assert_lowered_highest(lowered):
    lines = [l for l in lowered.as_text().splitlines() if "stablehlo.dot_general" in l]
    assert lines, "no matmul lowered"
    # MJX asks for HIGH in its convex collisions (reduced precision on GPUs); the patch of
    # envs.sim.patches raises those to HIGHEST too, so every lowered matmul must be HIGHEST
    bad = [l for l in lines if not re.search(r"precision = \[HIGHEST, HIGHEST\]", l)]
    assert not bad, bad[:3]


def test_decorator_sets_precision_and_keeps_values():
    def product(a, b):
        return a @ b

    a = jnp.arange(6.0).reshape(2, 3)
    assert _dot_precisions(jax.make_jaxpr(product)(a, a.T)) == [None]  # the default
    wrapped = float32_matmuls(product)
    _assert_all_highest(_dot_precisions(jax.make_jaxpr(wrapped)(a, a.T)))
    np.testing.assert_array_equal(jax.jit(wrapped)(a, a.T), np.asarray(a) @ np.asarray(a).T)
    assert wrapped.__name__ == "product"


def test_mjx_convex_collision_dots_are_raised_to_highest():
    from mujoco.mjx._src import collision_convex

    patches.install()
    a = jnp.ones((4, 3))
    high = lambda x: collision_convex.jp.dot(x, x.T, precision=jax.lax.Precision.HIGH)  # noqa: E731
    _assert_all_highest(_dot_precisions(jax.make_jaxpr(high)(a)))
    assert collision_convex.jp.cross is jnp.cross  # everything else is jax.numpy itself
    np.testing.assert_allclose(high(a), np.full((4, 4), 3.0))


def test_kinematics_and_reachability_use_full_precision():
    q = jnp.zeros(7)
    target = jnp.array([0.5, 0.1, 0.3])
    _assert_all_highest(_dot_precisions(jax.make_jaxpr(kinematics.fk_tcp)(q)))
    _assert_all_highest(_dot_precisions(jax.make_jaxpr(
        lambda p: kinematics.ik_top_down(p, 0.0, q))(target)))
    _assert_all_highest(_dot_precisions(jax.make_jaxpr(kinematics.reachable_top_down)(target)))
    m = 3
    _assert_all_highest(_dot_precisions(jax.make_jaxpr(reach.reach_grasps)(
        jnp.zeros((m, 3)), jnp.full(m, 0.05), jnp.zeros(m), jnp.zeros(3), jnp.eye(3),
        0.02, 0.1)))


@pytest.fixture(scope="module")
def scene():
    return build_scene(generate_problem(3, 2, "test"))


def test_camera_uses_full_precision(scene):
    observe = make_observer(scene, CameraConfig(width=16, height=12, num_points=8), 3)
    qpos = jnp.asarray(scene.mj_model.qpos0, jnp.float32)
    _assert_all_highest(_dot_precisions(jax.make_jaxpr(observe)(qpos, jax.random.key(0))))


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("stacked", [False, True])
def test_mjx_rollouts_lower_with_full_precision(scene, stacked):
    config = settle.SettleConfig(backend="mjx", max_steps=20, min_steps=10, check_every=10)
    engine = settle.model_of(scene, config)
    scenes = 2 if stacked else 1
    settle_world = world_lib.make_world([engine.model] * scenes, [engine.qpos_adr] * scenes,
                                        [engine.dof_adr] * scenes, "mjx")
    qpos = np.repeat(scene.home_qpos[None], 2, axis=0)
    rows = world_lib.make_rows([0, scenes - 1], qpos, np.repeat(engine.ctrl[None], 2, 0),
                               np.repeat(engine.obj_geom_mask[None], 2, 0), fallen_z=[0.3, 0.3])
    _assert_lowered_highest(world_lib.lower(settle_world, rows, config.run_spec()))
    exec_engine = executor_engine(scene, ExecutorConfig(backend="mjx"))
    other = executor_engine(build_scene(generate_problem(4, 2, "test")),
                            ExecutorConfig(backend="mjx"))
    engines = [exec_engine, other] if stacked else [exec_engine, exec_engine]
    ctrls = [np.zeros((8, 9))] * 2
    unique = list({id(e): e for e in engines}.values())
    rows = executor_sim.execution_rows(engines, unique, qpos, ctrls, [0, 1])
    spec = executor_sim.execution_spec(8, ExecutorConfig(backend="mjx"))
    _assert_lowered_highest(world_lib.lower(executor_sim.executor_world(unique, "mjx", 2), rows, spec))
