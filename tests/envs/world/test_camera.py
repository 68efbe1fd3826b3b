"""Camera observations, checked against C MuJoCo ray casting and the object meshes."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.world.camera import (CameraConfig, make_observer, observe, observe_c, observe_with_counts,
                         pixel_rays)
from envs.world.problems import generate_problem, placed_footprint
from envs.world.scene import ROBOT_GEOM_GROUP, build_scene, object_qpos

N_SLOTS = 6


@pytest.fixture(scope="module")
def scene():
    return build_scene(generate_problem(5, 4, "test"))


@pytest.fixture(scope="module")
def clean(scene):
    return make_observer(scene, CameraConfig(), N_SLOTS)


def _c_mujoco_counts(scene, qpos, config, see_robot=False):
    """Pixels per object by C MuJoCo's mj_ray over the same pixel rays (oracle)."""
    m = scene.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)
    cam = scene.camera_id
    dirs = pixel_rays(config, m.cam_fovy[cam]).astype(np.float64) @ data.cam_xmat[cam].reshape(3, 3).T
    groups = np.ones(6, np.uint8) if see_robot else np.array(
        [g != ROBOT_GEOM_GROUP for g in range(6)], np.uint8)
    geom_id = np.zeros(1, np.int32)
    counts = np.zeros(scene.num_objects, int)
    for v in dirs:
        mujoco.mj_ray(m, data, data.cam_xpos[cam], v, groups, 1, -1, geom_id)
        hit = np.flatnonzero(scene.obj_geom_ids == geom_id[0])
        counts[hit] += 1
    return counts


def _surface_distance(shape, pos, yaw, points):
    """Max over faces of the signed plane distance of object-frame points (0 on surface)."""
    c, s = np.cos(yaw), np.sin(yaw)
    local = (points - pos) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    tri = shape.vertices[shape.faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.max(np.einsum("fk,pfk->pf", normals, local[:, None] - tri[None, :, 0]), axis=1)


@pytest.mark.timeout(240)
def test_shapes_surface_segmentation_padding(scene, clean):
    p = scene.problem
    obs, counts = clean(jnp.asarray(scene.home_qpos), jax.random.PRNGKey(0))
    assert obs.points.shape == obs.colors.shape == (N_SLOTS, 256, 3)
    assert obs.points.dtype == jnp.float32 and obs.mask.dtype == jnp.bool_
    np.testing.assert_array_equal(obs.mask, [True] * 4 + [False] * 2)
    np.testing.assert_array_equal(counts[4:], 0)
    assert np.all(np.asarray(obs.points[4:]) == 0) and np.all(np.asarray(obs.colors[4:]) == 0)
    # Segmentation equals C MuJoCo's ray casting (up to float32 grazing rays).
    expect = _c_mujoco_counts(scene, scene.home_qpos, CameraConfig())
    np.testing.assert_allclose(np.asarray(counts[:4]), expect, atol=2)
    assert np.all(expect >= 10)
    pts = np.asarray(obs.points, np.float64)
    for k in range(4):
        shape, pos, yaw = p.shapes[k], p.start_pos[k], p.yaw[k]
        dist = _surface_distance(shape, pos, yaw, pts[k])
        assert np.abs(dist).max() < 2e-4  # Points lie on the object's surface (m).
        assert pts[k, :, 2].min() >= p.table_height - 1e-4
        assert pts[k, :, 2].max() <= p.table_height + shape.height + 1e-4
        poly = placed_footprint(shape, pos, yaw)  # CCW: inside = left of every edge.
        edge = np.roll(poly, -1, axis=0) - poly
        rel = pts[k, :, None, :2] - poly[None]
        assert np.all(edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0] > -2e-4)
        np.testing.assert_allclose(np.asarray(obs.colors[k]),
                                   np.broadcast_to(shape.rgba[:3], (256, 3)), atol=1e-6)
        assert len(np.unique(pts[k], axis=0)) > 0.5 * counts[k]  # Many pixels are used.


@pytest.mark.timeout(240)
def test_moved_objects_and_occlusion(scene, clean):
    p = scene.problem
    positions = p.goal_pos.copy()
    positions[1] = [p.table_center[0], p.table_center[1], p.table_height - 0.3]  # Under the top.
    qpos = object_qpos(scene, positions)
    obs, counts = clean(jnp.asarray(qpos), jax.random.PRNGKey(1))
    assert counts[1] == 0 and not obs.mask[1] and np.all(np.asarray(obs.points[1]) == 0)
    expect = _c_mujoco_counts(scene, qpos, CameraConfig())
    np.testing.assert_allclose(np.asarray(counts[:4]), expect, atol=2)
    for k in (0, 2, 3):
        dist = _surface_distance(p.shapes[k], positions[k], p.yaw[k], np.asarray(obs.points[k]))
        assert np.abs(dist).max() < 2e-4


