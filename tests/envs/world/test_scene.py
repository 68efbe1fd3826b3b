"""Scene assembly, checked against C MuJoCo kinematics."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.sim.programs import contact
from envs.world.panda import HOME_QPOS, JOINT_NAMES
from envs.world.problems import generate_problem, placed_footprint
from envs.world.scene import (CAMERA_ASPECT, ROBOT_GEOM_GROUP, build_scene, object_positions, object_qpos,
                        table_top_as_plane, yaw_quat)


@pytest.fixture(scope="module")
def scene():
    return build_scene(generate_problem(3, 5, "train"))


def _forward(scene, qpos):
    data = mujoco.MjData(scene.mj_model)
    data.qpos[:] = qpos
    mujoco.mj_forward(scene.mj_model, data)
    return data


def test_ids_and_addresses(scene):
    m, n = scene.mj_model, scene.num_objects
    assert n == 5 and m.nmat >= 1
    assert not np.any(m.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER)
    for i in range(n):
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, scene.obj_body_ids[i]) == f"object_{i}"
        g = scene.obj_geom_ids[i]
        assert m.geom_bodyid[g] == scene.obj_body_ids[i]
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
        assert m.mesh_vertnum[m.geom_dataid[g]] <= 32
        np.testing.assert_allclose(m.geom_rgba[g], scene.problem.shapes[i].rgba, rtol=1e-6)
        (jnt,) = np.flatnonzero(m.jnt_bodyid == scene.obj_body_ids[i])
        assert m.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE
        assert m.jnt_qposadr[jnt] == scene.obj_qpos_adr[i]
        assert m.jnt_dofadr[jnt] == scene.obj_dof_adr[i]
        assert 0.0 < m.body_mass[scene.obj_body_ids[i]] < 0.5  # kg
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, scene.table_geom_id) == "table"
    assert m.geom_type[scene.table_geom_id] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(m.geom_size[scene.table_geom_id, :2],
                               scene.problem.table_half_extents)
    for k, name in enumerate(JOINT_NAMES):
        jnt = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.jnt_qposadr[jnt] == scene.panda_qpos_adr[k]
        assert m.jnt_dofadr[jnt] == scene.panda_dof_adr[k]
    np.testing.assert_allclose(scene.home_qpos[scene.panda_qpos_adr], HOME_QPOS)
    robot = m.geom_bodyid >= mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_link0")
    robot &= ~np.isin(np.arange(m.ngeom), scene.obj_geom_ids)
    assert robot.sum() > 5 and np.all(m.geom_group[robot] == ROBOT_GEOM_GROUP)
    assert np.all(m.geom_group[~robot] == 0)


def test_home_pose_oracles(scene):
    """The Panda base sits at (0, 0, table_height): its TCP matches DESIGN's oracle."""
    data = _forward(scene, scene.home_qpos)
    tcp = data.site_xpos[mujoco.mj_name2id(scene.mj_model, mujoco.mjtObj.mjOBJ_SITE, "panda_tcp")]
    np.testing.assert_allclose(tcp, [0.5545, 0.0, 0.5211 + scene.problem.table_height],
                               atol=1e-3)
    np.testing.assert_allclose(data.xpos[scene.obj_body_ids], scene.problem.start_pos, atol=1e-12)


def test_object_qpos_places_meshes(scene):
    p = scene.problem
    qpos = object_qpos(scene, p.goal_pos)
    np.testing.assert_allclose(object_positions(scene, qpos), p.goal_pos)
    np.testing.assert_array_equal(qpos[scene.panda_qpos_adr], scene.home_qpos[scene.panda_qpos_adr])
    data = _forward(scene, qpos)
    m = scene.mj_model
    np.testing.assert_allclose(data.xpos[scene.obj_body_ids], p.goal_pos, atol=1e-12)
    np.testing.assert_allclose(np.abs(data.xquat[scene.obj_body_ids]),
                               np.abs(yaw_quat(p.yaw)), atol=1e-12)
    for i in range(p.num_objects):
        g = scene.obj_geom_ids[i]
        adr, num = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
        world = m.mesh_vert[adr:adr + num] @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
        assert world[:, 2].min() == pytest.approx(p.table_height, abs=1e-6)
        assert world[:, 2].max() == pytest.approx(p.table_height + p.shapes[i].height, abs=1e-6)
        expect = placed_footprint(p.shapes[i], p.goal_pos[i], p.yaw[i])
        dist = np.linalg.norm(world[:, None, :2] - expect[None], axis=-1).min(0)
        assert dist.max() < 1e-6  # Every footprint corner is a mesh vertex in place.
    with pytest.raises(ValueError, match="positions"):
        object_qpos(scene, p.goal_pos[:2])
    with pytest.raises(ValueError, match="positions"):
        object_qpos(scene, np.full_like(p.goal_pos, np.nan))
    with pytest.raises(ValueError, match="qpos"):
        object_qpos(scene, p.goal_pos, qpos=np.zeros(3))


def test_objects_rest_in_c_mujoco(scene):
    m = scene.mj_model
    data = mujoco.MjData(m)
    data.qpos[:], data.ctrl[:] = scene.home_qpos, scene.home_ctrl
    for _ in range(250):  # 1 s
        mujoco.mj_step(m, data)
    drift = np.abs(object_positions(scene, data.qpos) - scene.problem.start_pos).max()
    assert drift < 2e-3


