"""Tests of the exact minimum feedback vertex set and the optimal plan length."""

import itertools

import numpy as np
import pytest

from envs.expert import plan_length


def edges_to_adj(n, edges):
    adj = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        adj[i, j] = True
    return adj


def has_cycle_dfs(adj, alive):
    """Reference cycle test: depth-first search with colours over the alive vertices."""
    n = adj.shape[0]
    colour = [0] * n  # 0 new, 1 on stack, 2 done

    def visit(v):
        colour[v] = 1
        for w in range(n):
            if adj[v, w] and alive[w]:
                if colour[w] == 1 or (colour[w] == 0 and visit(w)):
                    return True
        colour[v] = 2
        return False

    return any(alive[v] and colour[v] == 0 and visit(v) for v in range(n))


def brute_force_mfvs(adj):
    n = adj.shape[0]
    for k in range(n + 1):
        for removed in itertools.combinations(range(n), k):
            alive = np.ones(n, dtype=bool)
            alive[list(removed)] = False
            if not has_cycle_dfs(adj, alive):
                return k
    raise AssertionError("unreachable")


def test_two_two_cycles():
    adj = edges_to_adj(4, [(0, 1), (1, 0), (2, 3), (3, 2)])
    assert plan_length.min_feedback_vertex_set(adj) == 2


def test_three_cycle_with_chord():
    adj = edges_to_adj(3, [(0, 1), (1, 2), (2, 0), (0, 2)])
    assert plan_length.min_feedback_vertex_set(adj) == 1


def test_dag_and_empty():
    dag = edges_to_adj(5, [(0, 1), (0, 2), (1, 3), (2, 3), (3, 4), (0, 4)])
    assert plan_length.min_feedback_vertex_set(dag) == 0
    assert plan_length.min_feedback_vertex_set(np.zeros((0, 0), bool)) == 0


def test_self_loop_and_complete_graph():
    assert plan_length.min_feedback_vertex_set(edges_to_adj(3, [(1, 1)])) == 1
    complete = ~np.eye(5, dtype=bool)
    assert plan_length.min_feedback_vertex_set(complete) == 4


def test_components_add_up():
    # A 3-cycle, a separate 2-cycle and a bridge between them (bridges form no cycle).
    adj = edges_to_adj(6, [(0, 1), (1, 2), (2, 0), (3, 4), (4, 3), (2, 3), (5, 0)])
    comps = plan_length.strongly_connected_components(adj)
    assert sorted(map(list, comps)) == [[0, 1, 2], [3, 4]]
    assert plan_length.min_feedback_vertex_set(adj) == 2


@pytest.mark.parametrize("seed", range(4))
def test_matches_brute_force_on_random_graphs(seed):
    rng = np.random.default_rng(seed)
    for _ in range(25):
        n = int(rng.integers(1, 9))
        adj = rng.random((n, n)) < rng.uniform(0.1, 0.6)
        np.fill_diagonal(adj, rng.random(n) < 0.05)
        assert plan_length.min_feedback_vertex_set(adj) == brute_force_mfvs(adj)


def test_twelve_vertices_is_fast_and_exact():
    # Four disjoint 3-cycles: MFVS 4, spread over one 12-vertex graph with extra DAG edges.
    edges = [(3 * c + k, 3 * c + (k + 1) % 3) for c in range(4) for k in range(3)]
    edges += [(0, 3), (3, 6), (6, 9)]
    assert plan_length.min_feedback_vertex_set(edges_to_adj(12, edges)) == 4
    # One strongly connected 12-vertex component: a 12-cycle with chords.
    rng = np.random.default_rng(7)
    adj = edges_to_adj(12, [(k, (k + 1) % 12) for k in range(12)])
    adj |= rng.random((12, 12)) < 0.12
    np.fill_diagonal(adj, False)
    assert plan_length.min_feedback_vertex_set(adj) == brute_force_mfvs(adj)


