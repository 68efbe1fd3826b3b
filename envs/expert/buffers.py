"""Buffer choice with lookahead: which object the expert parks, and where.

When every pending goal is occupied, some object must go to a buffer (a storage spot).
Which object, and which spot, decides how many moves follow: a buffer that lands on the
goal of an object still to be placed before the parked one leaves again closes a new
cycle of the dependency graph and costs an extra move, or, on a full table, leaves no
way forward at all. This module searches over those choices, as the classical buffer
planners do (TRLB, Gao et al. 2022), on the footprint model of the problem (exact convex
footprints, `envs.expert.geometry`):

- a search state is an arrangement; its successors park one object that occupies a
  pending goal at a candidate spot (laid out once per problem on a lattice over the table,
  filtered as `storage_candidates` filters them), after which every object whose goal
  is free is placed there (greedily, which never costs moves: goals are disjoint);
- candidate spots of one object are grouped by the set of pending goals they block
  (`goal_clearance`); only groups whose set is minimal are expanded (blocking fewer
  goals is never worse for the dependency graph), one representative spot each;
- A* orders states by f = moves so far + n' + MFVS of the state's dependency graph
  (`envs.expert.plan_length`, an admissible bound), ties broken at random (seeded);
- after `max_nodes` expansions the frontier's best state stands in for a solution.

The first move of the best plan is the decision; the solver verifies its spots (then the
object's other spots, fewest blocked goals first) with the physics and replans after each
executed move. On sparse tables a spot that blocks nothing exists, the first path the
search follows keeps the bound, and it expands one state per buffer move: the expert stays
at n' + MFVS.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import time

import numpy as np

from envs.expert.geometry import FootprintGeometry
from envs.expert.plan_length import min_feedback_vertex_set
from envs.world.problems import Problem, placed_footprint


SLACK_RANGE = 0.05  # slack (m) beyond which a spot's exact gaps are not needed


@dataclasses.dataclass(frozen=True)
class BufferMove:
    """A parking decision.

    Attributes:
      obj: the object to park.
      spots: f64[K,3] its candidate spots, best first (the planned one's group first).
      options: bool[n] objects whose parking could lead to a plan as short (by the bound).
      cost: moves of the best plan found (or its bound when the search was cut short).
      expanded: search states expanded.
    """

    obj: int
    spots: np.ndarray
    options: np.ndarray
    cost: int
    expanded: int


SPOT_LAYOUTS = ("lattice", "uniform")


def sample_spots(problem: Problem, rng: np.random.Generator, count: int,
                 layout: str = "uniform") -> np.ndarray:
    """f64[K,3] candidate spots on the table top (z = table height), in random order.

    layout "uniform": K = count spots drawn uniformly. "lattice": the points of a square
    lattice over the table (about `count` of them, K <= count, at a random offset), so
    that no point of the table is farther than 3/4 of a cell diagonal from a spot: a
    uniform draw of as many leaves about 1/e of the cells empty.
    """
    half, center = problem.table_half_extents, problem.table_center
    if layout == "uniform":
        xy = center + rng.uniform(-1.0, 1.0, (count, 2)) * half
    elif layout == "lattice":
        step = np.sqrt(4.0 * half[0] * half[1] / count)
        cells = np.maximum(np.floor(2.0 * half / step).astype(int), 1)
        offset = rng.uniform(0.25, 0.75, 2)  # in cells: no edge strip wider than 3/4 cell
        axes = [(np.arange(c) + offset[d]) * (2.0 * half[d] / c) - half[d]
                for d, c in enumerate(cells)]
        xy = center + np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
        xy = xy[rng.permutation(len(xy))]
    else:
        raise ValueError(f"unknown spot layout {layout!r}; choose from {SPOT_LAYOUTS}")
    return np.concatenate([xy, np.full((len(xy), 1), problem.table_height)], axis=1)


def feasible_spots(problem: Problem, geometry: FootprintGeometry, positions: np.ndarray,
                   j: int, spots: np.ndarray, config) -> tuple[np.ndarray, np.ndarray]:
    """The spots (kept in order) where object j may be stored, and their slack.

    Feasible: its footprint inside the table shrunk by `config.edge_margin`, its centre
    within `config.storage_reach` of the Panda base, and at least
    `config.storage_clearance` from every other object at `positions`.
    Returns (spots f64[K',3], slack f64[K']: how much farther (m) the footprint is from
    the nearest object or table limit than it must be; small slack = tightly packed).
    """
    outline = placed_footprint(problem.shapes[j], np.zeros(3), problem.yaw[j])  # [V,2]
    limit = problem.table_half_extents - config.edge_margin
    xy = spots[:, :2]
    edge = (limit - np.abs(xy[:, None, :] + outline[None] - problem.table_center)).min((1, 2))
    reach = np.linalg.norm(xy, axis=1)
    lo, hi = config.storage_reach
    keep = (edge >= 0.0) & (reach >= lo) & (reach <= hi)
    spots, slack = spots[keep], edge[keep]
    others = np.array([k for k in range(problem.num_objects) if k != j], int)
    if not len(spots) or not len(others):
        return spots, slack
    # Bounding circles give a lower bound of every gap; the exact gap is computed only
    # where that bound is within SLACK_RANGE of the clearance.
    radius = np.array([s.footprint_radius for s in problem.shapes])
    gaps = (np.linalg.norm(spots[:, None, :2] - positions[others][None, :, :2], axis=-1)
            - radius[j] - radius[others][None])
    rows, cols = np.nonzero(gaps < config.storage_clearance + SLACK_RANGE)
    gaps[rows, cols] = geometry.gaps_of_pairs(np.full(len(rows), j), spots[rows],
                                              others[cols], positions[others][cols])
    clear = gaps.min(axis=1) >= config.storage_clearance
    slack = np.minimum(slack, gaps.min(axis=1) - config.storage_clearance)
    return spots[clear], slack[clear]


def blocked_goals(problem: Problem, geometry: FootprintGeometry, j: int, spots: np.ndarray,
                  pending: np.ndarray, config) -> np.ndarray:
    """bool[K,n]: object j at each spot comes within `goal_clearance` of pending object
    k's goal (k != j)."""
    n = problem.num_objects
    blocked = np.zeros((len(spots), n), bool)
    goals = np.flatnonzero(pending & (np.arange(n) != j))
    if len(spots) and len(goals):
        blocked[:, goals] = geometry.conflicts(j, spots, goals, problem.goal_pos[goals],
                                               config.goal_clearance)
    return blocked


def _pending(problem: Problem, positions: np.ndarray, config) -> np.ndarray:
    return np.linalg.norm(positions - problem.goal_pos, axis=-1) > config.goal_tolerance


def place_free_goals(problem: Problem, geometry: FootprintGeometry, positions: np.ndarray,
                     config) -> tuple[np.ndarray, int, np.ndarray]:
    """Moves every pending object whose goal is free there, until none is left.

    Returns (positions f64[n,3], objects placed, dependency graph bool[n,n] of the result).
    """
    positions, placed = positions.copy(), 0
    while True:
        pending = _pending(problem, positions, config)
        adj = geometry.goal_blockers(problem.goal_pos, positions, pending,
                                     config.goal_clearance)
        free = np.flatnonzero(pending & ~adj.any(axis=1))
        if not len(free):
            return positions, placed, adj
        positions[free] = problem.goal_pos[free]  # goals are disjoint: all at once
        placed += len(free)


def _bound(problem: Problem, positions: np.ndarray, adj: np.ndarray, config) -> int:
    """n' + MFVS of the dependency graph `adj`."""
    return int(_pending(problem, positions, config).sum()) + min_feedback_vertex_set(adj)


@dataclasses.dataclass
class _Child:
    positions: np.ndarray
    adj: np.ndarray
    g: int
    h: int
    first: tuple[int, int]  # (parked object, spot index) of the plan's first move


def _minimal_groups(blocked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Groups of equal rows of blocked[K,n]: (group of each spot int[K], minimal bool[G]),
    groups numbered in order of their first spot; minimal: no other group's set is a
    strict subset of its set."""
    _, first, inverse = np.unique(blocked, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # renumber groups by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    group = rank[inverse.reshape(-1)]
    sets = blocked[first[order]]  # [G,n]
    subset = np.all(sets[None, :, :] <= sets[:, None, :], axis=-1)  # [a,b]: b's set within a's
    strict = subset & ~np.eye(len(sets), dtype=bool)
    return group, ~strict.any(axis=1)


def _successors(problem, geometry, positions, adj, g, samples, config, exclude, first=None):
    """The children of one state and, per parked object, (spots, spot groups, group f)."""
    pending = _pending(problem, positions, config)
    children, per_object = [], {}
    for j in np.flatnonzero(adj.any(axis=0)):  # objects that occupy a pending goal
        if int(j) in exclude:
            continue
        spots, slack = feasible_spots(problem, geometry, positions, int(j), samples, config)
        if not len(spots):
            continue
        blocked = blocked_goals(problem, geometry, int(j), spots, pending, config)
        group, minimal = _minimal_groups(blocked)
        group_f = np.full(len(minimal), np.iinfo(np.int64).max)
        for c in np.flatnonzero(minimal):
            members = np.flatnonzero(group == c)
            picks = members[np.argsort(slack[members], kind="stable")]  # tightest first
            for spot in picks[:config.spots_per_group]:
                moved = positions.copy()
                moved[j] = spots[spot]
                moved, placed, child_adj = place_free_goals(problem, geometry, moved, config)
                child = _Child(moved, child_adj, g + 1 + placed,
                               _bound(problem, moved, child_adj, config),
                               (int(j), int(spot)) if first is None else first)
                group_f[c] = min(group_f[c], child.g + child.h)
                children.append(child)
        per_object[int(j)] = (spots, group, group_f, blocked.sum(axis=1), slack)
    return children, per_object


def plan_buffer_move(problem: Problem, geometry: FootprintGeometry, positions: np.ndarray,
                     samples: np.ndarray, rng: np.random.Generator, config,
                     exclude=frozenset(), max_nodes: int = 1, deadline: float | None = None
                     ) -> BufferMove | None:
    """The parking move that starts the shortest plan found from `positions` (f64[n,3]).

    Args:
      samples: f64[K,3] candidate spots (`sample_spots`), the same for every decision of
        a problem so that a plan found once stays available to the next decision.
      rng: draws the ties' order.
      config: an ExpertConfig (clearances, margins, reach, tolerance).
      exclude: objects not to park now (their parking was just rejected).
      max_nodes: A* expansions (1: one-step lookahead, the successors' bounds only).
      deadline: `time.perf_counter()` value after which no further state is expanded.
    Returns:
      None when no object that occupies a pending goal has a feasible spot.
    """
    adj = geometry.goal_blockers(problem.goal_pos, positions,
                                 _pending(problem, positions, config), config.goal_clearance)
    children, root = _successors(problem, geometry, positions, adj, 0, samples, config,
                                 set(exclude))
    if not children:
        return None
    counter = itertools.count()
    heap = [((c.g + c.h, c.h, rng.random(), next(counter)), c) for c in children]
    heapq.heapify(heap)
    expanded, best = 1, None
    while heap and expanded < max_nodes and (deadline is None
                                             or time.perf_counter() < deadline):
        _, node = heapq.heappop(heap)
        if node.h == 0:  # every object at its goal
            best = node
            break
        expanded += 1
        grandchildren, _ = _successors(problem, geometry, node.positions, node.adj, node.g,
                                       samples, config, set(), first=node.first)
        for c in grandchildren:
            heapq.heappush(heap, ((c.g + c.h, c.h, rng.random(), next(counter)), c))
    if best is None:
        if not heap:  # every branch dead-ended: fall back on the best first move's bound
            best = min(children, key=lambda c: (c.g + c.h, c.h))
        else:
            best = heap[0][1]
    cost = best.g + best.h
    obj, spot = best.first
    spots, groups, group_f, num_blocked, slack = root[obj]
    # The planned spot first, then its group (tightest first), then fewest blocked.
    order = np.lexsort((slack, num_blocked, groups != groups[spot], np.arange(len(spots)) != spot))
    options = np.zeros(problem.num_objects, bool)
    for j, (_, _, f, _, _) in root.items():
        options[j] = f.min() <= cost
    options[obj] = True
    return BufferMove(obj=obj, spots=spots[order], options=options, cost=int(cost),
                      expanded=expanded)


def free_buffer_exists(problem: Problem, positions: np.ndarray, samples: np.ndarray,
                       config, geometry: FootprintGeometry | None = None) -> bool:
    """Whether some object that occupies a pending goal has a feasible spot among
    `samples` (f64[K,3]) that blocks no other pending goal: without one, parking costs an
    extra move and n' + MFVS cannot be reached (unless no object needs parking)."""
    geometry = FootprintGeometry(problem) if geometry is None else geometry
    pending = _pending(problem, positions, config)
    adj = geometry.goal_blockers(problem.goal_pos, positions, pending, config.goal_clearance)
    for j in np.flatnonzero(adj.any(axis=0)):
        spots, _ = feasible_spots(problem, geometry, positions, int(j), samples, config)
        if len(spots) and not blocked_goals(problem, geometry, int(j), spots, pending,
                                            config).any(axis=1).all():
            return True
    return not adj.any()
