"""Tests of the lookahead buffer choice, its footprint geometry, and the lockstep expert."""

import dataclasses

import numpy as np
import pytest

from envs.expert import buffers, plan_length, solver as expert
from envs.expert.geometry import FootprintGeometry
from envs.world.objects import ObjectShape, sample_shape
from envs.world.problems import Problem, generate_problem, objects_overlap
from tests.envs.expert.test_solver import assert_never_in_collision, check_consistent, line_problem


def box(half_x, half_y, name):
    """A box of the given xy half sizes (m), scaled from a training box."""
    template = sample_shape(np.random.default_rng(0), "train", family="box")
    half = template.vertices[:, :2].max(0)
    return ObjectShape(name, "box", template.vertices * np.r_[half_x / half[0],
                                                              half_y / half[1], 1.0],
                       template.faces, template.rgba)


def pocket_problem():
    """A full row of four slots on a narrow table: three large boxes and one small box in
    one 4-cycle (each goal is the next slot; the small box sits at one end of the last
    slot, the third box's goal). The only free room is a pocket beyond that slot; a
    large box fits there only over the third box's goal. Parked there, the third box
    itself or the small box blocks no goal still needed; the first or second box would
    close a new cycle with the third (and the table has no other room). n' + MFVS = 5."""
    big, small, x = box(0.04, 0.03, "big"), box(0.015, 0.015, "small"), 0.45
    slots = np.array([[x, y, 0.4] for y in (-0.12, -0.04, 0.04, 0.12)])
    start = np.stack([slots[0], slots[1], slots[2], [x, 0.105, 0.4]])
    goal = np.stack([slots[1], slots[2], slots[3], slots[0]])
    return Problem(table_half_extents=np.array([0.065, 0.1925]), table_height=0.4,
                   shapes=(big, big, big, small), start_pos=start, goal_pos=goal,
                   yaw=np.zeros(4), seed=-1, split="train", table_center=np.array([x, 0.0225]))


def test_geometry_matches_the_exact_footprint_test():
    problem = generate_problem(3, 6, "train")
    geometry = FootprintGeometry(problem)
    rng = np.random.default_rng(0)
    points = problem.table_center + rng.uniform(-1, 1, (150, 2)) * problem.table_half_extents
    for margin in (0.0, 0.01):
        for j in range(problem.num_objects):
            others = np.array([k for k in range(problem.num_objects) if k != j])
            got = geometry.conflicts(j, points, others, problem.start_pos[others], margin)
            want = [[objects_overlap(problem.shapes[j], [x, y, 0.4], problem.yaw[j],
                                     problem.shapes[k], problem.start_pos[k], problem.yaw[k],
                                     margin) for k in others] for x, y in points]
            np.testing.assert_array_equal(got, want)
    pending = np.ones(problem.num_objects, bool)
    np.testing.assert_array_equal(
        geometry.goal_blockers(problem.goal_pos, problem.start_pos, pending, 0.0),
        plan_length.dependency_graph(problem))


def test_pocket_needs_the_lookahead_and_greedy_fails_it():
    problem = pocket_problem()
    assert plan_length.optimal_plan_length(problem) == 5
    greedy = expert.ExpertConfig(buffer_choice="greedy")
    runs = {name: [expert.solve(problem, expert.footprint_verifier(problem), config, seed=s)
                   for s in range(8)]
            for name, config in (("greedy", greedy), ("lookahead", expert.ExpertConfig()))}
    for r in runs["lookahead"]:
        assert r.success and r.num_steps == 5
        assert r.moved[0] in (2, 3) and not r.to_goal[0]  # parked in the pocket
        assert r.positions[1, r.moved[0], 1] > 0.13
        assert_never_in_collision(problem, r)
        check_consistent(problem, r)
    worse = [not r.success or r.num_steps > 5 for r in runs["greedy"]]
    assert sum(worse) >= 4  # longer plans (with uniform spots some runs also fail)