@pytest.mark.timeout(240)
def test_keys_jit_vmap(scene, clean):
    q = jnp.asarray(scene.home_qpos)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    a, _ = clean(q, keys[0])
    b, _ = clean(q, keys[0])
    np.testing.assert_array_equal(a.points, b.points)
    batched, counts = jax.vmap(clean, in_axes=(None, 0))(q, keys)
    np.testing.assert_allclose(batched.points[0], a.points, atol=1e-6)
    assert counts.shape == (2, N_SLOTS)
    assert not np.allclose(batched.points[0], batched.points[1])  # Resampling differs.
    # The host entry point reuses a cached compiled observer and agrees.
    c = observe(scene, scene.home_qpos, keys[0], CameraConfig(), N_SLOTS)
    np.testing.assert_allclose(c.points, a.points, atol=1e-6)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_robot_noise_and_dropout(scene):
    """One compile covers the visible arm (exact kinematics path) and every noise model."""
    cfg = CameraConfig(see_robot=True, dropout_prob=0.3, depth_noise_std=0.002,
                       color_noise_std=0.05)
    p = scene.problem
    positions = p.start_pos.copy()
    positions[0, :2] = [0.5545, 0.0]  # Right under the hand at home: the arm hides it.
    q = object_qpos(scene, positions)
    obs, counts = observe_with_counts(scene, q, jax.random.PRNGKey(4), cfg, N_SLOTS)
    with_robot = _c_mujoco_counts(scene, q, cfg, see_robot=True)
    without = _c_mujoco_counts(scene, q, cfg, see_robot=False)
    assert with_robot[0] < 0.8 * without[0] and np.all(with_robot <= without)
    counts = np.asarray(counts[:4])
    assert np.all(counts <= with_robot + 2)
    assert 0.55 < counts.sum() / with_robot.sum() < 0.85  # 30% of the labels dropped.
    for k in range(4):  # Labels stay right: points lie on their object up to the noise.
        if obs.mask[k]:
            dist = _surface_distance(p.shapes[k], positions[k], p.yaw[k],
                                     np.asarray(obs.points[k], np.float64))
            assert np.abs(dist).max() < 0.012
    dist = np.concatenate([_surface_distance(p.shapes[k], positions[k], p.yaw[k],
                                             np.asarray(obs.points[k], np.float64))
                           for k in range(1, 4) if obs.mask[k]])
    assert len(dist) >= 256 and 0.001 < np.std(dist) < 0.004  # About the 2 mm depth noise (near-vertical rays).
    seen = [k for k in range(4) if obs.mask[k]]
    colors = np.asarray(obs.colors)[seen]
    assert colors.min() >= 0 and colors.max() <= 1
    resid = colors - np.array([p.shapes[k].rgba[:3] for k in seen])[:, None]
    assert 0.02 < np.std(resid) < 0.06


def test_bad_input(scene):
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="qpos"):
        observe(scene, np.zeros(3), key)
    with pytest.raises(ValueError, match="qpos"):
        observe(scene, np.full(scene.mj_model.nq, np.nan), key)
    with pytest.raises(ValueError, match="max_objects"):
        observe(scene, scene.home_qpos, key, max_objects=2)
    with pytest.raises(ValueError, match="camera"):
        make_observer(scene, CameraConfig(camera_name="nope"))
    with pytest.raises(ValueError, match="dropout"):
        make_observer(scene, CameraConfig(dropout_prob=1.0))
    with pytest.raises(ValueError, match="depth_noise_std"):
        make_observer(scene, CameraConfig(depth_noise_std=-1.0))
    with pytest.raises(ValueError, match="key"):
        observe(scene, scene.home_qpos, np.zeros(5))


