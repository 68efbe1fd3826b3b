"""Storage proposals: free spots of the workspace for the object an imagined step moves.

pi_Omega proposes goal-ish deltas; when every goal is taken (a swap, a packed table), none
of them is free and the plan needs a storage spot. `storage_deltas` finds them on a
coarse occupancy grid of the workspace (`PlanProblem.workspace`, `nerp_jax.workspace`),
built inside the jitted step from the clouds themselves:

- two occupancy grids (`storage_grid` cells a side): the other objects' current clouds
  (obstacles), and the target clouds of the other objects not yet at their goals
  (pending goals, as the expert's buffer lookahead avoids them);
- their distance fields (exact Euclidean distance between cell centres, separable, O(G^3));
- every spot of a `storage_grid` x `storage_grid` lattice over the centroid positions that
  keep the object's cloud inside the workspace is scored by its footprint clearance: the
  least field value under the moved cloud's points, less half a cell diagonal (m);
- spots clear of obstacles by `storage_gap` come first, of those the ones that block no
  pending goal, then larger clearances (capped at `CLEARANCE_CAP`); the S best, with
  Gumbel noise of scale `storage_temperature` (m) for variety across rollouts, become the
  storage moves. u_xi (and the hand check) then judge them like every other candidate.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nerp_jax import workspace as ws
from nerp_jax.search import PlanProblem, SceneState, away_from_goal

CLEARANCE_CAP = 0.05  # m, clearance beyond which a spot is not better
FOOTPRINT_POINTS = 32  # points of the moved cloud (a stride of its P) scored per spot


def check_region(region, name: str) -> None:
    """Raises ValueError unless `region` is None or (x_min, x_max, y_min, y_max), min < max."""
    if region is None:
        return
    try:
        values = tuple(float(v) for v in region)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 4 or not (values[0] < values[1] and values[2] < values[3]):
        raise ValueError(f"{name} must be (x_min, x_max, y_min, y_max) with min < max, got "
                         f"{region!r}")


def occupancy(xy: jax.Array, valid: jax.Array, lo: jax.Array, cell: jax.Array,
              size: int) -> jax.Array:
    """bool[G,G]: cells of the grid (corner `lo` f32[2], cell sizes `cell` f32[2], m)
    holding a valid point (xy f32[Q,2], valid bool[Q]); points outside count in the
    border cells."""
    idx = jnp.clip(jnp.floor((xy - lo) / cell).astype(jnp.int32), 0, size - 1)
    return jnp.zeros((size, size), bool).at[idx[:, 0], idx[:, 1]].max(valid)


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
    spot f32[C,2], less half a cell diagonal (the grid's uncertainty)."""
    size = field.shape[0]
    xy = spots[:, None, :] + offsets[None]  # [C,Q,2]
    idx = jnp.clip(jnp.floor((xy - lo) / cell).astype(jnp.int32), 0, size - 1)
    return field[idx[..., 0], idx[..., 1]].min(-1) - 0.5 * jnp.linalg.norm(cell)


def spot_scores(config, problem: PlanProblem, state: SceneState, obj: jax.Array):
    """(spots f32[C,2], score f32[C], clear bool[C]) of the C = storage_grid^2 centroid
    spots of object `obj` that keep its cloud inside the workspace; `clear`: at least
    `storage_gap` (m) from every other object's current cloud."""
    size = config.storage_grid
    lo, hi = ws.bounds(problem.workspace)
    cell = (hi - lo) / size
    num_slots, num_points = state.points.shape[:2]
    offsets = state.points[obj, :, :2] - state.centroids[obj, :2]  # [P,2]
    c_lo, c_hi = lo - offsets.min(0), hi - offsets.max(0)
    middle = 0.5 * (c_lo + c_hi)
    c_lo, c_hi = jnp.minimum(c_lo, middle), jnp.maximum(c_hi, middle)
    frac = (jnp.arange(size, dtype=jnp.float32) + 0.5) / size
    gx, gy = jnp.meshgrid(c_lo[0] + frac * (c_hi[0] - c_lo[0]),
                          c_lo[1] + frac * (c_hi[1] - c_lo[1]), indexing="ij")
    spots = jnp.stack([gx.ravel(), gy.ravel()], -1)  # [C,2]

    others = problem.mask & (jnp.arange(num_slots) != obj)
    pending = others & away_from_goal(state, problem, config.goal_tolerance)
    per_point = lambda flags: jnp.repeat(flags, num_points)  # noqa: E731
    grids = jnp.stack([
        occupancy(state.points[..., :2].reshape(-1, 2), per_point(others), lo, cell, size),
        occupancy(problem.target_points[..., :2].reshape(-1, 2), per_point(pending), lo,
                  cell, size)])
    fields = jax.vmap(distance_field, in_axes=(0, None))(grids, cell)
    stride = max(1, num_points // FOOTPRINT_POINTS)
    clearance = jax.vmap(footprint_clearance, in_axes=(0, None, None, None, None))(
        fields, lo, cell, spots, offsets[::stride])  # [2,C]: obstacles, pending goals
    gap, cap = config.storage_gap, CLEARANCE_CAP
    clear = clearance[0] >= gap
    score = (4.0 * cap * clear + 2.0 * cap * (clearance[1] >= gap)
             + jnp.minimum(clearance, cap).sum(0))
    return spots, score, clear


def storage_deltas(config, problem: PlanProblem, state: SceneState, obj: jax.Array,
                   key: jax.Array) -> jax.Array:
    """f32[S,3] planar moves of object `obj` to the S best free spots of the workspace
    (`spot_scores` with Gumbel noise of scale `config.storage_temperature`, m;
    S = `config.num_storage`)."""
    num = config.num_storage
    spots, score, _ = spot_scores(config, problem, state, obj)
    noisy = score + config.storage_temperature * jax.random.gumbel(key, score.shape)
    _, best = jax.lax.top_k(noisy, num)
    moves = spots[best] - state.centroids[obj, :2]
    return jnp.concatenate([moves, jnp.zeros((num, 1), moves.dtype)], axis=-1)
