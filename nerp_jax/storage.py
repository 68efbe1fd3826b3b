"""Storage proposals: free spots of the workspace for the object an imagined step moves.

pi_Omega proposes goal-ish deltas; when every goal is taken (a swap, a packed table), none
of them is free and the plan needs a storage spot. `storage_deltas` finds them on a
coarse occupancy grid of the workspace (`PlanProblem.workspace`, `nerp_jax.workspace`),
built inside the jitted step from the clouds themselves:

- two occupancy grids (`storage.grid` cells a side): the other objects' current clouds
  (obstacles), and the target clouds of the other objects not yet at their goals
  (pending goals, as the expert's buffer lookahead avoids them);
- their distance fields (exact Euclidean distance between cell centres, separable, O(G^3));
- every spot of a `storage.grid` x `storage.grid` lattice over the centroid positions that
  keep the object's cloud inside the workspace is scored by its footprint clearance: the
  least field value under the moved cloud's points, less a cell diagonal (m; a lower
  bound of the least point-to-point distance);
- spots within the hand's reach (`nerp_jax.workspace.within_reach`) come first; of those,
  spots that block no pending goal, of those the ones clear of obstacles by
  `storage.gap` (the other way round with `rules.storage_off_goals` False), then larger
  clearances (capped at `CLEARANCE_CAP`); the S best, with
  Gumbel noise of scale `storage.temperature` (m) for variety across rollouts, become the
  storage moves. The hand check judges them like every other candidate; u_xi only those
  not clear of the obstacles by `storage.gap` (a clear one is free by the clouds'
  geometry, and spends none of u_xi's pair budget).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nerp_jax import workspace as ws
from nerp_jax.search import PlanProblem, SceneState, away_from_goal

CLEARANCE_CAP = 0.05  # m, clearance beyond which a spot is not better
FOOTPRINT_POINTS = 32  # points of the moved cloud (a stride of its P) scored per spot


def occupancy(xy: jax.Array, valid: jax.Array, lo: jax.Array, cell: jax.Array,
              size: int) -> jax.Array:
    """bool[G,G]: cells of the grid (corner `lo` f32[2], cell sizes `cell` f32[2], m)
    holding a valid point (xy f32[Q,2], valid bool[Q]); points outside count in the
    border cells."""
    idx = jnp.clip(jnp.floor((xy - lo) / cell).astype(jnp.int32), 0, size - 1)
    return jnp.zeros((size, size), bool).at[idx[:, 0], idx[:, 1]].max(valid)


def goal_cover(config, problem: PlanProblem, state: SceneState) -> jax.Array:
    """bool[N,N]: cover[i, j] where valid object i's current cloud holds a point in a cell
    (of the workspace's `storage.grid` grid) that object j's target cloud falls in, i != j:
    i stands on j's goal, by the clouds' geometry."""
    lo, cell, size = _grid(config, problem)
    num_slots = state.points.shape[0]
    grids = jax.vmap(occupancy, in_axes=(0, 0, None, None, None))
    valid = jnp.broadcast_to(problem.mask[:, None], state.points.shape[:2])
    current = grids(state.points[..., :2], valid, lo, cell, size).reshape(num_slots, -1)
    target = grids(problem.target_points[..., :2], jnp.ones_like(valid), lo, cell,
                   size).reshape(num_slots, -1)
    shared = jnp.einsum("ic,jc->ij", current.astype(jnp.float32), target.astype(jnp.float32))
    return (shared > 0) & ~jnp.eye(num_slots, dtype=bool)


def _grid(config, problem: PlanProblem):
    """(lo f32[2], cell f32[2], size): the workspace's `storage.grid` grid."""
    size = config.storage.grid
    lo, hi = ws.bounds(problem.workspace)
    return lo, (hi - lo) / size, size


def leaves_a_goal(config, problem: PlanProblem, state: SceneState, obj: jax.Array,
                  deltas: jax.Array, covered: jax.Array) -> jax.Array:
    """bool[C]: the planar moves (deltas f32[C,3], m) of object `obj` after which its cloud
    holds a point in no cell of at least one goal of `covered` (bool[N], e.g. the pending
    goals it stands on now, a row of `goal_cover`): the moves that free one of those
    goals, by the grid of `goal_cover`. Every move where `covered` holds none."""
    lo, cell, size = _grid(config, problem)
    grids = jax.vmap(occupancy, in_axes=(0, None, None, None, None))
    num_points = state.points.shape[1]
    targets = grids(problem.target_points[..., :2], jnp.ones(num_points, bool), lo, cell, size)
    xy = state.points[obj, None, :, :2] + deltas[:, None, :2]  # [C,P,2]
    idx = jnp.clip(jnp.floor((xy - lo) / cell).astype(jnp.int32), 0, size - 1)
    still = targets[:, idx[..., 0], idx[..., 1]].any(-1)  # [N,C]: covers goal j after move c
    return (covered[:, None] & ~still).any(0) | ~covered.any()


def free_goals(config, problem: PlanProblem, state: SceneState,
               cover: jax.Array | None = None) -> jax.Array:
    """bool[N]: valid objects whose target cloud falls in no cell (of the workspace's
    `storage.grid` grid) holding a point of another object's current cloud: their goal
    is free by the clouds' geometry (u_xi and the hand check still judge the move).
    `cover`: `goal_cover` of the same scene where the caller has it."""
    cover = goal_cover(config, problem, state) if cover is None else cover
    return problem.mask & ~cover.any(0)


def on_cycle(edges: jax.Array) -> jax.Array:
    """bool[N]: the nodes on a directed cycle of `edges` (bool[N,N], edges[i, j]: i -> j),
    by the transitive closure (ceil(log2 N) boolean squarings)."""
    num = edges.shape[0]
    reach = edges
    for _ in range(max(1, (num - 1).bit_length())):  # paths of up to 2, 4, ... >= N edges
        paths = reach.astype(jnp.float32) @ reach.astype(jnp.float32)
        reach = reach | (paths > 0)
    return jnp.diagonal(reach)


def short_cycles(edges: jax.Array) -> jax.Array:
    """f32[N]: the directed cycles of 2 or 3 nodes through each node of `edges` (bool[N,N]
    with no self-loops), the closed walks of those lengths."""
    a = edges.astype(jnp.float32)
    a2 = a @ a
    return jnp.diagonal(a2) + jnp.diagonal(a2 @ a)


def goal_blockers(config, problem: PlanProblem, state: SceneState,
                  pending: jax.Array, cover: jax.Array | None = None) -> jax.Array:
    """bool[N]: the pending objects (bool[N]) whose current cloud stands on another
    pending object's goal (`goal_cover`), the objects a park can free a goal by; of
    those, the ones that alone stand on some pending goal (their park frees it, so a goal
    move can follow), while any does. With `rules.park_cycles` the cover among the pending
    objects narrows them first to those on a cycle (breaking a cycle takes a park; a
    blocker off every cycle reaches its goal once the cycles before it are broken), and
    last to those on the most cycles of 2 or 3 objects (one park breaks them all), while
    any is. `cover`: `goal_cover` of the same scene where the caller has it."""
    cover = goal_cover(config, problem, state) if cover is None else cover
    cover = cover & pending[None, :]
    blockers = pending & cover.any(1)
    among_pending = cover & pending[:, None]  # the graph of the cycles
    if config.rules.park_cycles:
        cyclic = blockers & on_cycle(among_pending)
        blockers = jnp.where(cyclic.any(), cyclic, blockers)
    sole = blockers & (cover & (cover.sum(0) == 1)[None, :]).any(1)
    chosen = jnp.where(sole.any(), sole, blockers)
    if config.rules.park_cycles:
        count = jnp.where(chosen, short_cycles(among_pending), -1.0)
        chosen = chosen & (count == count.max())
    return chosen


def distance_field(occupied: jax.Array, cell: jax.Array) -> jax.Array:
    """f32[G,G] distance (m) from each cell centre to the nearest occupied cell centre
    (occupied bool[G,G], cell sizes f32[2]); a large value where none is occupied."""
    size = occupied.shape[0]
    steps = jnp.arange(size, dtype=jnp.float32)
    sq = (steps[:, None] - steps[None, :]) ** 2  # [G,G] squared index offsets
    big = jnp.float32(1e6)
    # along x: g[i, j] = min_i' (i - i')^2 dx^2 over occupied (i', j)
    g = jnp.where(occupied[None, :, :], sq[:, :, None] * cell[0] ** 2, big).min(1)
    # along y: d2[i, j] = min_j' g[i, j'] + (j - j')^2 dy^2
    d2 = (g[:, None, :] + sq[None, :, :] * cell[1] ** 2).min(-1)
    return jnp.sqrt(d2)


def footprint_clearance(field: jax.Array, lo: jax.Array, cell: jax.Array, spots: jax.Array,
                        offsets: jax.Array) -> jax.Array:
    """f32[C]: least `field` value (m) under a cloud of offsets f32[Q,2] placed at each
    spot f32[C,2], less a cell diagonal: at most the least distance from those points to
    a point of the field's cloud."""
    size = field.shape[0]
    xy = spots[:, None, :] + offsets[None]  # [C,Q,2]
    idx = jnp.clip(jnp.floor((xy - lo) / cell).astype(jnp.int32), 0, size - 1)
    return field[idx[..., 0], idx[..., 1]].min(-1) - jnp.linalg.norm(cell)


def clearances(config, problem: PlanProblem, state: SceneState, obj: jax.Array,
               spots: jax.Array) -> jax.Array:
    """f32[2,C]: footprint clearance (m) of object `obj` with its centroid at each xy spot
    f32[C,2]: [0] from the other objects' current clouds, [1] from the target clouds of
    the other objects not yet at their goals (`footprint_clearance` on the grid)."""
    lo, cell, size = _grid(config, problem)
    num_slots, num_points = state.points.shape[:2]
    others = problem.mask & (jnp.arange(num_slots) != obj)
    pending = others & away_from_goal(state, problem, config.rules.goal_tolerance,
                                      config.rules.planar_goal)
    per_point = lambda flags: jnp.repeat(flags, num_points)  # noqa: E731
    grids = jnp.stack([
        occupancy(state.points[..., :2].reshape(-1, 2), per_point(others), lo, cell, size),
        occupancy(problem.target_points[..., :2].reshape(-1, 2), per_point(pending), lo,
                  cell, size)])
    fields = jax.vmap(distance_field, in_axes=(0, None))(grids, cell)
    offsets = state.points[obj, :, :2] - state.centroids[obj, :2]  # [P,2]
    stride = max(1, num_points // FOOTPRINT_POINTS)
    return jax.vmap(footprint_clearance, in_axes=(0, None, None, None, None))(
        fields, lo, cell, spots, offsets[::stride])


def lattice_spots(config, problem: PlanProblem, state: SceneState, obj: jax.Array):
    """f32[C,2]: the C = storage.grid^2 centroid spots of object `obj` spanning the box
    where its cloud stays inside the workspace (its middle if the cloud is wider)."""
    size = config.storage.grid
    lo, hi = ws.bounds(problem.workspace)
    offsets = state.points[obj, :, :2] - state.centroids[obj, :2]  # [P,2]
    c_lo, c_hi = lo - offsets.min(0), hi - offsets.max(0)
    middle = 0.5 * (c_lo + c_hi)
    c_lo, c_hi = jnp.minimum(c_lo, middle), jnp.maximum(c_hi, middle)
    frac = (jnp.arange(size, dtype=jnp.float32) + 0.5) / size
    gx, gy = jnp.meshgrid(c_lo[0] + frac * (c_hi[0] - c_lo[0]),
                          c_lo[1] + frac * (c_hi[1] - c_lo[1]), indexing="ij")
    return jnp.stack([gx.ravel(), gy.ravel()], -1)


def footprint_on(grid: jax.Array, lo: jax.Array, cell: jax.Array, spots: jax.Array,
                 offsets: jax.Array) -> jax.Array:
    """bool[C]: a cloud of offsets f32[Q,2] placed at each spot f32[C,2] holds a point in
    an occupied cell of `grid` (bool[G,G], corner `lo`, cell sizes `cell`, m)."""
    size = grid.shape[0]
    idx = jnp.clip(jnp.floor((spots[:, None, :] + offsets[None] - lo) / cell).astype(jnp.int32),
                   0, size - 1)
    return grid[idx[..., 0], idx[..., 1]].any(-1)


def storage_deltas(config, problem: PlanProblem, state: SceneState, obj: jax.Array,
                   key: jax.Array, proposed: jax.Array | None = None,
                   covered: jax.Array | None = None):
    """(moves f32[S,3], clear bool[S], on_goal bool[B'+S]): planar moves of object `obj` to
    the S best spots of the workspace (S = `config.num_storage`), which of them clear
    every other cloud by `storage.gap`, and which of the `proposed` moves f32[B',3] (e.g.
    pi_Omega's; None: none), then of the S spots, come within `storage.gap` of a pending
    goal's cloud (another object's target cloud while that object is not at its goal).

    Spots within the workspace's reach come first, then those blocking no pending goal
    (`rules.storage_off_goals` False: spots clear of the obstacles first), then (where
    `covered`, bool[N], names the pending goals the object stands on) those off all of
    them, then those clear of the obstacles, then larger clearances (capped at
    CLEARANCE_CAP), with Gumbel noise of scale `config.storage.temperature` (m) for
    variety across rollouts. On a packed table no spot may block no pending goal, and the
    best clearance is then where the object stands: without `covered`, its own spot.
    """
    num, gap, cap = config.num_storage, config.storage.gap, CLEARANCE_CAP
    spots = lattice_spots(config, problem, state, obj)
    centre = state.centroids[obj, :2]
    extra = jnp.zeros((0, 2)) if proposed is None else centre + proposed[:, :2]
    clearance = clearances(config, problem, state, obj, jnp.concatenate([spots, extra]))
    lattice, extra = clearance[:, : spots.shape[0]], clearance[:, spots.shape[0]:]
    clear, off_goals = lattice[0] >= gap, lattice[1] >= gap
    first, second = (clear, off_goals) if not config.rules.storage_off_goals else (off_goals, clear)
    reach = ws.within_reach(problem.workspace, spots)  # the hand reaches the spot
    score = (8.0 * cap * reach + 4.0 * cap * first + 2.0 * cap * second
             + jnp.minimum(lattice, cap).sum(0))
    if covered is not None:  # off the goals it stands on, between the two tiers
        lo, cell, size = _grid(config, problem)
        grids = jax.vmap(occupancy, in_axes=(0, None, None, None, None))
        num_points = state.points.shape[1]
        goals = grids(problem.target_points[..., :2], jnp.ones(num_points, bool), lo, cell,
                      size)
        stride = max(1, num_points // FOOTPRINT_POINTS)
        offsets = (state.points[obj, :, :2] - centre)[::stride]
        leaves = ~footprint_on((goals & covered[:, None, None]).any(0), lo, cell, spots,
                               offsets)
        score = score + 8.0 * cap * reach + 4.0 * cap * (first + leaves)
    noisy = score + config.storage.temperature * jax.random.gumbel(key, score.shape)
    _, best = jax.lax.top_k(noisy, num)
    moves = spots[best] - centre
    moves = jnp.concatenate([moves, jnp.zeros((num, 1), moves.dtype)], axis=-1)
    return moves, clear[best], jnp.concatenate([extra[1] < gap, lattice[1][best] < gap])
