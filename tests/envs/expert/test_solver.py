"""Tests of the model-based expert: optimal on cycles, collision-free, seeded."""

import numpy as np
import pytest

from envs.expert import solver as expert, plan_length
from envs.world.objects import sample_shape
from envs.world.problems import Problem, footprint_inside_table, generate_problem, objects_overlap


def line_problem(goal_of):
    """Equal boxes on a row 10 cm apart; object i's goal is the spot of goal_of[i]."""
    n = len(goal_of)
    shape = sample_shape(np.random.default_rng(0), "train", family="box")
    spots = np.stack([np.full(n, 0.35), np.linspace(-0.1, 0.1, n), np.full(n, 0.4)], 1)
    return Problem(table_half_extents=np.array([0.22, 0.3]), table_height=0.4,
                   shapes=(shape,) * n, start_pos=spots, goal_pos=spots[list(goal_of)],
                   yaw=np.array([0.0, 0.4, -0.9, 1.3][:n]), seed=3, split="train",
                   table_center=np.array([0.37, 0.0]))


def assert_never_in_collision(problem, result, clearance=0.0):
    for state in result.positions:
        for a in range(problem.num_objects):
            assert footprint_inside_table(problem.table_center, problem.table_half_extents,
                                          problem.shapes[a], state[a], problem.yaw[a])
            for b in range(a):
                assert not objects_overlap(problem.shapes[a], state[a], problem.yaw[a],
                                           problem.shapes[b], state[b], problem.yaw[b],
                                           clearance)


def check_consistent(problem, result):
    """Only the moved object changes; flags agree with the positions."""
    for t in range(result.num_steps):
        changed = np.any(result.positions[t + 1] != result.positions[t], axis=1)
        assert set(np.flatnonzero(changed)) <= {result.moved[t]}
        dist = np.linalg.norm(result.positions[t + 1, result.moved[t]]
                              - problem.goal_pos[result.moved[t]])
        assert result.goal_reached[t] == (dist <= 0.005)
        assert result.options[t, result.moved[t]]
    np.testing.assert_allclose(result.positions[-1][None] - result.positions[0][None],
                               np.sum([np.eye(problem.num_objects)[m][:, None] * d for m, d in
                                       zip(result.moved, result.deltas)], axis=0)[None])


def test_three_cycle_in_four_moves_without_collision():
    problem = line_problem([1, 2, 0])
    assert plan_length.optimal_plan_length(problem) == 4
    for seed in range(5):
        result = expert.solve(problem, expert.footprint_verifier(problem), seed=seed)
        assert result.success and result.num_steps == 4
        assert list(result.to_goal) == [False, True, True, True]
        assert list(result.goal_reached) == [False, True, True, True]
        # all goals blocked: any of the three can be parked; then one free goal at a time
        assert [int(o.sum()) for o in result.options] == [3, 1, 1, 1]
        assert_never_in_collision(problem, result, clearance=0.01 - 1e-9)
        check_consistent(problem, result)


def test_storage_candidates_are_feasible_and_prefer_free_space():
    problem = line_problem([1, 2, 0])
    # uniform spots: the brute force below redraws them
    config = expert.ExpertConfig(num_storage_samples=400, spot_layout="uniform")
    spots = expert.storage_candidates(problem, problem.start_pos, 1,
                                      np.random.default_rng(0), config)
    assert len(spots) > 20
    np.testing.assert_allclose(spots[:, 2], problem.table_height)
    on_goal = []
    for s in spots:
        assert 0.30 <= np.hypot(*s[:2]) <= 0.78
        assert footprint_inside_table(problem.table_center, problem.table_half_extents,
                                      problem.shapes[1], s, problem.yaw[1], config.edge_margin)
        for k in (0, 2):
            assert not objects_overlap(problem.shapes[1], s, problem.yaw[1], problem.shapes[k],
                                       problem.start_pos[k], problem.yaw[k],
                                       config.storage_clearance)
        on_goal.append(any(objects_overlap(problem.shapes[1], s, problem.yaw[1],
                                           problem.shapes[k], problem.goal_pos[k],
                                           problem.yaw[k], config.goal_clearance)
                           for k in (0, 2)))
    on_goal = np.array(on_goal)
    assert not np.any(on_goal[:-1] & ~on_goal[1:])  # spots clear of goals come first
    # Brute-force check that the vectorised table test dropped only infeasible spots.
    rng = np.random.default_rng(0)
    xy = problem.table_center + rng.uniform(-1, 1, (400, 2)) * problem.table_half_extents
    feasible = sum(
        0.30 <= np.hypot(x, y) <= 0.78 and footprint_inside_table(problem.table_center, problem.table_half_extents,
                               problem.shapes[1], [x, y, 0.4], problem.yaw[1],
                               config.edge_margin)
        and not any(objects_overlap(problem.shapes[1], [x, y, 0.4], problem.yaw[1],
                                    problem.shapes[k], problem.start_pos[k], problem.yaw[k],
                                    config.storage_clearance) for k in (0, 2))
        for x, y in xy)
    assert feasible == len(spots)


