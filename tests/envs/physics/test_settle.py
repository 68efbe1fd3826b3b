"""Settle checks on a small scene: C MuJoCo backend, MJX backend, and their agreement."""

import dataclasses

import numpy as np
import pytest

from envs.world import kinematics
from envs.physics import settle
from envs.sim.cache import CACHE
from envs.world.problems import generate_problem
from envs.world.scene import build_scene, object_qpos


@pytest.fixture(scope="module")
def scene():
    return build_scene(generate_problem(3, 2))


@pytest.fixture(scope="module")
def candidates(scene):
    """f64[5, 2, 3]: free spot, inside object 1, off the table, out of reach, unchanged."""
    p = scene.problem
    start = p.start_pos
    lo = p.table_center - p.table_half_extents
    hi = p.table_center + p.table_half_extents
    cands = np.repeat(start[None], 5, axis=0)
    # Free spot: the far corner region, clear of object 1.
    corners = [np.array([hi[0] - 0.07, y, p.table_height]) for y in (lo[1] + 0.07, hi[1] - 0.07)]
    cands[0, 0] = max(corners, key=lambda c: np.linalg.norm(c[:2] - start[1, :2]))
    cands[1, 0] = start[1] + np.array([0.005, 0.0, 0.0])
    cands[2, 0] = [p.table_center[0], hi[1] + 0.3, p.table_height]
    cands[3, 0] = [lo[0] + 0.04, p.table_center[1], p.table_height]  # on the table, 14 cm from base
    return cands


@pytest.fixture(scope="module")
def c_result(scene, candidates):
    return settle.settle_placements(scene, candidates, settle.SettleConfig(backend="c"))


# The settle program of a 2-object Panda scene is about 2 MB of HLO: compiling it took more
# than a quarter hour of CPU time on a 2-core CPU, beyond the mjx tier's budget, so these
# agreement tests run in the gpu tier (the mjx tier, envs.physics.test_world, checks the
# MJX runner against C on a small scene).
needs_gpu = pytest.mark.gpu  # MJX programs of Panda scenes: a quarter hour and more on a CPU


@pytest.fixture(scope="module")
def mjx_result(scene, candidates):
    config = settle.SettleConfig(backend="mjx", fast_compile=True)
    return settle.settle_placements(scene, candidates, config)


EXPECTED = [settle.OK, settle.INTERPENETRATION, settle.FELL_OFF_TABLE, settle.UNREACHABLE, settle.OK]


def test_candidate_spots_are_what_they_claim(scene, candidates):
    p = scene.problem
    base = np.array([0.0, 0.0, p.table_height])
    assert np.linalg.norm(candidates[0, 0, :2] - p.start_pos[1, :2]) > 0.12
    # The out-of-reach spot lies on the table but IK finds no top-down grasp there.
    spot = candidates[3, 0]
    assert np.all(np.abs(spot[:2] - p.table_center) < p.table_half_extents)
    assert not bool(kinematics.reachable_top_down(spot - base + [0, 0, p.shapes[0].height - 0.02]))


def test_c_backend_reasons(c_result):
    assert c_result.reason_names() == [settle.REASON_NAMES[r] for r in EXPECTED]
    np.testing.assert_array_equal(np.asarray(c_result.valid), np.array(EXPECTED) == settle.OK)
    np.testing.assert_array_equal(np.asarray(c_result.moved), [0, 0, 0, 0, -1])
    assert float(c_result.penetration[1]) > 0.01


def test_free_placement_settles_within_2mm(c_result, candidates):
    for b in (0, 4):
        err = np.linalg.norm(np.asarray(c_result.positions[b]) - candidates[b], axis=-1)
        assert err.max() < 2e-3, err


@needs_gpu
@pytest.mark.timeout(1800)
def test_mjx_backend_agrees_with_c(mjx_result, c_result, candidates):
    np.testing.assert_array_equal(np.asarray(mjx_result.reason), EXPECTED)
    for b in (0, 3, 4):  # candidates that stay on the table
        np.testing.assert_allclose(
            np.asarray(mjx_result.positions[b]), np.asarray(c_result.positions[b]), atol=2e-3
        )
        err = np.linalg.norm(np.asarray(mjx_result.positions[b]) - candidates[b], axis=-1)
        assert err.max() < 2e-3
    assert float(mjx_result.penetration[1]) > 0.01
    assert np.isfinite(np.asarray(mjx_result.positions)).all()


@pytest.fixture(scope="module")
def other_scene():
    """A second two-object problem: other meshes, the same layout."""
    return build_scene(generate_problem(5, 2))


