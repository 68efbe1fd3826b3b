"""The gripper-aware check against analytic oracles on hand-built box clouds."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax import hand_check
from nerp_jax.hand_check import hand_pickable
from nerp_jax.config import PlanConfig
from nerp_jax.hand import HandGeometry

CONFIG = PlanConfig()
REACH = CONFIG.hand.finger_gap + CONFIG.hand.finger_thickness  # fingers beyond the object's side (m)
MARGIN = HandGeometry().clearance  # nearer than this to the fingers blocks them (m)
grasp_frames = jax.jit(hand_check.grasp_frames, static_argnums=0)
pick_clear = jax.jit(hand_check.pick_clear, static_argnums=0)


def box(centre, half, yaw=0.0, points=200, seed=0):
    """f32[P,3] points on the top and the sides of a box turned by `yaw` (rad)."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 5, points)
    local = rng.uniform(-1.0, 1.0, (points, 3))
    axis = np.where(face < 4, face // 2, 2)
    local[np.arange(points), axis] = np.where((face < 4) & (face % 2 == 0), -1.0, 1.0)
    local = local * half
    # every corner of the top, so extents are exact
    corners = np.array([[sx, sy, 1.0] for sx in (-1, 1) for sy in (-1, 1)]) * half
    local[:4] = corners
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (local @ rot.T + np.asarray(centre)).astype(np.float32)


def test_grasp_axes_are_the_box_normals_narrowest_first():
    yaw = np.deg2rad(30.0)
    half = np.array([0.02, 0.035, 0.03])
    points = jnp.asarray(box([0.5, 0.1, 0.43], half, yaw))[None]
    frames = grasp_frames(CONFIG, points)
    across = np.asarray(frames.across[0])
    # the narrow side's normal is the box's x axis at 30 deg, then its y axis (120 deg)
    for a, angle in zip(across, (30.0, 120.0)):
        assert abs(abs(np.dot(a, [np.cos(np.deg2rad(angle)), np.sin(np.deg2rad(angle))]))
                   - 1.0) < 1e-6
    # a box has two width minima: the other axes the config allows are not found
    np.testing.assert_array_equal(np.asarray(frames.found[0]), [True, True, False, False])
    np.testing.assert_allclose(np.asarray(frames.half_width[0, :2]), half[:2], atol=1e-4)
    across = across[:2]
    centre = np.asarray(frames.centre[0, :2]) - [0.5, 0.1]
    # across: the middle of the extent; along the pads: the mean of the sampled cloud
    np.testing.assert_allclose(np.einsum("ak,ak->a", centre, across), 0.0, atol=1e-4)
    np.testing.assert_allclose(centre, 0.0, atol=4e-3)
    np.testing.assert_allclose(float(frames.tip_z[0]), 0.46 - CONFIG.hand.finger_reach_below_top,
                               atol=1e-6)
    np.testing.assert_array_equal(np.asarray(frames.usable[0]), np.asarray(frames.found[0]))
    wide = grasp_frames(CONFIG, jnp.asarray(box([0.5, 0.1, 0.43], [0.05, 0.06, 0.03]))[None])
    assert not np.asarray(wide.usable).any()  # wider than the open gripper both ways


def scene(gap_x, gap_y):
    """A 4 x 4 cm box at the origin with neighbours `gap_x` beyond its +x side and
    `gap_y` beyond its +y side (m). Returns points f32[3,P,3] and mask bool[3]."""
    half = np.array([0.02, 0.02, 0.025])
    moving = box([0.0, 0.0, 0.025], half, seed=1)
    right = box([0.02 + gap_x + 0.02, 0.0, 0.025], half, seed=2)
    ahead = box([0.0, 0.02 + gap_y + 0.02, 0.025], half, seed=3)
    return jnp.asarray(np.stack([moving, right, ahead])), jnp.ones(3, bool)


@functools.partial(jax.jit, static_argnums=0)
def _fits(config, points, mask, place):
    far = points.at[0].add(jnp.array([1.0, 1.0, 0.0]))
    frames = hand_check.grasp_frames(config, far)
    clear = hand_check.pick_clear(config, frames, far, mask)
    delta = jnp.concatenate([place - 1.0, jnp.zeros(1)])[None]
    return hand_check.hand_fits(config, frames, clear, jnp.int32(0), delta, far, mask)[0]


def fits_at(points, mask, place, config=CONFIG):
    """Does the hand fit when object 0 moves (from far away) to `place` xy?

    The pick happens far from everything; the placement is where `points` has object 0.
    """
    return bool(_fits(config, points, mask, jnp.asarray(place, jnp.float32)))


def test_blocked_fingers_reject_the_placement_and_moving_the_neighbour_clears_it():
    tight = REACH / 2  # the neighbour stands inside the finger boxes
    points, mask = scene(tight, tight)
    assert not fits_at(points, mask, (0.0, 0.0))  # both closing axes blocked
    points, mask = scene(REACH + MARGIN + 0.005, tight)  # move the +x neighbour clear of the fingers
    assert fits_at(points, mask, (0.0, 0.0))  # the x axis is free now
    one_axis = PlanConfig(grasp_axes=1)  # the narrowest axis only; here x (ties: 0 deg first)
    points, mask = scene(REACH + MARGIN + 0.005, tight)
    assert fits_at(points, mask, (0.0, 0.0), one_axis)
    points, mask = scene(tight, REACH + MARGIN + 0.005)
    assert not fits_at(points, mask, (0.0, 0.0), one_axis)


@pytest.mark.parametrize("gap,fits", [(0.004, False), (REACH - 0.002, False),
                                      (REACH + MARGIN - 0.001, False),
                                      (REACH + MARGIN + 0.002, True)])
def test_the_finger_box_ends_at_the_pads_outer_face(gap, fits):
    points, mask = scene(gap, gap)
    assert fits_at(points, mask, (0.0, 0.0)) == fits


def test_a_neighbour_below_the_finger_tips_does_not_block():
    points, mask = scene(0.005, 0.005)
    tall = points.at[0, :, 2].multiply(4.0)  # the moving box is 20 cm tall: tips at 15.6 cm
    assert fits_at(tall, mask, (0.0, 0.0))


def test_pick_clearance_and_pickable_objects():
    tight = REACH / 2
    points, mask = scene(tight, tight)
    frames = grasp_frames(CONFIG, points)
    clear = np.asarray(pick_clear(CONFIG, frames, points, mask))
    assert not clear[0].any()  # the middle box: both axes blocked by its neighbours
    assert clear[1].any() and clear[2].any()  # each neighbour has a free side
    pickable = np.asarray(hand_pickable(frames, jnp.asarray(clear)))
    np.testing.assert_array_equal(pickable, [False, True, True])
    padded = np.asarray(pick_clear(CONFIG, frames, points, jnp.array([True, False, False])))
    assert padded[0].all()  # padding slots never block


def test_hand_config_is_checked():
    for bad in ({"hand_check": "arm"}, {"finger_gap": -0.01}, {"grasp_axes": 0},
                {"grasp_directions": 2}, {"axis_separation": 120.0}):
        with pytest.raises(ValueError, match="PlanConfig"):
            PlanConfig(**bad)


def fingers_hit_numpy(points0, place_xy, obstacle):
    """Brute force for a box graspable across x only: does any obstacle point lie in the
    finger boxes of cloud points0 f32[P,3] moved so its extent's middle is place_xy?"""
    lo, hi = points0[:, :2].min(0), points0[:, :2].max(0)
    half_x = 0.5 * (hi[0] - lo[0])
    s = np.abs(obstacle[:, 0] - place_xy[0])
    t = np.abs(obstacle[:, 1] - place_xy[1])
    high = obstacle[:, 2] >= points0[:, 2].max() - CONFIG.hand.finger_reach_below_top
    return bool(np.any((s <= half_x + REACH) & (t <= CONFIG.hand.finger_half_width) & high))


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_plan_keeps_the_fingers_off_a_neighbour_at_the_goal():
    """Shipped model: box 0 (graspable across x only: 9 cm along y) has its goal 1 cm from
    the side of box 1, which stands at its own goal. The object-only check (the paper)
    puts box 0 exactly at its goal, where the open fingers would hit box 1 (brute force);
    with the finger check preferred over the free goal move (`rules.goal_over_hand` off;
    with it on, the default, teleport takes the goal move) no first move puts the fingers
    on box 1."""
    from nerp_jax.checkpoint import load_model
    from nerp_jax.planner import plan
    from nerp_jax.types import make_observation

    params, model = load_model()
    halves = np.array([[0.015, 0.045, 0.025], [0.02, 0.02, 0.025], [0.02, 0.02, 0.025]])
    start = np.array([[0.35, -0.2, 0.425],  # box 0, far from its goal
                      [0.545, 0.0, 0.425],  # box 1 at its goal, 1 cm beyond goal 0's +x side
                      [0.65, 0.2, 0.425]])  # box 2 at its goal
    goals = np.array([[0.5, 0.0, 0.425], start[1], start[2]])
    clouds = np.stack([box(c, h, points=128, seed=k)
                       for k, (c, h) in enumerate(zip(start, halves))])
    colors = np.broadcast_to(np.eye(3)[:, None, :], clouds.shape).astype(np.float32)
    current = make_observation(clouds, colors)
    target = make_observation(clouds - start[:, None] + goals[:, None], colors)
    middle0 = 0.5 * (clouds[0, :, :2].min(0) + clouds[0, :, :2].max(0))

    def first_places(hand_check):
        config = PlanConfig.cpu(model=model).with_settings({"rules.hand_check": hand_check,
                                                            "rules.goal_over_hand": False})
        places = []
        for seed in range(4):
            result = plan(params, current, target, jax.random.key(seed), config)
            if int(result.object) == 0:
                places.append(middle0 + np.asarray(result.delta)[:2])
        return places

    paper = first_places(False)
    assert paper and all(fingers_hit_numpy(clouds[0], p, clouds[1]) for p in paper)
    assert not any(fingers_hit_numpy(clouds[0], p, clouds[1]) for p in first_places(True))


@pytest.mark.parametrize("height,fits", [(0.025, True), (0.06, False)])
def test_the_hand_box_above_the_fingers_meets_taller_neighbours(height, fits):
    """A neighbour beyond the pads' reach but within the hand box's 9.5 cm along the
    closing axis blocks it when it stands above the hand box's bottom (and its column)."""
    half = np.array([0.02, 0.045, 0.025])  # graspable across x only
    moving = box([0.0, 0.0, 0.025], half, seed=1)
    far = REACH + MARGIN + 0.02  # beyond the pads
    right = box([0.02 + far + 0.01, 0.0, height], [0.01, 0.02, height], seed=2)
    points, mask = jnp.asarray(np.stack([moving, right])), jnp.ones(2, bool)
    assert fits_at(points, mask, (0.0, 0.0)) == fits


def test_the_plan_configs_hand_section_is_the_hand_geometry():
    config = PlanConfig(hand=HandGeometry(finger_gap=0.02, grasp_axes=3, axis_separation=30.0))
    geometry = HandGeometry.from_plan_config(config)
    assert geometry is config.hand
    assert (geometry.finger_gap, geometry.grasp_axes, geometry.axis_separation) == (0.02, 3, 30.0)
    assert HandGeometry.from_plan_config(PlanConfig()) == HandGeometry()
    # the flat names of earlier versions set the same section
    assert PlanConfig(finger_gap=0.02, grasp_axes=3, axis_separation=30.0) == config
    with pytest.raises(ValueError, match="PlanConfig.hand.finger_gap must be >= 0"):
        PlanConfig(hand=HandGeometry(finger_gap=-0.01))
