"""Problem suites: valid, reproducible, the paper's problems unchanged, dense coverage and
blocked goals, close swaps in the small suite; the packing's geometry against exact
polygon tests and an integrated area."""

import numpy as np
import pytest
from scipy import integrate
from scipy.spatial import ConvexHull

from envs.world import extract_objects, packing, suites
from envs.world.objects import STAND_MARGIN, sample_shape, standing_margin
from envs.world.problems import (footprint_inside_table, generate_problem, objects_overlap,
                                 placed_footprint, polygon_distance)
from tests.cli_checks import assert_one_line_error

COUNT = 6  # problems per suite in these tests


@pytest.fixture(scope="module")
def suite_problems():
    return {name: suites.make_problems(name, 0, COUNT) for name in suites.SUITES}


def _assert_valid(problem, config):
    """Every placement inside the table, reachable, resting, clear of the others."""
    n = problem.num_objects
    for pos in (problem.start_pos, problem.goal_pos):
        np.testing.assert_allclose(pos[:, 2], config.table_height)
        for i, s in enumerate(problem.shapes):
            assert footprint_inside_table(problem.table_center, problem.table_half_extents,
                                          s, pos[i], problem.yaw[i], config.edge_margin)
            assert np.linalg.norm(pos[i, :2]) >= config.min_reach
            corners = problem.table_center + np.array([[1, 1], [1, -1]]) \
                * problem.table_half_extents
            assert np.linalg.norm(corners, axis=1).max() <= config.max_reach + 1e-9
            for j in range(i):
                assert not objects_overlap(s, pos[i], problem.yaw[i], problem.shapes[j],
                                           pos[j], problem.yaw[j], config.clearance)
    assert all(standing_margin(s) >= STAND_MARGIN for s in problem.shapes)
    assert not np.allclose(problem.start_pos, problem.goal_pos)
    assert len(problem.shapes) == n


def test_every_suite_is_valid(suite_problems):
    for name, plist in suite_problems.items():
        spec = suites.SUITES[name]
        lo, hi = spec.object_range
        assert [p.num_objects for p in plist] == [spec.objects_of(i) for i in range(COUNT)]
        assert all(lo <= p.num_objects <= hi for p in plist)
        for p in plist:
            _assert_valid(p, spec.config)


def test_suites_are_deterministic_and_distinct(suite_problems):
    for name, plist in suite_problems.items():
        again = suites.make_problems(name, 0, 2, first=1)
        for a, b in zip(plist[1:3], again):
            for field in ("start_pos", "goal_pos", "yaw", "table_center", "table_half_extents"):
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        other_seed = suites.make_problems(name, 1, 1, first=1)[0]
        assert not np.allclose(other_seed.start_pos[:2], plist[1].start_pos[:2])
    n = 3
    starts = {name: suites.SUITES[name].generate(123, max(n, spec.object_range[0]))
              .start_pos[0] for name, spec in suites.SUITES.items()}
    assert len({tuple(np.round(v, 9)) for v in starts.values()}) == len(starts)


def test_paper_suite_is_todays_problems():
    new = suites.make_problems("paper", 2, 3, 5, first=4, split="train")
    old_form = suites.make_problems(2, 3, 5, first=4, split="train")
    for k, (a, b) in enumerate(zip(new, old_form)):
        ref = generate_problem(suites.problem_seed(2, 4 + k), 5, "train")
        for p in (a, b):
            np.testing.assert_array_equal(p.start_pos, ref.start_pos)
            np.testing.assert_array_equal(p.goal_pos, ref.goal_pos)
            assert [s.name for s in p.shapes] == [s.name for s in ref.shapes]


def test_bad_suite_arguments_are_named():
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        suites.make_problems("nope", 0, 1)
    with pytest.raises(ValueError, match="suite 'small' has 2..3 objects"):
        suites.make_problems("small", 0, 1, num_objects=5)
    with pytest.raises(ValueError, match="suite 'crowd' has 10..16"):
        suites.SUITES["crowd"].generate(0, 4)
    with pytest.raises(ValueError, match="count"):
        suites.make_problems("dense", 0, -1)


