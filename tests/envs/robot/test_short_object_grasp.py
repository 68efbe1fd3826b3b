"""A short object among low plates: the executor grips it as high as its side allows
(`min_contact` of pad below its top), above the plates, and the planner's hand check
judges that same grasp (nerp_jax.hand.grasp_tips), where it used to check the tall
object's height and refuse."""

from __future__ import annotations

import numpy as np
import pytest

from envs.robot import agreement, executor
from envs.robot.grasp import PAD_TIP_BELOW_TCP
from envs.world.objects import hull_shape
from envs.world.problems import Problem
from envs.world.scene import build_scene
from nerp_jax import hand
from nerp_jax.config import PlanConfig

TABLE = 0.4
PLATE = 0.005  # plate height (m): below the executor's finger tips by more than `clearance`
# The planner's check before: tips `highest_tip_below_top` below the top whatever the table
# (a table clearance that never binds), 2 axes, no cloud error.
BEFORE = PlanConfig().with_settings({"hand.table_clearance": -1.0, "hand.grasp_axes": 2,
                                     "hand.cloud_error_fingers": 0.0,
                                     "hand.cloud_error_hand": 0.0})


def box(name, half):
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 2)])
    return hull_shape(corners * np.asarray(half), name, "box", (0.6, 0.3, 0.2, 1.0))


@pytest.fixture(scope="module")
def short_scene():
    """Box 0 (3 x 6 x 3 cm) with 5 mm plates 5 mm beyond each face, under the finger pads
    of both its grasp axes."""
    centre = np.array([0.55, 0.0, TABLE])
    shapes = [box("short", [0.015, 0.03, 0.015])]
    shapes += [box(f"plate_x{k}", [0.02, 0.03, PLATE / 2]) for k in range(2)]
    shapes += [box(f"plate_y{k}", [0.03, 0.02, PLATE / 2]) for k in range(2)]
    offsets = np.array([[0, 0, 0], [0.04, 0, 0], [-0.04, 0, 0], [0, 0.055, 0],
                        [0, -0.055, 0]])
    start = centre + offsets
    problem = Problem(table_half_extents=np.array([0.2, 0.35]), table_height=TABLE,
                      shapes=tuple(shapes), start_pos=start, goal_pos=start.copy(),
                      yaw=np.zeros(5), seed=-1, split="test",
                      table_center=np.array([0.55, 0.0]))
    return build_scene(problem)


def test_the_executors_tips_on_a_short_object():
    g = hand.HandGeometry()
    top = TABLE + 0.03
    lowest, levels, highest = hand.grasp_tips(g, top, TABLE)
    assert float(lowest) == pytest.approx(TABLE + g.table_clearance)  # the table raises it
    assert float(highest) == pytest.approx(top - g.min_contact)  # pads keep min_contact
    assert float(highest) > top - g.highest_tip_below_top  # above a tall object's rule
    tall = hand.grasp_tips(g, TABLE + 0.1, TABLE)[2]
    assert float(tall) == pytest.approx(TABLE + 0.1 - g.highest_tip_below_top)


@pytest.mark.slow  # plans and executes on the Panda
def test_the_planner_accepts_the_short_grasp_the_executor_takes(short_scene):
    positions = np.asarray(short_scene.problem.start_pos, np.float64)
    config = executor.ExecutorConfig(backend="c")
    planner, reasons = agreement.verdicts(short_scene, positions, np.random.default_rng(0),
                                          config, plan_configs=[PlanConfig(), BEFORE])
    assert reasons[0] == "ok"  # the reference: the executor plans the pick
    assert planner[0, 0]  # the planner's check now agrees
    assert not planner[1, 0]  # the check at a tall object's height refused it
    plan = executor.plan_execution(short_scene, positions, 0, positions[:1], config=config)
    tip = plan.grasp.centre[2] - PAD_TIP_BELOW_TCP
    top = TABLE + 0.03
    assert tip == pytest.approx(float(hand.grasp_tips(config.hand, top, TABLE)[2]), abs=1e-3)
    assert tip - (TABLE + PLATE) > config.hand.clearance  # the pads pass above the plates