def test_settle_scenes_matches_one_scene_at_a_time(scene, other_scene, candidates, c_result):
    config = settle.SettleConfig(backend="c")
    held = CACHE.size("canonical")
    start = other_scene.problem.start_pos
    other = np.repeat(start[None], 2, axis=0)
    other[1, 1] += [0.0, 0.0, 0.02]  # a short drop of object 1
    results = settle.settle_scenes([scene, other_scene], [candidates, other], config)
    alone = settle.settle_placements(other_scene, other, config)
    for got, ref in ((results[0], c_result), (results[1], alone)):
        np.testing.assert_array_equal(np.asarray(got.reason), np.asarray(ref.reason))
        np.testing.assert_allclose(np.asarray(got.positions), np.asarray(ref.positions))
    assert CACHE.size("canonical") == held  # the C backend builds no MJX model
    with pytest.raises(ValueError, match="S >= 1 scenes"):
        settle.settle_scenes([scene, other_scene], [candidates], config)


def test_settle_scenes_groups_object_counts(scene, candidates, c_result):
    """Scenes of several object counts are settled one World per count, in order."""
    config = settle.SettleConfig(backend="c", check_reachability=False)
    three = build_scene(generate_problem(0, 3))
    start = three.problem.start_pos
    results = settle.settle_scenes([three, scene], [start[None], candidates[:1]], config)
    alone = settle.settle_placements(three, start[None], config)
    np.testing.assert_allclose(np.asarray(results[0].positions), np.asarray(alone.positions))
    assert results[0].positions.shape == (1, 3, 3) and results[1].positions.shape == (1, 2, 3)
    assert results[1].reason_names() == [c_result.reason_names()[0]]


@needs_gpu
@pytest.mark.timeout(1800)
def test_mjx_settles_two_scenes_in_one_program(scene, other_scene, candidates, c_result):
    config = settle.SettleConfig(backend="mjx", fast_compile=True)
    start = other_scene.problem.start_pos
    results = settle.settle_scenes([scene, other_scene], [candidates, start[None]], config)
    np.testing.assert_array_equal(np.asarray(results[0].reason), EXPECTED)
    for b in (0, 3, 4):
        np.testing.assert_allclose(np.asarray(results[0].positions[b]),
                                   np.asarray(c_result.positions[b]), atol=2e-3)
    assert results[1].reason_names() == ["ok"]
    np.testing.assert_allclose(np.asarray(results[1].positions[0]), start, atol=2e-3)


@pytest.mark.timeout(120)
def test_still_moving_and_drop(scene):
    p = scene.problem
    dropped = p.start_pos.copy()
    dropped[0, 2] += 0.03
    short = settle.SettleConfig(backend="c", min_steps=0, check_every=10, max_steps=10,
                                check_reachability=False)
    result = settle.settle_placements(scene, dropped[None], short)
    assert result.reason_names() == ["still_moving"] and int(result.steps) == 10
    full = settle.settle_placements(scene, dropped[None], settle.SettleConfig(backend="c"))
    # A 3 cm drop lands upright where it was let go.
    assert full.reason_names() == ["ok"]
    np.testing.assert_allclose(np.asarray(full.positions[0, 0, 2]), p.table_height, atol=3e-3)


def test_unreachable_start_flags_every_move(scene, candidates):
    p = scene.problem
    current = p.start_pos.copy()
    current[0] = candidates[3, 0]  # object 0 currently sits out of reach
    moved_to = current.copy()
    moved_to[0] = candidates[0, 0]
    config = settle.SettleConfig(backend="c")
    result = settle.settle_placements(scene, moved_to[None], config, current_positions=current)
    assert result.reason_names() == ["unreachable"]
    unchecked = dataclasses.replace(config, check_reachability=False)
    result = settle.settle_placements(scene, moved_to[None], unchecked, current_positions=current)
    assert result.reason_names() == ["ok"]


def test_candidate_qpos_matches_object_qpos(scene, candidates):
    # settle translates free joints by the displacement; object_qpos is the reference.
    ref = object_qpos(scene, candidates[0])
    base = object_qpos(scene, scene.problem.start_pos)
    idx = scene.obj_qpos_adr[:, None] + np.arange(3)
    moved = base.copy()
    moved[idx] += candidates[0] - scene.problem.start_pos
    np.testing.assert_allclose(moved, ref, atol=1e-12)