def test_generated_problems_never_beat_the_optimum():
    config = expert.ExpertConfig()
    optimal_hits = 0
    for seed in range(12):
        problem = generate_problem(seed, 5, "train")
        result = expert.solve(problem, expert.footprint_verifier(problem), config)
        check_consistent(problem, result)
        assert_never_in_collision(problem, result)
        assert result.num_steps <= 10
        optimum = plan_length.optimal_plan_length(problem)
        if result.success:
            assert result.num_steps >= optimum
            optimal_hits += result.num_steps == optimum
    assert optimal_hits >= 9


def test_paper_rule_is_seeded_and_can_waste_moves():
    problem = line_problem([1, 2, 0])
    config = expert.ExpertConfig(prefer_free_goals=False)
    runs = [expert.solve(problem, expert.footprint_verifier(problem), config, seed=s)
            for s in range(8)]
    again = expert.solve(problem, expert.footprint_verifier(problem), config, seed=5)
    np.testing.assert_array_equal(runs[5].positions, again.positions)
    assert all(r.num_steps >= 4 for r in runs)
    assert any(r.num_steps > 4 for r in runs)


def test_rejected_moves_are_not_executed():
    problem = line_problem([1, 0])
    reject_all = lambda current, batch, moved: (batch, np.zeros(len(batch), bool))  # noqa: E731
    result = expert.solve(problem, reject_all, expert.ExpertConfig(max_failed_attempts=3))
    # Each pending object is tried once in the unchanged state, then the expert gives up.
    assert result.num_steps == 0 and not result.success and result.failed_attempts == 2
    result = expert.solve(problem, reject_all, expert.ExpertConfig(max_failed_attempts=0))
    assert result.failed_attempts == 1
    np.testing.assert_array_equal(result.positions, problem.start_pos[None])


def test_bad_input():
    problem = line_problem([1, 0])
    with pytest.raises(ValueError, match="shape"):
        expert.solve(problem, expert.footprint_verifier(problem), positions=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="settle_batch"):
        expert.ExpertConfig(settle_batch=0)
    with pytest.raises(ValueError, match="storage_reach"):
        expert.ExpertConfig(storage_reach=(0.5, 0.4))


def test_goal_move_that_slides_away_is_not_counted():
    problem = line_problem([1, 2, 0])
    exact = expert.footprint_verifier(problem)

    def sliding(current, batch, moved):  # object 2 always ends 1 cm beside where it is put
        settled, valid = exact(current, batch, moved)
        settled = settled.copy()
        settled[moved == 2, 2, 0] += 0.01
        return settled, valid

    result = expert.solve(problem, sliding, seed=0)
    assert not result.success
    assert not np.any(result.to_goal & (result.moved == 2))  # never counted as placed
    assert np.all(result.goal_reached == result.to_goal)


# ---------------------------------------------------------------- with the physics settle
@pytest.mark.timeout(240)
def test_three_cycle_with_c_settle_never_interpenetrates():
    import mujoco

    from envs.physics import settle
    from envs.world.scene import build_scene, object_qpos

    problem = line_problem([1, 2, 0])
    scene = build_scene(problem)
    verify = expert.settle_verifier(scene, settle.SettleConfig(backend="c"))
    result = expert.solve(problem, verify, seed=1)
    assert result.success and result.num_steps == 4 and result.failed_attempts == 0
    np.testing.assert_allclose(result.positions[-1], problem.goal_pos, atol=0.005)
    assert_never_in_collision(problem, result)
    model = scene.mj_model
    data = mujoco.MjData(model)
    geoms = scene.obj_geom_ids
    for state in result.positions:
        data.qpos[:] = object_qpos(scene, state)
        mujoco.mj_forward(model, data)
        for a in range(3):
            for b in range(a):
                gap = mujoco.mj_geomDistance(model, data, geoms[a], geoms[b], 1.0, None)
                assert gap > 0.005  # exact 3-D distance between the convex meshes