def test_camera_sees_table(scene):
    m, p = scene.mj_model, scene.problem
    data = _forward(scene, scene.home_qpos)
    pos, rot = data.cam_xpos[scene.camera_id], data.cam_xmat[scene.camera_id].reshape(3, 3)
    half_fov = np.tan(np.deg2rad(m.cam_fovy[scene.camera_id]) / 2)
    robot = m.geom_group == ROBOT_GEOM_GROUP  # The arm at home stays below the camera.
    assert pos[2] > np.max(data.geom_xpos[robot, 2] + m.geom_rbound[robot]) + 0.05
    for sx in (-1, 1):
        for sy in (-1, 1):
            corner = np.r_[p.table_center + [sx, sy] * p.table_half_extents, p.table_height]
            local = rot.T @ (corner - pos)
            assert local[2] < 0  # In front of the camera (it looks along its -z).
            assert abs(local[0] / -local[2]) < half_fov * CAMERA_ASPECT  # Image width.
            assert abs(local[1] / -local[2]) < half_fov
            # Image up is world +x (away from the robot), image right world -y.
            np.testing.assert_allclose(rot[:, 0], [0, -1, 0], atol=1e-12)
            np.testing.assert_allclose(rot[:, 1], [1, 0, 0], atol=1e-12)


def test_mjx_put_model(scene):
    """MJX accepts the model (convex meshes, box table, plane floor, a material)."""
    mx = mjx.put_model(scene.mj_model)
    dx = mjx.make_data(mx)
    assert dx.qpos.shape == (scene.mj_model.nq,)
    np.testing.assert_array_equal(np.asarray(mx.geom_type), scene.mj_model.geom_type)
    assert mx.nmat >= 1 and mx.opt.timestep == pytest.approx(scene.mj_model.opt.timestep)


def test_bad_input():
    with pytest.raises(ValueError, match="Problem"):
        build_scene("not a problem")


def _table_and_objects(shapes, yaws) -> mujoco.MjModel:
    """A 40 x 70 cm table box (top at z = 0.4) with `shapes` touching its top."""
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX,
                            size=[0.2, 0.35, 0.02], pos=[0.3, 0.0, 0.38])
    for k, (shape, yaw) in enumerate(zip(shapes, yaws)):
        spec.add_mesh(name=f"shape_{k}", uservert=shape.vertices.ravel().tolist(),
                      userface=shape.faces.ravel().tolist())
        body = spec.worldbody.add_body(pos=[0.43, -0.28 + 0.3 * k, 0.4],
                                       quat=yaw_quat(np.array([yaw]))[0].tolist())
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"shape_{k}")
    return spec.compile()


def _deepest_per_object(model, qpos) -> dict:
    """{"c", "mjx"}: f[B, n] smallest table contact distance (m) of each object at each qpos
    row f[B, nq] (1 without contact); MJX runs the rows in one jitted vmap."""
    n = model.nbody - 1
    mjx_model = mjx.put_model(model)
    found = contact(jax.jit(jax.vmap(lambda q: mjx.forward(
        mjx_model, mjx.make_data(mjx_model).replace(qpos=q))))(jnp.asarray(qpos)))
    geom, dist = np.asarray(found.geom), np.asarray(found.dist)
    out = {"mjx": np.stack([[dist[b][geom[b, :, 1] == 1 + k].min(initial=1.0) for k in range(n)]
                            for b in range(len(qpos))])}
    data, rows = mujoco.MjData(model), []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        g, d = data.contact.geom[: data.ncon], data.contact.dist[: data.ncon]
        rows.append([d[g[:, 1] == 1 + k].min(initial=1.0) for k in range(n)])
    out["c"] = np.array(rows)
    return out


@pytest.mark.slow
def test_table_plane_gives_exact_contacts_where_mjx_misjudges_the_table_box():
    # On the table box, MJX's box-mesh separating-axis test gives objects of problem 1 that
    # just touch the top contacts centimetres deep (here a capsule: 3.7 cm; C: none); which
    # objects it misjudges depends on their shape, yaw and place on the table
    problem = generate_problem(1, 8)
    model = _table_and_objects([problem.shapes[0], problem.shapes[2]], problem.yaw[[0, 2]])
    touching = model.qpos0.copy()
    sunk = touching.copy()
    sunk[[2, 9]] -= 1e-3  # both objects 1 mm into the table
    box = _deepest_per_object(model, touching[None])
    assert box["mjx"].min() < -0.01  # the misjudgement that the plane avoids
    table_top_as_plane(model, 0)
    assert model.geom_type[0] == mujoco.mjtGeom.mjGEOM_PLANE
    np.testing.assert_allclose(model.geom_pos[0], [0.3, 0.0, 0.4])
    plane = _deepest_per_object(model, np.stack([touching, sunk]))
    for backend in ("c", "mjx"):
        assert np.all(plane[backend][0] > -1e-5), backend
        np.testing.assert_allclose(plane[backend][1], -1e-3, atol=2e-5)


def test_table_plane_rejects_a_geom_that_is_not_a_box(scene):
    model = copy.deepcopy(scene.mj_model)
    with pytest.raises(ValueError, match="not the table box"):
        table_top_as_plane(model, scene.floor_geom_id)
