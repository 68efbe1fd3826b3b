"""Tests of the exact minimum feedback vertex set and the optimal plan length."""

import itertools

import numpy as np
import pytest

from envs import plan_length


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
