"""Storage proposals: free spots of the workspace's occupancy grid, and the two-box swap
through `nerp_jax.plan` with the shipped model (the paper's configuration cannot do it)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax.checkpoint import load_model
from nerp_jax.config import PlanConfig, Sizes, StorageSettings
from nerp_jax.planner import plan
from nerp_jax.search import prepare
from nerp_jax.storage import distance_field, storage_deltas
from nerp_jax.types import make_observation
from nerp_jax.workspace import observed_extent

HALF = np.array([0.02, 0.03, 0.025])  # box half sizes (m)
TABLE = (0.3, 0.7, -0.3, 0.3)  # x_min, x_max, y_min, y_max (m)
RED, BLUE = (0.9, 0.1, 0.1), (0.1, 0.1, 0.9)


def box_cloud(rng, centre, half=HALF, points=128):
    """f64[P,3] points on the top and the four sides of an axis-aligned box."""
    face = rng.integers(0, 5, points)
    cloud = rng.uniform(-1.0, 1.0, (points, 3))
    axis = np.where(face < 4, face // 2, 2)
    cloud[np.arange(points), axis] = np.where((face < 4) & (face % 2 == 0), -1.0, 1.0)
    return np.asarray(centre) + cloud * half


def two_box_swap(gap=0.02, points=128):
    """(points f64[2,P,3], colors, target Observation, target cloud means f64[2,3]): two
    boxes `gap` apart along y, each one's target the other's place."""
    rng = np.random.default_rng(0)
    places = np.array([[0.5, -0.03 - gap / 2, 0.425], [0.5, 0.03 + gap / 2, 0.425]])
    clouds = np.stack([box_cloud(rng, c, points=points) for c in places])
    colors = np.stack([np.full((points, 3), RED), np.full((points, 3), BLUE)])
    target_points = clouds - places[:, None] + places[::-1, None]
    return clouds, colors, make_observation(target_points, colors), target_points.mean(1)


@functools.lru_cache(maxsize=None)
def shipped():
    return load_model()


def run_teleport(config, clouds, colors, target, seed, workspace=None):
    """Plans and teleports (translates the chosen cloud) until done or 2K steps; returns
    the final clouds and whether any plan had no free candidate."""
    params, _ = shipped()
    clouds, stuck = clouds.copy(), False
    for step in range(2 * len(clouds)):
        result = plan(params, make_observation(clouds, colors), target,
                      jax.random.key(100 * seed + step), config, workspace=workspace)
        if bool(result.done):
            break
        stuck |= bool(result.no_free_candidate)
        clouds[int(result.object)] += np.asarray(result.delta)
    return clouds, stuck


def test_storage_spots_lie_in_the_workspace_clear_of_the_clouds():
    """Spots keep the moved cloud inside the workspace (the argument) and clear both
    clouds (both places are pending goals)."""
    clouds, colors, target, _ = two_box_swap(gap=0.02, points=64)
    region = (0.3, 0.7, -0.2, 0.2)
    config = PlanConfig(sizes=Sizes(num_candidates=16), storage=StorageSettings(samples=8))
    problem, state, _ = prepare(make_observation(clouds, colors), target, config,
                                workspace=jnp.array(region))
    moves, clear, on_goal = storage_deltas(config, problem, state, jnp.int32(0),
                                           jax.random.key(3))
    moves = np.asarray(moves)
    assert np.all(np.asarray(clear))
    assert on_goal.shape == (8,) and not np.asarray(on_goal).any()  # off the pending goal too
    assert moves.shape == (8, 3) and np.all(moves[:, 2] == 0.0)
    moved = clouds[0][None, :, :2] + moves[:, None, :2]  # [S,P,2]
    assert np.all(moved[..., 0] >= region[0] - 1e-6) and np.all(moved[..., 0] <= region[1] + 1e-6)
    assert np.all(moved[..., 1] >= region[2] - 1e-6) and np.all(moved[..., 1] <= region[3] + 1e-6)
    # brute force: every moved point clears every point of both places by storage_gap
    others = clouds[:, :, :2].reshape(-1, 2)
    gap = np.linalg.norm(moved[:, :, None] - others[None, None], axis=-1).min((1, 2))
    assert gap.min() >= config.storage.gap


@pytest.mark.slow  # compiles plan and both baselines with a reach workspace
def test_storage_spots_and_baseline_spots_stay_within_reach():
    """A workspace whose reach ring leaves out the table's near half: every storage spot of
    NeRP's grid, and every free storage spot of the classical baselines, has its centre
    in the ring (the swap blocks both goals, so both store)."""
    from nerp_jax.baselines import BaselineConfig, heuristic_step

    clouds, colors, target, _ = two_box_swap(gap=0.02)
    ring = jnp.array(TABLE + (0.55, 0.9))  # TABLE's x: 0.3..0.7, the boxes at x = 0.5
    config = PlanConfig(num_candidates=16, storage_samples=8)
    problem, state, _ = prepare(make_observation(clouds, colors), target, config,
                                workspace=ring)
    for obj in range(2):
        moves, _, _ = storage_deltas(config, problem, state, jnp.int32(obj),
                                     jax.random.key(obj))
        spots = np.asarray(state.centroids[obj, :2] + moves[:, :2])
        assert np.all(np.linalg.norm(spots, axis=-1) >= 0.55 - 1e-6), (obj, spots)
    params, _ = shipped()
    out = heuristic_step(BaselineConfig(search=config), params["collision"], problem, state,
                         jax.random.key(5))
    spots = np.asarray(state.centroids[int(out.object), :2] + out.deltas[:, :2])
    free = np.asarray(out.free)
    assert not bool(out.goal_free) and free.any()  # blocked: storage spots, some free
    assert np.all(np.linalg.norm(spots[free], axis=-1) >= 0.55 - 1e-6)
    assert np.any(np.linalg.norm(spots[~free], axis=-1) < 0.55)  # the ring did reject some


def test_distance_field_matches_brute_force():
    rng = np.random.default_rng(1)
    occupied = rng.uniform(size=(12, 12)) < 0.05
    cell = np.array([0.01, 0.02])
    centres = np.stack(np.meshgrid(np.arange(12), np.arange(12), indexing="ij"), -1) * cell
    full = centres[occupied]
    want = np.linalg.norm(centres[:, :, None] - full[None, None], axis=-1).min(-1)
    np.testing.assert_allclose(np.asarray(distance_field(jnp.asarray(occupied),
                                                         jnp.asarray(cell))), want, atol=1e-6)


def test_observed_extent_is_the_box_of_all_clouds():
    clouds, colors, target, _ = two_box_swap(gap=0.06, points=64)
    extent = np.asarray(observed_extent(jnp.asarray(clouds), target.points,
                                        jnp.ones(2, bool), 0.01))
    xy = clouds[..., :2].reshape(-1, 2)
    np.testing.assert_allclose(extent[[0, 2]], xy.min(0) - 0.01, atol=1e-6)
    np.testing.assert_allclose(extent[[1, 3]], xy.max(0) + 0.01, atol=1e-6)


def test_storage_config_is_checked():
    assert PlanConfig(num_candidates=64).num_storage == 16
    assert PlanConfig(num_candidates=64, storage_samples=0).num_storage == 0
    for bad, field in (({"storage_samples": 64}, "samples"), ({"storage_samples": -1}, "samples"),
                       ({"storage_grid": 1}, "grid"), ({"storage_gap": -0.01}, "gap"),
                       ({"storage_temperature": -1.0}, "temperature"),
                       ({"storage_margin": -0.1}, "margin")):
        with pytest.raises(ValueError, match=rf"PlanConfig\.storage\.{field} must"):
            PlanConfig(num_candidates=64, **bad)
    with pytest.raises(ValueError, match="storage_region was removed"):  # workspace= instead
        PlanConfig(storage_region=(0.0, 1.0, 0.0, 1.0))


@pytest.mark.timeout(300)
def test_two_box_swap_succeeds_through_plan():
    """Both goals taken: a box goes to storage, the other to its goal, then the first."""
    clouds, colors, target, goals = two_box_swap(gap=0.02)
    config = PlanConfig.cpu(model=shipped()[1])
    for seed in range(2):
        final, stuck = run_teleport(config, clouds, colors, target, seed, np.array(TABLE))
        assert not stuck
        np.testing.assert_array_less(np.linalg.norm(final.mean(1) - goals, axis=-1), 0.005)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_paper_configuration_has_no_free_candidate_in_the_swap():
    """The ablation (storage_samples=0) reproduces the failure the storage spots fix."""
    clouds, colors, target, _ = two_box_swap(gap=0.02)
    config = PlanConfig.cpu(model=shipped()[1], storage_samples=0)
    final, stuck = run_teleport(config, clouds, colors, target, seed=0, workspace=np.array(TABLE))
    assert stuck and np.allclose(final, clouds)


PACKED_TABLE = np.array([0.30, 0.54, -0.07, 0.16], np.float32)  # x_min, x_max, y_min, y_max
FREE_STRIP_Y = 0.07  # m: the table is packed below this y, free above it


def packed_table(points=128):
    """(current Observation, target Observation, swap pair): eight boxes in two rows of
    four with 2 cm gaps fill the table but a 9 cm strip at its far y edge; objects 1 and 2
    swap places, the others are at their goals."""
    rng = np.random.default_rng(4)
    places = np.array([[x, y, 0.425] for y in (-0.04, 0.04) for x in (0.33, 0.39, 0.45, 0.51)])
    goals = places.copy()
    goals[[1, 2]] = places[[2, 1]]
    shape = np.stack([box_cloud(rng, np.zeros(3), points=points) for _ in places])
    colors = np.broadcast_to(rng.uniform(0.05, 0.95, (len(places), 1, 3)),
                             shape.shape).copy()
    return (make_observation(places[:, None] + shape, colors),
            make_observation(goals[:, None] + shape, colors), (1, 2))


@pytest.mark.timeout(300)
def test_packed_table_parks_the_blocker_in_the_free_margin():
    """Only the strip along the table edge is free: the first move parks one of the
    swapping boxes there (inside the table, clear of every other box)."""
    current, target, pair = packed_table()
    params, model = shipped()
    config = PlanConfig.cpu(model=model)
    for seed in range(2):
        result = plan(params, current, target, jax.random.key(seed), config,
                      workspace=PACKED_TABLE)
        obj = int(result.object)
        assert obj in pair and not bool(result.outside_workspace)
        moved = np.asarray(current.points[obj]) + np.asarray(result.delta)
        assert moved[:, 1].min() > FREE_STRIP_Y
        assert moved[:, 0].min() >= PACKED_TABLE[0] - 1e-6
        assert moved[:, 0].max() <= PACKED_TABLE[1] + 1e-6
        assert moved[:, 1].max() <= PACKED_TABLE[3] + 1e-6
