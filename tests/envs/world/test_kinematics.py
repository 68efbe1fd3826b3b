"""Panda DH kinematics vs the MJCF (C MuJoCo), the DESIGN oracles and an IK round trip."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.world import kinematics
from envs.world import panda


@pytest.fixture(scope="module")
def model():
    return panda.panda_only_model()


@pytest.fixture(scope="module")
def fk_batch():
    return jax.jit(jax.vmap(kinematics.fk_tcp))


@pytest.fixture(scope="module")
def ik_batch():
    return jax.jit(jax.vmap(kinematics.ik_top_down))


@pytest.fixture(scope="module")
def reach_batch():
    return jax.jit(jax.vmap(kinematics.reachable_top_down))


def _mujoco_tcp(model, arm_q):
    data = mujoco.MjData(model)
    data.qpos[:7] = arm_q
    mujoco.mj_forward(model, data)
    sid = model.site(panda.TCP_SITE).id
    return data.site_xpos[sid].copy(), data.site_xmat[sid].reshape(3, 3).copy()


def test_dh_matches_mjcf_site(model, fk_batch):
    rng = np.random.default_rng(0)
    lo, hi = panda.ARM_JOINT_RANGES.T
    configs = np.concatenate(
        [
            [[0, 0, 0, -1.57079, 0, 1.57079, -0.7853], [0, 0.3, 0, -1.57079, 0, 2.0, -0.7853]],
            rng.uniform(lo, hi, size=(6, 7)),
        ]
    )
    pos, rot = fk_batch(jnp.asarray(configs, jnp.float32))
    for q, p, r in zip(configs, np.asarray(pos), np.asarray(rot)):
        ref_p, ref_r = _mujoco_tcp(model, q)
        np.testing.assert_allclose(p, ref_p, atol=1e-3)
        np.testing.assert_allclose(r, ref_r, atol=1e-3)


def test_design_oracles_directly():
    p1, r1 = kinematics.fk_tcp(jnp.array([0, 0, 0, -1.57079, 0, 1.57079, -0.7853]))
    np.testing.assert_allclose(p1, [0.5545, 0.0, 0.5211], atol=1e-3)
    np.testing.assert_allclose(r1[:, 2], [0, 0, -1], atol=1e-3)
    p2, _ = kinematics.fk_tcp(jnp.array([0, 0.3, 0, -1.57079, 0, 2.0, -0.7853]))
    np.testing.assert_allclose(p2, [0.6778, 0.0, 0.3785], atol=1e-3)


def test_ik_round_trip_over_tabletop_grid(ik_batch, fk_batch):
    radius, azimuth, height = np.meshgrid(
        [0.35, 0.5, 0.65, 0.75], np.linspace(-1.0, 1.0, 5), [0.02, 0.15, 0.3]
    )
    targets = np.stack(
        [radius * np.cos(azimuth), radius * np.sin(azimuth), height], -1
    ).reshape(-1, 3)
    yaws = np.random.default_rng(1).uniform(-0.6, 0.6, len(targets))
    q, ok = ik_batch(jnp.asarray(targets, jnp.float32), jnp.asarray(yaws, jnp.float32))
    q, ok = np.asarray(q), np.asarray(ok)
    assert ok.all(), targets[~ok]
    assert np.all(q >= panda.ARM_JOINT_RANGES[:, 0] - 1e-6)
    assert np.all(q <= panda.ARM_JOINT_RANGES[:, 1] + 1e-6)
    pos, rot = fk_batch(jnp.asarray(q))
    np.testing.assert_allclose(np.asarray(pos), targets, atol=1e-3)
    np.testing.assert_allclose(np.asarray(rot)[:, :, 2], np.tile([0, 0, -1.0], (len(q), 1)), atol=1e-2)
    expected_x = np.stack([np.cos(yaws), np.sin(yaws), 0 * yaws], -1)
    np.testing.assert_allclose(np.asarray(rot)[:, :, 0], expected_x, atol=1e-2)


def test_reachability(reach_batch, ik_batch):
    far = jnp.array([[2.0, 0.0, 0.1], [0.0, -1.5, 0.1], [0.5, 0.0, 1.5]], jnp.float32)
    near = jnp.array([[0.5, 0.0, 0.1], [0.4, 0.3, 0.05], [0.6, -0.2, 0.2]], jnp.float32)
    assert not np.asarray(reach_batch(far)).any()
    assert np.asarray(reach_batch(near)).all()
    # Unreachable targets still return finite joints within limits and ok == False.
    q, ok = ik_batch(far, jnp.zeros(3, jnp.float32))
    assert np.isfinite(np.asarray(q)).all() and not np.asarray(ok).any()
    assert np.all(np.asarray(q) >= panda.ARM_JOINT_RANGES[:, 0] - 1e-6)
    assert np.all(np.asarray(q) <= panda.ARM_JOINT_RANGES[:, 1] + 1e-6)


def test_jit_matches_eager():
    target = jnp.array([0.45, 0.1, 0.12], jnp.float32)
    q_eager, ok_eager = kinematics.ik_top_down(target, 0.2)
    q_jit, ok_jit = jax.jit(kinematics.ik_top_down)(target, 0.2)
    assert bool(ok_eager) and bool(ok_jit)
    np.testing.assert_allclose(q_eager, q_jit, atol=1e-4)


def test_rejects_bad_shapes():
    with pytest.raises(ValueError, match="target_pos"):
        kinematics.ik_top_down(jnp.zeros(2))
    with pytest.raises(ValueError, match="q_init"):
        kinematics.ik_top_down(jnp.zeros(3), 0.0, jnp.zeros(6))
    with pytest.raises(ValueError, match="yaw"):
        kinematics.ik_top_down(jnp.zeros(3), jnp.zeros(2))
    with pytest.raises(ValueError, match="7 joint"):
        kinematics.fk_tcp(jnp.zeros(5))
