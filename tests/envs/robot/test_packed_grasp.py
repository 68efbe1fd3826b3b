"""A packed hand-built table where one closing direction fits: the executor finds it from
the camera's cloud, having dropped the blocked one before any IK; an occluded object's
cloud gives no_grasp_from_cloud."""

from __future__ import annotations

import numpy as np
import pytest

from envs.robot import executor
from envs.world import camera
from envs.world.objects import hull_shape
from envs.world.problems import Problem
from envs.world.scene import build_scene
from nerp_jax.hand import HandGeometry, hand_blocked

TABLE = 0.4


def box(name, half):
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 2)])
    return hull_shape(corners * np.asarray(half), name, "box", (0.6, 0.3, 0.2, 1.0))


@pytest.fixture(scope="module")
def packed():
    """Box 0 (3 x 6 x 5 cm) with low boxes 1.2 cm beyond its x faces, where the pads of
    the narrow grasp (closing along x) would go, and low boxes 3 cm beyond its y faces,
    clear of the pads closing along y; the hand box passes above them all."""
    centre = np.array([0.55, 0.0, TABLE])
    low = [0.012, 0.03, 0.015]
    shapes = [box("target", [0.015, 0.03, 0.025]), box("left", low), box("right", low),
              box("front", [0.03, 0.012, 0.015]), box("back", [0.03, 0.012, 0.015])]
    offsets = np.array([[0, 0, 0], [-0.039, 0, 0], [0.039, 0, 0], [0, 0.072, 0],
                        [0, -0.072, 0]])
    start = centre + offsets
    goal = start.copy()
    goal[0] = [0.55, 0.25, TABLE]
    problem = Problem(table_half_extents=np.array([0.2, 0.35]), table_height=TABLE,
                      shapes=tuple(shapes), start_pos=start, goal_pos=goal,
                      yaw=np.zeros(5), seed=-1, split="test",
                      table_center=np.array([0.55, 0.0]))
    return build_scene(problem)


def test_only_the_wide_grasp_fits_and_the_executor_takes_it(packed):
    p = packed.problem
    seen = camera.observe_c(packed, p.start_pos, np.random.default_rng(0))
    cloud = np.asarray(seen.points)
    grasps = executor.grasp_candidates(cloud[0], TABLE, executor.ExecutorConfig(), 4)
    across = np.abs(np.stack([g.across for g in grasps]))
    others = cloud[1:].reshape(-1, 3)
    gap = executor.grasp_clearance(grasps, others, np.zeros((1, 3)),
                                   executor.ExecutorConfig())[0]
    along_x = across[:, 0] > 0.99
    assert along_x.any() and (across[:, 1] > 0.99).any()  # both box axes are offered
    assert np.all(gap[along_x] == 0.0) and not hand_blocked(HandGeometry(), gap[~along_x]).any()
    plan = executor.plan_execution(packed, p.start_pos, 0, p.goal_pos[:1])
    assert plan.reason == executor.OK
    np.testing.assert_allclose(np.abs(plan.grasp.across), [0.0, 1.0], atol=0.02)
    np.testing.assert_allclose(plan.grasp.width, 0.06, atol=0.008)  # seen by the camera


def test_hull_oracle_takes_the_same_grasp(packed):
    p = packed.problem
    config = executor.ExecutorConfig(grasp_source="hull")
    plan = executor.plan_execution(packed, p.start_pos, 0, p.goal_pos[:1], config=config)
    assert plan.reason == executor.OK
    np.testing.assert_allclose(np.abs(plan.grasp.across), [0.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(plan.grasp.width, 0.06, atol=1e-5)


def test_an_occluded_object_gives_no_grasp_from_cloud(packed):
    p = packed.problem
    seen = camera.observe_c(packed, p.start_pos, np.random.default_rng(0))
    mask = np.asarray(seen.mask).copy()
    mask[0] = False  # as the camera reports an object it does not see
    result = executor.execute(packed, p.start_pos, 0, p.goal_pos[:1],
                              clouds=np.asarray(seen.points), cloud_mask=mask)
    assert result.reason_name == "no_grasp_from_cloud" and result.placement == -1
    np.testing.assert_array_equal(result.positions, p.start_pos)
    thin = np.repeat(np.asarray(seen.points)[0, :1], 64, axis=0)  # one point, repeated
    result = executor.execute(packed, p.start_pos, 0, p.goal_pos[:1], points=thin)
    assert result.reason_name == "no_grasp_from_cloud"


def test_the_hull_oracle_is_a_flag_of_the_closed_loop():
    from eval.loop import rollout

    loop = rollout.parse_args(["--loop.executor-config.grasp-source", "hull"]).loop
    assert loop.executor_config.grasp_source == "hull"
    assert rollout.parse_args([]).loop.executor_config.grasp_source == "cloud"
    with pytest.raises(ValueError, match="grasp_source"):
        executor.ExecutorConfig(grasp_source="mesh")