def test_rejects_bad_input(scene, candidates):
    with pytest.raises(ValueError, match="shape"):
        settle.settle_placements(scene, candidates[:, :1])
    bad = candidates.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        settle.settle_placements(scene, bad)
    with pytest.raises(ValueError, match="backend"):
        settle.settle_placements(scene, candidates, settle.SettleConfig(backend="gpu"))
    two_moved = candidates[:1].copy()
    two_moved[0, 1] += 0.05
    with pytest.raises(ValueError, match="moved="):
        settle.settle_placements(scene, two_moved)
    with pytest.raises(ValueError, match="moved"):
        settle.settle_placements(scene, candidates, moved=np.array([0, 0, 0, 0, 5]))
    with pytest.raises(ValueError, match="rest_lin_vel"):
        settle.settle_placements(scene, candidates, settle.SettleConfig(rest_lin_vel=0.0))


def test_an_object_that_tips_over_is_flagged():
    """A 3 x 6 x 8 cm block leaning 4 cm over (its centre of mass 5 mm outside its
    base), released upright on the table, falls onto its slanted side (63 degrees): the
    settle says tipped_over; a scene of standing boxes is ok."""
    from envs.world import objects

    base = np.array([[-0.015, -0.03], [0.015, -0.03], [0.015, 0.03], [-0.015, 0.03]])
    points = np.vstack([np.c_[base, np.zeros(4)], np.c_[base + [0.04, 0.0], np.full(4, 0.08)]])
    hull = objects.hull_shape(points, "leaning_block", "mesh", (1.0, 0.0, 0.0, 1.0))
    assert objects.standing_margin(hull) == pytest.approx(-0.005, abs=1e-6)
    box = objects.sample_shape(np.random.default_rng(0), "test", "box")
    scene = build_scene(generate_problem(5, 2, "test", shapes=[hull, box],
                                         require_standing=False))
    start = scene.problem.start_pos
    config = settle.SettleConfig(backend="c")
    out = settle.settle_placements(scene, start[None], config, moved=np.array([-1]),
                                   current_positions=start)
    assert out.reason_names() == ["tipped_over"]
    lenient = dataclasses.replace(config, max_tilt_deg=180.0)
    out = settle.settle_placements(scene, start[None], lenient, moved=np.array([-1]),
                                   current_positions=start)
    assert out.reason_names() != ["tipped_over"]
    standing = build_scene(generate_problem(5, 2, "test", shapes=[box, box]))
    out = settle.settle_placements(standing, standing.problem.start_pos[None], config,
                                   moved=np.array([-1]),
                                   current_positions=standing.problem.start_pos)
    assert out.reason_names() == ["ok"]
    with pytest.raises(ValueError, match="max_tilt_deg"):
        settle.settle_placements(scene, start[None], dataclasses.replace(config, max_tilt_deg=0))


@pytest.mark.gpu
@pytest.mark.timeout(1800)
def test_mjx_and_c_verdicts_agree_at_full_size():
    """8 objects, 1024 random one-object moves (eval.bench.bench_settle's), 200 steps: the same
    valid/invalid decision and reason on both backends, but for rare borderline
    candidates (float32 MJX against float64 C, near a threshold)."""
    from eval.bench.bench_settle import random_candidates

    scene = build_scene(generate_problem(0, 8))
    cands = random_candidates(scene.problem, 1024, np.random.default_rng(0))
    results = {}
    for backend in ("mjx", "c"):
        config = settle.SettleConfig(backend=backend, max_steps=200, threads=16)
        results[backend] = settle.settle_placements(scene, cands, config)
    mjx_reason, c_reason = (np.asarray(results[b].reason) for b in ("mjx", "c"))
    assert np.mean(mjx_reason == c_reason) >= 0.99, (mjx_reason != c_reason).sum()
    assert np.mean(np.asarray(results["mjx"].valid) == np.asarray(results["c"].valid)) >= 0.99


@needs_gpu
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("max_geom_pairs", [-1, 2])
def test_merged_mesh_pairs_agree_with_c(scene, candidates, c_result, max_geom_pairs):
    """MJX with one collision call per geom-type pair (envs.sim.mesh_merge), with and
    without MJX's pair culling, gives C's verdicts and positions."""
    config = settle.SettleConfig(backend="mjx", fast_compile=True, merge_mesh_pairs=True,
                                 max_geom_pairs=max_geom_pairs)
    result = settle.settle_placements(scene, candidates, config)
    np.testing.assert_array_equal(np.asarray(result.reason), EXPECTED)
    for b in (0, 3, 4):
        np.testing.assert_allclose(np.asarray(result.positions[b]),
                                   np.asarray(c_result.positions[b]), atol=2e-3)
    assert float(result.penetration[1]) > 0.01
