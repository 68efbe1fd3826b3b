"""The Panda on real objects: its path and grip checks see every convex part of an object,
not its visual mesh (which collides with nothing)."""

import numpy as np
import pytest

from envs.robot import executor
from envs.robot.config import ExecutorConfig
from envs.robot.path import StaticCheck
from envs.robot.sim import executor_model, other_geoms
from envs.world import real_objects
from envs.world.problems import generate_problem
from envs.world.scene import PART_GEOM_GROUP, build_scene, object_qpos

CONFIG = ExecutorConfig()
HULL = ExecutorConfig(grasp_source="hull")


@pytest.fixture(scope="module")
def scene():
    shapes = {s.name: s for s in real_objects.real_shapes("test")}
    return build_scene(generate_problem(3, 2, "test", shapes=[shapes["can"], shapes["bread"]]))


@pytest.fixture(scope="module")
def free_spot(scene):
    p = scene.problem
    lo, hi = p.table_center - p.table_half_extents, p.table_center + p.table_half_extents
    return np.array([[hi[0] - 0.08, lo[1] + 0.1, p.table_height]])


def test_engine_marks_every_part_and_no_visual_geom(scene):
    engine = executor_model(scene, CONFIG)
    model = scene.mj_model
    for i, body in enumerate(scene.obj_body_ids):
        parts = np.flatnonzero((model.geom_bodyid == body)
                               & (model.geom_group == PART_GEOM_GROUP))
        assert len(parts) == len(scene.problem.shapes[i].parts) > 1
        np.testing.assert_array_equal(np.flatnonzero(engine.geom_object == i), parts)
        assert engine.geom_object[scene.obj_geom_ids[i]] == -1
        assert not other_geoms(engine, i)[parts].any()
        assert other_geoms(engine, 1 - i)[parts].all()
    assert np.all(engine.check_model.geom_margin[engine.geom_object >= 0]
                  == CONFIG.path_clearance)


def test_carried_parts_collide_with_the_other_objects_parts(scene):
    engine = executor_model(scene, CONFIG)
    start = scene.problem.start_pos
    check = StaticCheck(engine, object_qpos(scene, start), 0, CONFIG)
    onto = start.copy()
    onto[0, :2] = start[1, :2]  # the can carried into the bread
    assert check._any_collides(object_qpos(scene, onto)[None], np.array([True]))
    assert not check._any_collides(object_qpos(scene, start)[None], np.array([True]))


@pytest.mark.slow  # two Panda executions of a real object
def test_placement_inside_a_real_object_is_blocked_and_a_free_one_holds(scene, free_spot):
    start = scene.problem.start_pos
    inside = start[1:2].copy()
    plan = executor.plan_execution(scene, start, 0, inside, config=HULL)
    # its hull's vertices, before IK, or the static check of every part
    assert executor.REASON_NAMES[plan.reason] in ("hand_blocked", "path_blocked")
    result = executor.execute(scene, start, 0, np.concatenate([inside, free_spot]))
    assert result.reason_name == "ok" and result.placement == 1, result
    assert result.error < 0.01
    np.testing.assert_allclose(result.positions[1], start[1], atol=3e-3)


def test_executions_in_scenes_of_different_part_counts_run_together(scene, free_spot):
    shapes = {s.name: s for s in real_objects.real_shapes("test")}
    other = build_scene(generate_problem(3, 2, "test", shapes=[shapes["milk"], shapes["bread"]]))
    assert other.mj_model.ngeom != scene.mj_model.ngeom  # one layout each
    scenes = [scene, other]
    results = executor.execute_many(scenes, [s.problem.start_pos for s in scenes], [1, 1],
                                    [free_spot, free_spot])
    for r in results:  # the bread of each scene, moved in one call
        assert r.reason_name == "ok" and r.error < 0.01, r