def test_buffer_move_keeps_the_bound_where_space_is_free():
    problem = line_problem([1, 2, 0])
    config = expert.ExpertConfig()
    samples = buffers.sample_spots(problem, np.random.default_rng(0), 512)
    move = buffers.plan_buffer_move(problem, FootprintGeometry(problem), problem.start_pos,
                                    samples, np.random.default_rng(1), config, max_nodes=50)
    assert move.cost == 4 and move.options.tolist() == [True, True, True]
    assert move.expanded <= 3  # one state per buffer move on the path, then the goal
    first = move.spots[0]
    pending = np.ones(3, bool)
    geometry = FootprintGeometry(problem)
    assert not buffers.blocked_goals(problem, geometry, move.obj, first[None], pending,
                                     config).any()
    assert buffers.plan_buffer_move(problem, geometry, problem.start_pos, samples,
                                    np.random.default_rng(1), config,
                                    exclude={0, 1, 2}) is None


def _assert_same(a: expert.ExpertResult, b: expert.ExpertResult):
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name),
                                      err_msg=field.name)


def test_lockstep_equals_one_at_a_time_with_footprints():
    problem_list = [pocket_problem(), line_problem([1, 2, 0]), line_problem([1, 0])] + [
        generate_problem(s, 5, "train") for s in range(3)]
    seeds = [4, None, 7, None, 2, 9]
    config = expert.ExpertConfig()
    calls = []
    batch_verify = expert.footprint_batch_verifier(problem_list)

    def counting(indices, *request):
        calls.append(list(indices))
        return batch_verify(indices, *request)

    together = expert.solve_batch(problem_list, counting, config, seeds)
    for problem, seed, result in zip(problem_list, seeds, together):
        _assert_same(result, expert.solve(problem, expert.footprint_verifier(problem),
                                          config, seed=seed))
    assert len(calls[0]) == len(problem_list)  # the first round asks for every problem
    assert len(calls) < sum(len(c) for c in calls)  # rounds shared by several problems


@pytest.mark.timeout(240)
def test_lockstep_equals_one_at_a_time_with_the_c_settle():
    from envs.physics import settle
    from envs.world.scene import build_scene

    problem_list = [line_problem([1, 2, 0]), line_problem([1, 0])]
    scenes = [build_scene(p) for p in problem_list]
    # The reachability checks (a jitted IK, compiled once) are left out to keep this fast.
    settle_config = settle.SettleConfig(backend="c", check_reachability=False)
    together = expert.solve_batch(problem_list, expert.settle_batch_verifier(scenes,
                                                                           settle_config),
                                  seeds=[1, 2])
    for problem, scene, seed, result in zip(problem_list, scenes, [1, 2], together):
        assert result.success
        _assert_same(result, expert.solve(problem, expert.settle_verifier(scene, settle_config),
                                          seed=seed))


def test_bad_input():
    problem = line_problem([1, 0])
    with pytest.raises(ValueError, match="buffer_choice"):
        expert.ExpertConfig(buffer_choice="best")
    with pytest.raises(ValueError, match="search_nodes"):
        expert.ExpertConfig(search_nodes=0)
    with pytest.raises(ValueError, match="one seed"):
        expert.solve_batch([problem], expert.footprint_batch_verifier([problem]), seeds=[1, 2])


def test_lattice_spots_cover_the_table_without_gaps():
    problem = line_problem([1, 2, 0])
    count = 600
    spots = buffers.sample_spots(problem, np.random.default_rng(3), count, "lattice")
    assert 0.8 * count <= len(spots) <= count and spots.shape[1] == 3
    assert np.all(spots[:, 2] == problem.table_height)
    offset = np.abs(spots[:, :2] - problem.table_center)
    assert np.all(offset <= problem.table_half_extents)
    # Brute force: every point of the table lies within 3/4 of a cell diagonal of a spot;
    # uniform draws of the same count leave larger holes.
    step = np.sqrt(4 * np.prod(problem.table_half_extents) / count)
    cell = 2 * problem.table_half_extents / np.floor(2 * problem.table_half_extents / step)
    grid = np.random.default_rng(4).uniform(-1, 1, (4000, 2)) * problem.table_half_extents
    grid += problem.table_center

    def largest_hole(points):
        return np.linalg.norm(grid[:, None] - points[None, :, :2], axis=-1).min(1).max()

    assert largest_hole(spots) <= 0.75 * np.linalg.norm(cell) + 1e-9
    uniform = buffers.sample_spots(problem, np.random.default_rng(3), count)
    assert largest_hole(uniform) > largest_hole(spots)
    with pytest.raises(ValueError, match="spot layout"):
        buffers.sample_spots(problem, np.random.default_rng(3), count, "hexagons")
    with pytest.raises(ValueError, match="spot_layout"):
        expert.ExpertConfig(spot_layout="hexagons")
