"""The hand check of a planning step: do the open fingers fit beside the object?

u_xi checks object against object; a robot also needs room for its hand. The executor
(`envs.robot`) grasps top-down: the fingers close along a horizontal axis through the
middle of the object's extent, the narrowest axis first. Open, each finger pad fills a box
beside the object: across the axis from the object's side out to `finger_gap +
finger_thickness`, along it +-`finger_half_width`, from `finger_reach_below_top` below
the object's top upwards (the PlanConfig fields say which executor values they match).

With `PlanConfig.hand_check == "fingers"` an imagined step
- selects only objects for which some grasp axis is clear at the pick (no point of another
  object's cloud in either finger box), unless no object has one;
- keeps a candidate move only if some grasp axis is clear both at the pick and at the
  placement (the grasp does not turn in transfer: the moves are translations).
So a goal whose neighbour stands where the fingers go is not taken, and the plan clears
the neighbour first. Objects wider than `max_grasp_width` along every axis (the executor
reports "too_wide") are left to u_xi alone.

Grasp axes come from `grasp_directions` closing directions sampled over [0, pi): the
width of the object's cloud across each, the local minima (the normals of its hull's
edges, where the executor's calipers look), narrowest first, at least `axis_separation`
apart. Points are point-in-box tests: cheap, and whole under jit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class GraspFrames:
    """The grasp axes of N objects (A = `grasp_axes` per object), world xy (m)."""

    across: jax.Array  # f32[N,A,2] unit closing direction of the fingers
    along: jax.Array  # f32[N,A,2] unit direction along the pads (across turned +90 deg)
    centre: jax.Array  # f32[N,A,2] grasp centre: the middle of the extent along both
    half_width: jax.Array  # f32[N,A] half the object's width across the fingers
    tip_z: jax.Array  # f32[N] lowest finger tip height (m)
    usable: jax.Array  # bool[N,A] real axes the open fingers can take


def grasp_frames(config, points: jax.Array) -> GraspFrames:
    """The grasp axes of every object's cloud points f32[N,P,3] (translation invariant)."""
    num_dirs, num_axes = config.grasp_directions, config.grasp_axes
    angle = jnp.arange(num_dirs) * (np.pi / num_dirs)
    dirs = jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)  # [D,2]
    proj = jnp.einsum("npk,dk->ndp", points[..., :2], dirs)
    width = proj.max(-1) - proj.min(-1)  # [N,D]
    local_min = (width <= jnp.roll(width, 1, -1)) & (width <= jnp.roll(width, -1, -1))
    near = jnp.abs(dirs @ dirs.T) > np.cos(np.deg2rad(config.axis_separation))  # [D,D]

    def take_narrowest(taken, _):
        masked = jnp.where(taken | ~local_min, jnp.inf, width)
        best = jnp.argmin(masked, -1)  # [N]
        real = jnp.isfinite(jnp.take_along_axis(masked, best[:, None], -1)[:, 0])
        return taken | near[best], (best, real)

    taken0 = jnp.zeros(width.shape, bool)
    _, (best, real) = jax.lax.scan(take_narrowest, taken0, None, length=num_axes)
    best, real = best.T, real.T  # [N,A]
    across = dirs[best]  # [N,A,2]
    along = jnp.stack([-across[..., 1], across[..., 0]], -1)
    pa = jnp.einsum("npk,nak->nap", points[..., :2], across)
    pb = jnp.einsum("npk,nak->nap", points[..., :2], along)
    mid_a, mid_b = 0.5 * (pa.max(-1) + pa.min(-1)), 0.5 * (pb.max(-1) + pb.min(-1))
    half = 0.5 * (pa.max(-1) - pa.min(-1))
    return GraspFrames(
        across=across, along=along,
        centre=across * mid_a[..., None] + along * mid_b[..., None],
        half_width=half,
        tip_z=points[..., 2].max(-1) - config.finger_reach_below_top,
        usable=real & (2.0 * half <= config.max_grasp_width),
    )


def finger_hits(config, across, along, centre, half_width, tip_z, points):
    """bool[..., A, Q]: which points f32[Q,3] lie in the open finger boxes of grasp axes
    across, along f32[..., A, 2] (or [A,2]) centred at centre f32[..., A, 2] with
    half_width f32[..., A] and tip height tip_z f32[...] (m)."""
    reach = half_width + config.finger_gap + config.finger_thickness
    xy = points[:, :2]
    s = jnp.einsum("...ak,qk->...aq", across, xy) - (centre * across).sum(-1)[..., None]
    t = jnp.einsum("...ak,qk->...aq", along, xy) - (centre * along).sum(-1)[..., None]
    high = points[:, 2] >= tip_z[..., None, None]
    return (jnp.abs(s) <= reach[..., None]) & (jnp.abs(t) <= config.finger_half_width) & high


def pick_clear(config, frames: GraspFrames, points: jax.Array, mask: jax.Array) -> jax.Array:
    """bool[N,A]: grasp axes whose finger boxes hold no point of another valid object at
    the objects' present places (points f32[N,P,3], mask bool[N])."""
    num, num_points = points.shape[:2]
    owner = jnp.repeat(jnp.arange(num), num_points)
    hits = finger_hits(config, frames.across, frames.along, frames.centre, frames.half_width,
                       frames.tip_z, points.reshape(-1, 3))  # [N,A,N*P]
    other = mask[owner][None, :] & (owner[None, :] != jnp.arange(num)[:, None])  # [N,N*P]
    return ~(hits & other[:, None, :]).any(-1)


def hand_pickable(frames: GraspFrames, clear: jax.Array) -> jax.Array:
    """bool[N]: objects some usable axis can grasp (`clear` from `pick_clear`), or with no
    usable axis at all (left to u_xi)."""
    return (clear & frames.usable).any(-1) | ~frames.usable.any(-1)


def hand_fits(config, frames: GraspFrames, clear: jax.Array, obj: jax.Array,
              deltas: jax.Array, points: jax.Array, mask: jax.Array) -> jax.Array:
    """bool[B]: candidate moves deltas f32[B,3] of object `obj` after which one grasp axis
    is clear at the pick and at the placement, among the other valid objects' clouds
    (points f32[N,P,3], mask bool[N]). If no axis is clear at the pick, the placement is
    judged alone; an object with no usable axis always fits."""
    num, num_points = points.shape[:2]
    owner = jnp.repeat(jnp.arange(num), num_points)
    usable = frames.usable[obj]  # [A]
    at_pick = clear[obj] & usable
    axes = jnp.where(at_pick.any(), at_pick, usable)
    centre = frames.centre[obj][None] + deltas[:, None, :2]  # [B,A,2]
    half = jnp.broadcast_to(frames.half_width[obj], centre.shape[:-1])
    tip = frames.tip_z[obj] + deltas[:, 2]  # [B]
    hits = finger_hits(config, frames.across[obj], frames.along[obj], centre, half, tip,
                       points.reshape(-1, 3))  # [B,A,N*P]
    other = mask[owner] & (owner != obj)
    place = ~(hits & other).any(-1)  # [B,A]
    return (place & axes).any(-1) | ~usable.any()
