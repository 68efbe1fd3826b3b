"""envs.world.rgbd: rendered frames through nerp_jax.perception give the ray caster's clouds."""

import numpy as np
import pytest

from envs.world import camera, rgbd
from envs.world.problems import generate_problem
from envs.world.scene import build_scene
from nerp_jax import perception as pc


@pytest.fixture(scope="module")
def fixed():
    problem = generate_problem(3, 5, "test")
    scene = build_scene(problem)
    config = camera.CameraConfig()
    return problem, scene, config, rgbd.render_rgbd(scene, problem.start_pos, config)


def test_frame_conventions(fixed):
    problem, scene, config, frame = fixed
    assert frame.depth.shape == frame.labels.shape == (config.height, config.width)
    assert frame.rgb.shape == (config.height, config.width, 3) and frame.rgb.dtype == np.uint8
    pc.checked_pose(frame.pose)  # a rigid transform
    # Most background pixels are the table, 1 m below the camera (scene.CAMERA_HEIGHT),
    # which looks straight down; the border shows the floor 0.4 m farther.
    background = frame.depth[frame.labels == 0]
    assert abs(np.median(background) - 1.0) < 1e-3 and background.max() <= 1.4 + 1e-5
    assert set(np.unique(frame.labels)) == set(range(problem.num_objects + 1))
    obj = frame.labels == 1
    np.testing.assert_allclose(frame.rgb[obj][0] / 255, problem.shapes[0].rgba[:3], atol=0.003)


def test_rgbd_path_gives_the_direct_clouds(fixed):
    problem, scene, config, frame = fixed
    n = problem.num_objects
    direct, counts = camera.observe_c(scene, problem.start_pos, np.random.default_rng(0),
                                      config, n, return_counts=True)
    exact = pc.PerceptionConfig(max_objects=n, num_points=config.num_points, table="none")
    obs, report = pc.perceive(frame.depth, frame.intrinsics, frame.pose, frame.labels,
                              frame.rgb, config=exact)
    np.testing.assert_array_equal(report.pixels, counts)  # the same pixels per object
    np.testing.assert_array_equal(report.kept, counts)
    for k in range(n):  # every perceived point is a ray caster's point, and back
        a, b = np.asarray(obs.points[k]), np.asarray(direct.points[k])
        gap = np.linalg.norm(a[:, None] - b[None], axis=-1)
        assert gap.min(1).max() < 1e-4 and gap.min(0).max() < 1e-4
    np.testing.assert_allclose(obs.colors, direct.colors, atol=0.003)
    # With the table fitted and removed, a few side pixels at the table go; the object
    # reference points stay within a pixel's footprint (about 6 mm at 1 m).
    footprint = 1.0 / frame.intrinsics[0, 0]
    fitted, report = pc.perceive(frame.depth, frame.intrinsics, frame.pose, frame.labels,
                                 frame.rgb, config=pc.PerceptionConfig(
                                     max_objects=n, num_points=config.num_points))
    np.testing.assert_allclose(report.plane, [0, 0, 1, -problem.table_height], atol=1e-4)
    assert np.all(report.kept >= 0.9 * counts)
    gap = np.linalg.norm(np.asarray(fitted.centroids()) - np.asarray(direct.centroids()), axis=1)
    assert gap.max() < footprint
