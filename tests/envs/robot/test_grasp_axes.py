"""Grasp axes (nerp_jax.hand, the planner's): an elongated object is not gripped by its
rounded ends (a capsule's caps), while flat ends (a box's) stay graspable."""

import numpy as np
import pytest

from envs.robot.config import ExecutorConfig
from envs.robot.grasp import grasp_candidates
from envs.world import objects

CONFIG = ExecutorConfig()


def _capsules(count: int):
    rng = np.random.default_rng(0)
    shapes = (objects.sample_shape(rng, "test") for _ in range(400))
    found = [s for s in shapes if s.family == "capsule"][:count]
    assert len(found) == count
    return found


def _turn(vertices, yaw: float, offset=(0.3, -0.1, 0.4)):
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return vertices @ rot.T + np.asarray(offset)


def _angles_to(grasps, direction):
    """deg between each grasp's closing direction and the xy unit `direction`."""
    across = np.array([[np.sin(g.yaw), -np.cos(g.yaw)] for g in grasps])
    return np.rad2deg(np.arccos(np.clip(np.abs(across @ direction), 0.0, 1.0)))


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_capsule_is_never_gripped_by_its_caps(yaw):
    long_axis = np.array([np.cos(yaw), np.sin(yaw)])  # a capsule lies along its x
    for shape in _capsules(3):
        points = _turn(shape.vertices, yaw)
        grasps = grasp_candidates(points, 0.4, CONFIG, 4)
        assert np.all(_angles_to(grasps, long_axis) > 45.0)
        diameter = np.ptp(shape.vertices[:, 1])
        assert grasps[0].width == pytest.approx(diameter, abs=1e-6)


def test_flat_ends_of_an_elongated_box_stay_graspable():
    half = np.array([0.035, 0.018, 0.03])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 2)])
    box = _turn(corners * half, 0.4)
    grasps = grasp_candidates(box, 0.4, CONFIG, 4)
    widths = sorted({round(g.width, 6) for g in grasps})
    assert widths == pytest.approx([0.036, 0.07])  # across and along its length


def test_planner_and_executor_take_the_same_capsule_axes():
    """The planner's hand check (nerp_jax.hand_check with PlanConfig) offers the executor's
    axes: never a cap; its first axis is the executor's first."""
    import jax.numpy as jnp

    from nerp_jax import hand_check
    from nerp_jax.config import PlanConfig

    for shape in _capsules(2):
        points = _turn(shape.vertices, 0.7)
        frames = hand_check.grasp_frames(PlanConfig(), jnp.asarray(points[None], jnp.float32))
        across = np.asarray(frames.across[0])[np.asarray(frames.usable[0])]
        long_axis = np.array([np.cos(0.7), np.sin(0.7)])
        assert len(across) and np.all(np.abs(across @ long_axis) < np.sqrt(0.5))
        first = grasp_candidates(points, 0.4, CONFIG, 4)[0]
        assert abs(abs(first.across @ across[0]) - 1.0) < 1e-6
