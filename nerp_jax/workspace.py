"""The workspace: the xy box of the table top where the planner may put objects, and
the ring of it the robot's hand reaches.

A workspace is f32[4] = (x_min, x_max, y_min, y_max), or f32[6] = (x_min, x_max, y_min,
y_max, reach_min, reach_max), in metres, world frame. `reach_min` and `reach_max` bound
the xy distance from the frame's origin (the robot's base, as in a robot's own frame) of
the places where the hand can grasp an object top-down: an arm cannot fold onto its own
base, and the empty strip of table in front of it is where free-space storage would
otherwise go. The robot passes its table to `nerp_jax.plan(..., workspace=...)` (a
dynamic argument: any table, one compiled program); without one the planner uses the
observed extent (the box of every valid current and target cloud, grown by
`storage.margin`). Inside the planner a workspace is always f32[6] (`full`; a box alone
reaches from 0 to `FAR`). Storage spots (`nerp_jax.storage`) keep the moved cloud inside
the box and its centre within reach.

A workspace that does not hold every valid cloud (more than `OUTSIDE_SLACK` beyond it) is
no error: the plan runs, and `PlanResult.outside_workspace` says so.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

OUTSIDE_SLACK = 0.01  # m, how far a cloud point may stick out before outside_workspace
FAR = 1e4  # m, the reach of a workspace given as a box alone (no bound)
SIZES = (4, 6)  # the lengths a workspace may have: a box, or a box and a reach


def full(workspace):
    """f32[..., 6] (numpy or jax, as given): a workspace f32[..., 4] with the reach
    (0, FAR) appended, or f32[..., 6] as it is."""
    xp = jnp if isinstance(workspace, jax.Array) else np
    if workspace.shape[-1] == 6:
        return workspace
    pad = xp.broadcast_to(xp.asarray([0.0, FAR], workspace.dtype), workspace.shape[:-1] + (2,))
    return xp.concatenate([workspace, pad], axis=-1)


def observed_extent(points: jax.Array, target_points: jax.Array, mask: jax.Array,
                    margin: float = 0.0) -> jax.Array:
    """f32[4] the xy box of the valid current and target clouds (f32[N,P,3] each, mask
    bool[N]) grown by `margin` (m)."""
    valid = jnp.concatenate([mask, mask])[:, None, None]
    xy = jnp.concatenate([points, target_points], axis=0)[..., :2]
    lo = jnp.where(valid, xy, jnp.inf).min(axis=(0, 1)) - margin
    hi = jnp.where(valid, xy, -jnp.inf).max(axis=(0, 1)) + margin
    return jnp.stack([lo[0], hi[0], lo[1], hi[1]]).astype(jnp.float32)


def resolve(workspace, margin: float, points: jax.Array, target_points: jax.Array,
            mask: jax.Array) -> jax.Array:
    """f32[6] the workspace a plan uses: `workspace` (f32[4], f32[6] or None), else the
    observed extent grown by `margin` (m)."""
    if workspace is not None:
        return full(jnp.asarray(workspace, jnp.float32))
    return full(observed_extent(points, target_points, mask, margin))


def bounds(workspace: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(lo f32[2], hi f32[2]): the xy corners of workspace f32[4] or f32[6] (m)."""
    return workspace[jnp.array([0, 2])], workspace[jnp.array([1, 3])]


def within_reach(workspace: jax.Array, xy: jax.Array) -> jax.Array:
    """bool[...]: which xy points f32[..., 2] lie within the reach of workspace f32[6]
    (reach_min <= distance from the origin <= reach_max)."""
    dist = jnp.linalg.norm(xy, axis=-1)
    return (dist >= workspace[4]) & (dist <= workspace[5])


def holds_clouds(workspace: jax.Array, points: jax.Array, target_points: jax.Array,
                 mask: jax.Array, slack: float = OUTSIDE_SLACK) -> jax.Array:
    """bool[] every valid current and target point (f32[N,P,3], mask bool[N]) lies in the
    workspace's box (f32[4] or f32[6]) grown by `slack` (m)."""
    lo, hi = bounds(workspace)
    xy = jnp.concatenate([points, target_points], axis=0)[..., :2]
    inside = jnp.all((xy >= lo - slack) & (xy <= hi + slack), axis=(-2, -1))
    return jnp.all(inside | ~jnp.concatenate([mask, mask]))


def moves_inside(workspace: jax.Array, points: jax.Array, deltas: jax.Array,
                 slack: float = OUTSIDE_SLACK) -> jax.Array:
    """bool[B]: which moves deltas f32[B,3] keep the cloud points f32[P,3] inside the
    workspace f32[6] grown by `slack` (m), with the middle of the cloud's xy box within
    reach."""
    lo, hi = bounds(workspace)
    xy_lo, xy_hi = points[:, :2].min(0), points[:, :2].max(0)
    inside = jnp.all((xy_lo + deltas[:, :2] >= lo - slack)
                     & (xy_hi + deltas[:, :2] <= hi + slack), axis=-1)
    return inside & within_reach(workspace, 0.5 * (xy_lo + xy_hi) + deltas[:, :2])
