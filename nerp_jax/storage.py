"""Storage proposals: free-space spots of the table for the object an imagined step moves.

pi_Omega proposes goal-ish deltas; when every goal is taken (a swap of two objects), none
of them is free and the plan needs a storage spot. `storage_deltas` draws spots uniformly
in the storage region, keeps those farthest from every other object (their current and
target places, as bounding spheres), and returns the moves there; u_xi (and the hand
check) then judge them like any other candidate.

The storage region is an xy box: `PlanConfig.storage_region` if given (the robot knows
its table), else the box spanned by all current and target clouds, grown by
`storage_margin`. With margin 0 (the default) that box lies on the table whenever the
table top is an axis-aligned rectangle holding every object, so no spot is off the edge.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nerp_jax.search import PlanProblem, SceneState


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


def storage_bounds(region, margin: float, problem: PlanProblem, state: SceneState):
    """(lo f32[2], hi f32[2]): the xy storage box (m).

    region: (x_min, x_max, y_min, y_max) or None: the observed extent of the valid current
    and target clouds grown by `margin` (m).
    """
    if region is not None:
        x0, x1, y0, y1 = region
        return jnp.array([x0, y0], jnp.float32), jnp.array([x1, y1], jnp.float32)
    valid = jnp.concatenate([problem.mask, problem.mask])[:, None, None]
    xy = jnp.concatenate([state.points, problem.target_points], axis=0)[..., :2]
    lo = jnp.where(valid, xy, jnp.inf).min(axis=(0, 1)) - margin
    hi = jnp.where(valid, xy, -jnp.inf).max(axis=(0, 1)) + margin
    return lo, hi


def storage_clearance(spots: jax.Array, radius: jax.Array, obstacle_centres: jax.Array,
                      obstacle_radius: jax.Array, obstacle_valid: jax.Array) -> jax.Array:
    """f32[S] least gap (m) between a sphere of `radius` at each xy spot f32[S,2] and the
    obstacle spheres (centres f32[M,2], radii f32[M], valid bool[M]); inf with none."""
    dist = jnp.linalg.norm(spots[:, None, :] - obstacle_centres[None], axis=-1)
    gap = dist - radius - obstacle_radius[None]
    return jnp.where(obstacle_valid[None], gap, jnp.inf).min(-1)


def storage_deltas(config, problem: PlanProblem, state: SceneState, obj: jax.Array,
                   key: jax.Array) -> jax.Array:
    """f32[S,3] planar moves of object `obj` to free spots of the storage region.

    Draws `storage_pool` x S spots for the object's centroid such that its cloud stays
    inside the region (the region's centre if the object is wider), and keeps the S with
    the largest clearance to the other objects' current and target places and to its own
    current place (S = `config.num_storage`, m).
    """
    num = config.num_storage
    lo, hi = storage_bounds(config.storage_region, config.storage_margin, problem, state)
    offsets = state.points[obj, :, :2] - state.centroids[obj, :2]  # [P,2]
    c_lo, c_hi = lo - offsets.min(0), hi - offsets.max(0)
    middle = 0.5 * (c_lo + c_hi)
    c_lo, c_hi = jnp.minimum(c_lo, middle), jnp.maximum(c_hi, middle)
    spots = jax.random.uniform(key, (config.storage_pool * num, 2), minval=c_lo, maxval=c_hi)
    slots = jnp.arange(problem.mask.shape[0])
    others = problem.mask & (slots != obj)
    centres = jnp.concatenate([state.centroids[:, :2], problem.target_centroids[:, :2]])
    radii = jnp.concatenate([problem.radius, problem.radius])
    valid = jnp.concatenate([others | (slots == obj), others])
    clearance = storage_clearance(spots, problem.radius[obj], centres, radii, valid)
    _, best = jax.lax.top_k(clearance, num)
    moves = spots[best] - state.centroids[obj, :2]
    return jnp.concatenate([moves, jnp.zeros((num, 1), moves.dtype)], axis=-1)
