"""Panda MJCF: structure, collision filtering, oracles and holding at home (C MuJoCo)."""

import mujoco
import numpy as np
import pytest

from envs.world import panda


@pytest.fixture(scope="module")
def model():
    return panda.panda_only_model()


def _tcp(model, arm_q):
    data = mujoco.MjData(model)
    data.qpos[:7] = arm_q
    mujoco.mj_forward(model, data)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, panda.TCP_SITE)
    return data.site_xpos[sid].copy(), data.site_xmat[sid].reshape(3, 3).copy()


def test_names_joints_and_limits(model):
    for name in panda.JOINT_NAMES:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) >= 0
    for name in panda.ACTUATOR_NAMES:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name) >= 0
    assert model.nq == 9 and model.nu == 9
    np.testing.assert_allclose(model.jnt_range[:7], panda.ARM_JOINT_RANGES)
    np.testing.assert_allclose(model.jnt_range[7:], [[0.0, 0.04]] * 2)
    assert np.all(model.jnt_type[:7] == mujoco.mjtJoint.mjJNT_HINGE)
    assert np.all(model.jnt_type[7:] == mujoco.mjtJoint.mjJNT_SLIDE)
    assert model.nmat >= 1
    # Home pose within limits.
    assert np.all(panda.HOME_QPOS >= model.jnt_range[:, 0])
    assert np.all(panda.HOME_QPOS <= model.jnt_range[:, 1])


def test_geoms_are_capsules_and_boxes_only(model):
    allowed = {mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX}
    assert set(model.geom_type.tolist()) <= {int(t) for t in allowed}
    # Every link, the hand and both fingers carry collision geometry.
    assert set(model.geom_bodyid.tolist()) == set(range(1, model.nbody))


def test_degree_compiler_setting_is_respected():
    spec = mujoco.MjSpec()
    spec.compiler.degree = True
    panda.add_panda(spec)
    np.testing.assert_allclose(spec.compile().jnt_range[:7], panda.ARM_JOINT_RANGES, atol=1e-9)
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    panda.add_panda(spec)
    np.testing.assert_allclose(spec.compile().jnt_range[:7], panda.ARM_JOINT_RANGES, atol=1e-9)


@pytest.mark.parametrize(
    "arm_q, expected",
    [
        ((0, 0, 0, -1.57079, 0, 1.57079, -0.7853), (0.5545, 0.0, 0.5211)),
        ((0, 0.3, 0, -1.57079, 0, 2.0, -0.7853), (0.6778, 0.0, 0.3785)),
    ],
)
def test_tcp_oracles(model, arm_q, expected):
    pos, rot = _tcp(model, arm_q)
    np.testing.assert_allclose(pos, expected, atol=1e-3)


def test_home_points_down(model):
    _, rot = _tcp(model, panda.HOME_QPOS[:7])
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-3)


def test_base_pos_offsets_tcp():
    base = np.array([0.1, -0.2, 0.75])
    model = panda.panda_only_model(base)
    pos, _ = _tcp(model, panda.HOME_QPOS[:7])
    np.testing.assert_allclose(pos - base, (0.5545, 0.0, 0.5211), atol=1e-3)


def test_holds_home_and_recovers(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.qpos[:7] += 0.1
    for _ in range(1500):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos, panda.HOME_QPOS, atol=2e-3)
    assert np.abs(data.qvel).max() < 1e-3


def test_collides_with_world_not_itself():
    spec = mujoco.MjSpec()
    names = panda.add_panda(spec)
    # A world box (default contype/conaffinity) placed through the hand.
    box = spec.worldbody.add_body(name="box", pos=[0.5545, 0.0, 0.62])
    box.add_freejoint()
    box.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05])
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[:9] = names["home_qpos"]
    data.qpos[9:12] = [0.5545, 0.0, 0.62]
    data.qpos[12] = 1.0
    mujoco.mj_forward(model, data)
    box_body = model.body("box").id
    touching = {
        (model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]) for c in data.contact[: data.ncon]
    }
    assert data.ncon > 0
    assert all(box_body in pair for pair in touching), "Panda self-contacts found"
    # Folded arm: still no self-contacts.
    data.qpos[:7] = [0.0, -1.7, 0.0, -3.0, 0.0, 0.0, 0.0]
    data.qpos[9:12] = [2.0, 2.0, 0.5]
    mujoco.mj_forward(model, data)
    assert data.ncon == 0


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="base_pos"):
        panda.add_panda(mujoco.MjSpec(), base_pos=(0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="base_pos"):
        panda.add_panda(mujoco.MjSpec(), base_pos=(0.0, 0.0))
    with pytest.raises(ValueError, match="MjSpec"):
        panda.add_panda("not a spec")
    spec = mujoco.MjSpec()
    panda.add_panda(spec)
    with pytest.raises(ValueError, match="already"):
        panda.add_panda(spec)


def test_mjx_accepts_model(model):
    from mujoco import mjx

    mjx_model = mjx.put_model(model)
    assert mjx_model.nq == 9
