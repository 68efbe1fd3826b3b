"""The executor's static path check: the shared pick verdict and the rest-overlap rule."""

import numpy as np
import pytest

from envs.robot import executor
from envs.robot.config import ExecutorConfig
from envs.robot.path import StaticCheck
from envs.robot.sim import executor_model
from envs.robot.grasp import grasp_candidates, object_points
from envs.world.problems import generate_problem
from envs.world.scene import build_scene, object_qpos

CONFIG = ExecutorConfig(grasp_source="hull")  # grasps of the hull: the tests build them so


@pytest.fixture(scope="module")
def scene():
    return build_scene(generate_problem(3, 2))


def _along(scene, positions, obj, axis):
    """(min, max) of object `obj`'s hull along the unit xy direction `axis` (m)."""
    p = object_points(scene, positions, obj)[:, :2] @ axis
    return float(p.min()), float(p.max())


def _beside(scene, positions, axis, gap):
    """positions with object 1 moved `gap` (m; < 0: overlapping) beyond object 0 along
    `axis`, centred on object 0 across it."""
    out = positions.copy()
    out[1, :2] = out[0, :2]
    hi0 = _along(scene, out, 0, axis)[1]
    lo1 = _along(scene, out, 1, axis)[0]
    out[1, :2] += axis * (hi0 + gap - lo1)
    return out


def _closing_axis(grasp):
    return np.array([np.sin(grasp.yaw), -np.cos(grasp.yaw)])


def test_rest_overlap_is_tolerated_but_not_deepened(scene):
    start = scene.problem.start_pos
    engine = executor_model(scene, CONFIG)
    grasp = grasp_candidates(object_points(scene, start, 0),
                             float(scene.problem.table_height), CONFIG, 1)[0]
    # Along the hand's x axis (across the closing direction) the fingers stay clear.
    along = np.array([np.cos(grasp.yaw), np.sin(grasp.yaw)])
    overlapped = _beside(scene, start, along, -0.006)
    base = object_qpos(scene, overlapped)
    check = StaticCheck(engine, base, 0, CONFIG)
    other = np.flatnonzero(engine.geom_object == 1)[0]
    assert check.held_limit[other] == pytest.approx(0.006, abs=1.5e-3)
    assert check.held_limit[engine.table_geom] == CONFIG.held_penetration_tol
    rest = base[None]
    assert not check._any_collides(rest, np.array([True]))
    deeper = rest.copy()
    deeper[0, engine.qpos_adr[0]:engine.qpos_adr[0] + 2] += 0.004 * along
    assert check._any_collides(deeper, np.array([True]))
    # Without the overlap at rest, a 6 mm overlap while carrying is a collision.
    free = StaticCheck(engine, object_qpos(scene, start), 0, CONFIG)
    assert free.held_limit[other] == CONFIG.held_penetration_tol
    assert free._any_collides(rest, np.array([True]))


def _outcome(plan):
    return (plan.reason, plan.placement, plan.grasp.yaw, tuple(plan.grasp.centre))


@pytest.mark.timeout(900)  # every grasp height's full check, on a loaded 2-core CPU
def test_shared_pick_verdict_gives_the_plans_of_a_full_check(scene, monkeypatch):
    p = scene.problem
    hi = p.table_center + p.table_half_extents
    lo = p.table_center - p.table_half_extents
    # Object 1 out of object 0's way (in the problem it stands close beside it).
    isolated = p.start_pos.copy()
    isolated[1] = [hi[0] - 0.08, hi[1] - 0.08, p.table_height]
    targets = np.array([isolated[1],  # inside object 1: blocked at the place
                        [hi[0] - 0.08, lo[1] + 0.1, p.table_height],
                        [hi[0] - 0.12, lo[1] + 0.2, p.table_height]])
    grasp = grasp_candidates(object_points(scene, isolated, 0), float(p.table_height),
                             CONFIG, 1)[0]
    # A neighbour 4 mm beyond object 0 along the closing direction: the open fingers hit it.
    blocked = _beside(scene, isolated, _closing_axis(grasp), 0.004)
    checks = []
    original_init = StaticCheck.__init__

    def recording_init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        checks.append(self)

    monkeypatch.setattr(StaticCheck, "__init__", recording_init)
    # the static check alone: no cloud of the neighbour for the check before IK
    alone = {"clouds": np.zeros((2, 1, 3)), "cloud_mask": np.array([True, False])}
    shared = [executor.plan_execution(scene, pos, 0, targets, config=CONFIG, **alone)
              for pos in (isolated, blocked)]
    assert not any(checks[0]._pick.values())  # nothing near object 0
    assert checks[1]._pick[(0, 0)] or checks[1]._pick[(0, 1)]  # the first grasp's pick hits

    def full_check(self, pick_key, path_q, path_tcp, grasp, per_segment, opening):
        poses, carrying, _ = self._poses(path_q, path_tcp, grasp, per_segment, opening)
        return self._any_collides(poses, carrying)

    monkeypatch.setattr(StaticCheck, "path_collides", full_check)
    full = [executor.plan_execution(scene, pos, 0, targets, config=CONFIG, **alone)
            for pos in (isolated, blocked)]
    assert [_outcome(a) for a in shared] == [_outcome(b) for b in full]
    assert shared[0].reason == executor.OK and shared[0].placement == 1