@pytest.mark.timeout(240)
def test_c_observer_matches_mjx_observer(scene, clean):
    """The C MuJoCo observer sees the same pixels and surfaces as the MJX one."""
    p = scene.problem
    positions = p.goal_pos.copy()
    positions[1] = [p.table_center[0], p.table_center[1], p.table_height - 0.3]  # Hidden.
    obs_c, counts_c = observe_c(scene, positions, np.random.default_rng(0), CameraConfig(),
                                N_SLOTS, return_counts=True)
    _, counts_j = clean(jnp.asarray(object_qpos(scene, positions)), jax.random.PRNGKey(0))
    np.testing.assert_allclose(counts_c, np.asarray(counts_j), atol=2)
    np.testing.assert_array_equal(obs_c.mask, [True, False, True, True, False, False])
    assert obs_c.points.shape == obs_c.colors.shape == (N_SLOTS, 256, 3)
    assert np.all(obs_c.points[~obs_c.mask] == 0) and np.all(obs_c.colors[~obs_c.mask] == 0)
    for k in (0, 2, 3):
        dist = _surface_distance(p.shapes[k], positions[k], p.yaw[k], obs_c.points[k])
        assert np.abs(dist).max() < 2e-4
        np.testing.assert_allclose(obs_c.colors[k], np.broadcast_to(p.shapes[k].rgba[:3],
                                                                    (256, 3)), atol=1e-6)
    again = observe_c(scene, positions, np.random.default_rng(0), CameraConfig(), N_SLOTS)
    np.testing.assert_array_equal(again.points, obs_c.points)  # Seeded.
    with pytest.raises(ValueError, match="positions must be finite"):
        observe_c(scene, positions[:2], np.random.default_rng(0))


def test_finer_camera_measures_object_moves_more_precisely():
    """The move of each object read off two observations (top-surface centroids, target
    minus current) against the true move: a 256x192 camera errs less than 128x96."""
    from nerp_jax.types import cloud_centroids

    errors = {}
    for width, height in ((128, 96), (256, 192)):
        config, rng, err = CameraConfig(width=width, height=height), np.random.default_rng(0), []
        for seed in range(6):
            problem = generate_problem(100 + seed, 5, "test")
            s = build_scene(problem)
            a = observe_c(s, problem.start_pos, rng, config)
            b = observe_c(s, problem.goal_pos, rng, config)
            moved = np.asarray(cloud_centroids(b.points, b.mask) - cloud_centroids(a.points, a.mask))
            true = problem.goal_pos - problem.start_pos
            seen = a.mask & b.mask
            err.extend(np.linalg.norm(moved[:, :2] - true[:, :2], axis=1)[seen])
        errors[width] = np.asarray(err)
    assert len(errors[128]) >= 25
    assert np.mean(errors[128]) < 0.003  # the centroid definition's purpose: mm, not cm
    assert np.mean(errors[256]) < 0.8 * np.mean(errors[128])
    assert np.max(errors[256]) < np.max(errors[128])


@pytest.mark.parametrize("config", [
    CameraConfig(),
    CameraConfig(width=256, height=192, position_jitter=0.01, depth_noise_std=0.001,
                 dropout_prob=0.1, color_noise_std=0.05, num_points=64),
])
def test_culled_rays_give_the_observation_of_every_ray(config):
    """observe_c casts only the pixels near objects; casting all of them gives
    bit-identical points, colours, masks and counts."""
    problem = generate_problem(7, 6, "test")
    s = build_scene(problem)
    arrangements = [problem.start_pos, problem.goal_pos]
    culled = [observe_c(s, pos, np.random.default_rng(3), config, 8, return_counts=True)
              for pos in arrangements]
    full = [observe_c(s, pos, np.random.default_rng(3), config, 8, return_counts=True,
                      cast_all_rays=True)
            for pos in arrangements]
    for (obs_a, counts_a), (obs_b, counts_b) in zip(culled, full):
        np.testing.assert_array_equal(counts_a, counts_b)
        assert counts_a.sum() > 0
        for field in ("points", "colors", "mask"):
            np.testing.assert_array_equal(getattr(obs_a, field), getattr(obs_b, field))


def test_sphere_pixels_hold_every_ray_that_meets_a_sphere():
    """Against the analytic ray-sphere test over every pixel ray: no ray that passes
    within a sphere is left out, and small far spheres leave most pixels out."""
    from envs.world.camera import sphere_pixels

    config, fovy = CameraConfig(width=64, height=48), 40.0
    dirs = pixel_rays(config, fovy).astype(np.float64)  # camera frame, unit
    rng = np.random.default_rng(0)
    angle = 0.3
    rotation = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)],
                         [0, np.sin(angle), np.cos(angle)]])
    origin = np.array([0.1, -0.2, 1.0])
    for _ in range(20):
        local = np.column_stack([rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3),
                                 -rng.uniform(0.5, 1.2, 3)])  # in front of the camera
        radii = rng.uniform(0.01, 0.06, 3)
        centres = origin + local @ rotation.T
        mask = sphere_pixels(config, fovy, origin, rotation, centres, radii)
        along = dirs @ local.T
        meets = np.any((np.sum(local ** 2, 1) - along ** 2 <= radii ** 2) & (along > 0), 1)
        assert not np.any(meets & ~mask)
        assert mask.mean() < 0.5
    behind = origin + np.array([0.0, 0.0, 0.05]) @ rotation.T
    assert sphere_pixels(config, fovy, origin, rotation, behind[None], [0.01]).all()