def test_transitive_closure_matches_reference():
    rng = np.random.default_rng(3)
    adj = rng.random((7, 7)) < 0.25
    reach = plan_length.transitive_closure(adj)
    ref = adj.copy()
    for k in range(7):  # Floyd-Warshall
        ref |= ref[:, [k]] & ref[[k], :]
    np.testing.assert_array_equal(reach, ref)


def test_rejects_bad_adjacency():
    with pytest.raises(ValueError, match="square"):
        plan_length.min_feedback_vertex_set(np.zeros((2, 3), bool))
    with pytest.raises(ValueError, match="boolean"):
        plan_length.min_feedback_vertex_set(np.full((2, 2), 0.5))
    with pytest.raises(ValueError, match="component"):
        plan_length.min_feedback_vertex_set(~np.eye(17, dtype=bool))


# ---------------------------------------------------------------- problems on a table
from envs.world.objects import sample_shape  # noqa: E402
from envs.world.problems import Problem, generate_problem  # noqa: E402


def line_problem(goal_of, n=None):
    """n equal objects on a row 10 cm apart; object i's goal is the spot of goal_of[i]."""
    n = len(goal_of)
    shape = sample_shape(np.random.default_rng(0), "train", family="box")
    spots = np.stack([np.full(n, 0.35), np.linspace(-0.15, 0.15, n), np.full(n, 0.4)], 1)
    return Problem(table_half_extents=np.array([0.25, 0.4]), table_height=0.4,
                   shapes=(shape,) * n, start_pos=spots, goal_pos=spots[list(goal_of)],
                   yaw=np.zeros(n), seed=-1, split="train",
                   table_center=np.array([0.35, 0.0]))


def test_dependency_graph_of_hand_made_problems():
    cycle = line_problem([1, 2, 0])  # object 0 goes where 1 stands, ...
    np.testing.assert_array_equal(plan_length.dependency_graph(cycle),
                                  edges_to_adj(3, [(0, 1), (1, 2), (2, 0)]))
    assert plan_length.optimal_plan_length(cycle) == 4
    swaps = line_problem([1, 0, 3, 2])
    assert plan_length.optimal_plan_length(swaps) == 6
    mixed = line_problem([0, 2, 1, 3])  # objects 0 and 3 already placed
    assert plan_length.optimal_plan_length(mixed) == 3
    # From the goal nothing is left. With object 2 parked in storage its old spot (goal
    # of object 1) is free, so only 0 -> 1 and 2 -> 0 remain: a chain, 3 moves.
    assert plan_length.optimal_plan_length(cycle, cycle.goal_pos) == 0
    parked = cycle.start_pos.copy()
    parked[2] = [0.55, 0.3, 0.4]
    np.testing.assert_array_equal(plan_length.dependency_graph(cycle, parked),
                                  edges_to_adj(3, [(0, 1), (2, 0)]))
    assert plan_length.optimal_plan_length(cycle, parked) == 3


def test_generated_problem_contains_its_derangement():
    for seed in range(3):
        problem = generate_problem(seed, 5, "test")
        adj = plan_length.dependency_graph(problem)
        # goal i is start of sigma(i): i's goal overlaps sigma(i)'s start.
        sigma = [int(np.argmin(np.linalg.norm(problem.start_pos - g, axis=1)))
                 for g in problem.goal_pos]
        assert all(adj[i, sigma[i]] for i in range(5))
        assert not np.any(np.diagonal(adj))
        cycles, seen = 0, set()
        for i in range(5):
            if i not in seen:
                cycles += 1
                while i not in seen:
                    seen.add(i)
                    i = sigma[i]
        assert plan_length.min_feedback_vertex_set(adj) >= cycles
        assert plan_length.optimal_plan_length(problem) >= 5 + cycles


def test_rejects_bad_positions():
    problem = line_problem([1, 0])
    with pytest.raises(ValueError, match="shape"):
        plan_length.optimal_plan_length(problem, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        plan_length.dependency_graph(problem, np.full((2, 3), np.nan))