def test_dense_coverage_in_band_and_every_goal_blocked(suite_problems):
    spec = suites.SUITES["dense"]
    lo, hi = spec.coverage_band
    for p in suite_problems["dense"] + suites.make_problems("dense", 3, 4, num_objects=8):
        # reference coverage: hull areas over the shrunk table, which lies wholly beyond
        # min_reach by construction
        usable = np.prod(2 * (p.table_half_extents - spec.config.edge_margin))
        near = p.table_center[0] - p.table_half_extents[0] + spec.config.edge_margin
        assert near >= spec.config.min_reach - 1e-9
        area = sum(ConvexHull(s.footprint()).volume for s in p.shapes)
        assert lo <= area / usable <= hi
        assert packing.footprint_coverage(p, spec.config) == pytest.approx(area / usable,
                                                                           rel=1e-3)
        for i, s in enumerate(p.shapes):
            assert any(objects_overlap(s, p.goal_pos[i], p.yaw[i], p.shapes[j],
                                       p.start_pos[j], p.yaw[j])
                       for j in range(p.num_objects) if j != i), f"goal {i} is free"
            assert np.linalg.norm(p.goal_pos[i] - p.start_pos[i]) >= spec.min_shift


def test_paper_problems_are_sparse_and_dense_are_not():
    paper = suites.describe(4, names=("paper",))[0]
    dense = suites.describe(4, names=("dense",))[0]
    assert paper["coverage_max"] < 0.2 < 0.25 <= dense["coverage_min"]
    assert "| dense | 1 | 5-10 | 4 |" in suites.format_description([dense])


def test_small_suite_has_close_swaps():
    spec = suites.SUITES["small"]
    plist = suites.make_problems("small", 0, 16)
    close = 0
    for p in plist:
        a = placed_footprint(p.shapes[0], p.start_pos[0], p.yaw[0])
        b = placed_footprint(p.shapes[1], p.start_pos[1], p.yaw[1])
        swapped = np.allclose(p.goal_pos[0], p.start_pos[1]) \
            and np.allclose(p.goal_pos[1], p.start_pos[0])
        gap = polygon_distance(a, b)
        if swapped and gap <= spec.config.clearance + spec.close_gap + 1e-6:
            close += 1
            assert gap >= spec.config.clearance - 1e-6
    assert 3 <= close <= 13  # about half of 16


def test_separated_against_exact_polygon_distance():
    rng = np.random.default_rng(5)
    for _ in range(20):
        sa, sb = sample_shape(rng, "test"), sample_shape(rng, "train")
        ya, yb = rng.uniform(-np.pi, np.pi, 2)
        pa, pb = placed_footprint(sa, np.zeros(3), ya), placed_footprint(sb, np.zeros(3), yb)
        offsets = rng.uniform(-0.1, 0.1, (200, 2))
        dist = np.array([polygon_distance(pa + o, pb) for o in offsets])
        np.testing.assert_array_equal(packing.separated(pa, offsets, pb, 0.0) | (dist > 0),
                                      dist > 0)  # overlapping (dist 0) is never separated
        apart = packing.separated(pa, offsets, pb, 0.01)
        assert np.all(dist[apart] >= 0.01 - 1e-12)  # conservative clearance
        assert np.all(apart[dist > 0.02])  # and not far off
        deep = ~packing.separated(pa, offsets, pb, -0.005)
        assert np.all(dist[deep] == 0.0)


def test_usable_area_against_integration():
    config = suites.SUITES["paper"].config
    center, half = np.array([0.35, 0.0]), np.array([0.25, 0.3])
    lo = center - half + config.edge_margin
    hi = center + half - config.edge_margin
    r = config.min_reach

    def width_outside(x):  # y-extent of the shrunk table at x outside the disc
        inner = np.sqrt(max(r * r - x * x, 0.0))
        return (hi[1] - lo[1]) - 2 * min(inner, hi[1])

    reference = integrate.quad(width_outside, lo[0], hi[0], points=[r], limit=200)[0]
    assert packing.usable_area(center, half, config) == pytest.approx(reference, rel=2e-3)


@pytest.mark.parametrize("main, argv, flag", [
    (suites.main, ["--count", "0"], "--count"),
    (suites.main, ["--seed", "-1"], "--seed"),
    (extract_objects.main, [], "--robosuite"),
    (extract_objects.main, ["--robosuite", "/no/such.whl", "--metaworld", "."], "--robosuite"),
])
def test_a_bad_flag_is_one_line_naming_it_and_status_2(main, argv, flag, capsys):
    """The world's entry points refuse a bad value before any work: one line, exit 2."""
    assert_one_line_error(main, argv, capsys, flag)
