"""One hand: the planner's geometry (nerp_jax.PlanConfig.hand, a HandGeometry of
nerp_jax.hand, which import no MuJoCo) is the executor's (ExecutorConfig.hand) and matches the Panda's finger
pads and hand box (envs.world.panda) and envs.robot.grasp."""

from __future__ import annotations

import numpy as np
import pytest

from envs.robot import grasp
from envs.robot.config import ExecutorConfig
from envs.world import panda
from nerp_jax.config import PlanConfig
from nerp_jax.hand import HandGeometry

PLAN, EXECUTOR = PlanConfig(), ExecutorConfig()
HAND = EXECUTOR.hand
PAD_HALF = panda.FINGER_BOX[0]  # half sizes of a finger pad box (x, y across, z)


def test_the_planners_hand_is_the_executors():
    assert HandGeometry.from_plan_config(PLAN) == HAND == HandGeometry()


def pad_faces(width):
    """(inner, outer) face of an open pad beyond the object's side (m), from the
    executor's own finger opening (slide position) and the pad box."""
    inner = grasp.finger_opening(width, EXECUTOR) + grasp.PAD_INNER_OFFSET - width / 2
    return inner, inner + 2 * PAD_HALF[1]


@pytest.mark.parametrize("width", [0.02, 0.04, 0.05])
def test_open_pads_span_the_planners_finger_box(width):
    inner, outer = pad_faces(width)
    np.testing.assert_allclose(inner, PLAN.hand.finger_gap, atol=1e-9)
    np.testing.assert_allclose(outer, PLAN.hand.finger_gap + PLAN.hand.finger_thickness, atol=1e-9)


def test_pads_of_wide_objects_stay_inside_the_box():
    """Past 2 (FINGER_RANGE max + pad offset - gap) = 5.8 cm the slide limit opens them less."""
    for width in np.linspace(0.06, PLAN.hand.max_grasp_width, 5):
        inner, outer = pad_faces(width)
        hand = PLAN.hand
        assert 0.0 < inner < hand.finger_gap and outer < hand.finger_gap + hand.finger_thickness


def test_pad_width_tip_depth_and_widest_grasp():
    np.testing.assert_allclose(PLAN.hand.finger_half_width, PAD_HALF[0], atol=1e-9)
    # the executor's lowest TCP, 3.6 cm below the top, puts the tips 4.4 cm below it
    assert 0.0 < PLAN.hand.finger_reach_below_top - grasp.PAD_TIP_BELOW_TCP < 0.04
    margin = 0.5 * (grasp.MAX_GRIPPER_GAP - PLAN.hand.max_grasp_width)  # free each side, open
    assert 0.0 < margin < PLAN.hand.finger_gap


def test_hand_box_above_the_fingers_is_the_panda_hand():
    half, centre = panda._HAND_BOX
    np.testing.assert_allclose(HAND.hand_half_along, half[0], atol=1e-9)
    np.testing.assert_allclose(HAND.hand_half_across, half[1], atol=1e-9)  # fingers slide along y
    bottom_above_tcp = panda.TCP_OFFSET - (centre[2] + half[2])
    np.testing.assert_allclose(HAND.hand_above_tips, bottom_above_tcp + grasp.PAD_TIP_BELOW_TCP,
                               atol=1e-9)


def test_wrist_above_the_hand_box_is_link7s_capsule():
    (_, end), radius = panda._LINK_CAPSULES[7]  # link 7's capsule along its z, to the hand
    np.testing.assert_allclose(HAND.wrist_radius, radius, atol=1e-9)
    above_tcp = panda.TCP_OFFSET + panda._HAND_FRAME[0][2] - end[2]
    np.testing.assert_allclose(HAND.wrist_above_tips, above_tcp + grasp.PAD_TIP_BELOW_TCP,
                               atol=1e-9)


def test_grasp_axes_match_the_executors_choice():
    assert PLAN.hand.axis_separation == HAND.axis_separation
    assert PLAN.hand.grasp_axes <= EXECUTOR.max_grasp_axes  # the executor tries all of them
