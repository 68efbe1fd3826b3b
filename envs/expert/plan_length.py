"""Optimal plan length of a rearrangement problem: n' + minimum feedback vertex set.

With pure-translation pick-and-place moves and free storage space on the table, the
fewest actions that solve a problem are (Han et al., "Complexity results and fast methods
for optimal tabletop rearrangement with overhand grasps", IJRR 2018):

    n' + MFVS(D)

where n' counts objects not at their goal and D is the dependency graph over those
objects: edge i -> j when object i's goal footprint overlaps object j's current
footprint (j must move before i can be placed). Every object moves at least once; each
cycle of D needs one object parked in storage first, which costs one extra move, and a
minimum set of such objects is a minimum feedback vertex set.

The MFVS is exact: the graph is split into strongly connected components (the MFVS of a
graph is the sum over its components), and each component with a cycle is solved by
checking every vertex subset at once for acyclicity of the remaining graph (vectorised
boolean transitive closure), keeping the smallest. Components of up to
`MAX_EXACT_COMPONENT` vertices are supported, far above the 12 objects NeRP plans for.
"""

from __future__ import annotations

import numpy as np

from envs.world.problems import Problem, objects_overlap

# Largest strongly connected component solved exactly (2**16 subsets of 16 x 16 bits).
MAX_EXACT_COMPONENT = 16
# Objects within this distance (m) of their goal count as placed (paper: 5 mm).
GOAL_TOLERANCE = 0.005


def _validate_adjacency(adj) -> np.ndarray:
    adj = np.asarray(adj)
    if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
        raise ValueError(f"adjacency must be a square [n, n] matrix, got shape {adj.shape}")
    if adj.dtype != bool:
        if not np.all(np.isin(adj, (0, 1))):
            raise ValueError("adjacency entries must be boolean (or 0/1)")
        adj = adj.astype(bool)
    return adj


def transitive_closure(adj) -> np.ndarray:
    """bool[..., n, n] reachability by paths of length >= 1 (batched over leading axes)."""
    reach = np.asarray(adj, dtype=bool)
    n = reach.shape[-1]
    steps = max(1, int(np.ceil(np.log2(max(n, 2)))))
    for _ in range(steps):  # path lengths double each round: log2(n) rounds
        two_hop = np.matmul(reach.astype(np.int32), reach.astype(np.int32)) > 0
        reach = reach | two_hop
    return reach


def strongly_connected_components(adj) -> list[np.ndarray]:
    """Vertex index arrays of the strongly connected components that contain a cycle."""
    adj = _validate_adjacency(adj)
    reach = transitive_closure(adj)
    on_cycle = np.diagonal(reach).copy()
    mutual = reach & reach.T
    components, seen = [], np.zeros(adj.shape[0], dtype=bool)
    for v in np.flatnonzero(on_cycle):
        if seen[v]:
            continue
        members = np.flatnonzero(mutual[v])
        seen[members] = True
        components.append(members)
    return components


def _component_mfvs(adj: np.ndarray) -> int:
    """Exact MFVS of one small graph by checking all 2**n vertex subsets at once."""
    n = adj.shape[0]
    subsets = np.arange(1 << n, dtype=np.int64)
    removed = ((subsets[:, None] >> np.arange(n)) & 1).astype(bool)  # [2**n, n]
    keep = ~removed
    sub_adj = adj[None] & keep[:, :, None] & keep[:, None, :]
    acyclic = ~np.any(np.diagonal(transitive_closure(sub_adj), axis1=1, axis2=2), axis=1)
    return int(np.min(removed.sum(axis=1)[acyclic]))


def min_feedback_vertex_set(adj) -> int:
    """Size of a minimum feedback vertex set of a directed graph (exact).

    Args:
      adj: bool[n, n], adj[i, j] True for an edge i -> j (self-loops allowed: such a
        vertex must be in every feedback set).
    Returns:
      the fewest vertices whose removal leaves the graph acyclic.
    """
    adj = _validate_adjacency(adj)
    total = 0
    for members in strongly_connected_components(adj):
        if len(members) > MAX_EXACT_COMPONENT:
            raise ValueError(
                f"a strongly connected component has {len(members)} vertices; exact MFVS "
                f"supports at most {MAX_EXACT_COMPONENT}")
        total += _component_mfvs(adj[np.ix_(members, members)])
    return total


def _positions(problem: Problem, positions) -> np.ndarray:
    n = problem.num_objects
    if positions is None:
        return np.asarray(problem.start_pos, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape != (n, 3):
        raise ValueError(f"positions must have shape ({n}, 3), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions contain NaN or inf")
    return positions


def objects_at_goal(problem: Problem, positions=None, tolerance: float = GOAL_TOLERANCE
                    ) -> np.ndarray:
    """bool[n]: object within `tolerance` (m, Euclidean) of its goal position."""
    positions = _positions(problem, positions)
    return np.linalg.norm(positions - problem.goal_pos, axis=-1) <= tolerance


def dependency_graph(problem: Problem, positions=None, margin: float = 0.0) -> np.ndarray:
    """bool[n, n] dependency graph: edge i -> j when i's goal overlaps j's placement.

    Args:
      problem: the rearrangement problem (shapes, yaws, goals).
      positions: f[n, 3] current bottom-centre positions (m); the start when None.
      margin: footprint clearance (m) passed to `objects_overlap`.
    Objects already at their goal have no edges (they never need to move), and there
    are no self-loops (an object may be placed over its own old footprint).
    """
    positions = _positions(problem, positions)
    n = problem.num_objects
    pending = ~objects_at_goal(problem, positions)
    adj = np.zeros((n, n), dtype=bool)
    for i in np.flatnonzero(pending):
        for j in np.flatnonzero(pending):
            if i != j:
                adj[i, j] = objects_overlap(
                    problem.shapes[i], problem.goal_pos[i], problem.yaw[i],
                    problem.shapes[j], positions[j], problem.yaw[j], margin=margin)
    return adj


def optimal_plan_length(problem: Problem, positions=None) -> int:
    """Fewest pick-and-place moves solving `problem` from `positions`: n' + MFVS."""
    positions = _positions(problem, positions)
    num_pending = int(np.sum(~objects_at_goal(problem, positions)))
    return num_pending + min_feedback_vertex_set(dependency_graph(problem, positions))
