"""The hand check of a planning step: does the open hand fit beside the object?

u_xi checks object against object; a robot also needs room for its hand. The executor
(`envs.robot`) grasps top-down, and both read one idea of the hand (nerp_jax.hand,
`HandGeometry`): grasp axes from the cloud (narrowest first, not by a capsule's caps) and
what the open hand fills, the finger pads and the hand box above them, each with the
column it descends through. Checked at the highest grasp the executor tries
(`nerp_jax.hand.grasp_tips`, the executor's rule: raising the hand only clears it), which
for a short object the table sets: its tips stay `table_clearance` above the table, here
the lowest point of every valid cloud (the camera sees some object's foot; within 2 mm on
the dense-8 tables). The clouds sample the neighbours' surfaces at the camera's pixels, so
the regions are grown sideways by `HandGeometry.cloud_error_fingers` and
`cloud_error_hand`: the executor's arm keeps its clearance from the objects themselves.

With `PlanConfig.rules.hand_check` on, an imagined step
- selects only objects for which some grasp axis is clear at the pick (no point of another
  object's cloud within `clearance` of the hand's regions), unless no object has one;
- keeps, of the candidate moves u_xi leaves free, those for which some grasp axis is clear
  both at the pick and at the placement (the grasp does not turn in transfer: the moves
  are translations), while there are any (`nerp_jax.nerp_step`).
So a goal whose neighbour stands where the hand goes is not taken while another move
fits, and the plan clears the neighbour first. Where no free move fits (a packed table
of tall neighbours, where no spot clears the 19 cm hand box), the step takes a free move
all the same: giving up would end the episode, while the executor still judges the
grasp it is asked for. `PlanConfig.rules.hand_fallback` False makes the check a
requirement, for an executor that pays for a refused grasp (the Panda's in eval). Objects wider than `max_grasp_width` along every axis (the executor
reports "too_wide") are left to u_xi alone.

`config` below is a PlanConfig (its `hand` section is read, through
`nerp_jax.hand.as_geometry`) or a HandGeometry. Point-in-region tests: cheap,
and whole under jit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nerp_jax.hand import GraspFrames, as_geometry, grasp_tips, hand_blocked, hand_clearance
from nerp_jax.hand import grasp_frames as _grasp_frames

__all__ = ["GraspFrames", "grasp_frames", "hand_fits", "hand_pickable", "pick_clear",
           "table_height"]


def grasp_frames(config, points: jax.Array) -> GraspFrames:
    """The grasp axes (`config.hand.grasp_axes` per object) of every object's cloud points
    f32[N,P,3] (nerp_jax.hand.grasp_frames)."""
    return _grasp_frames(as_geometry(config), points)


def table_height(points: jax.Array, mask: jax.Array) -> jax.Array:
    """f32[] the table under the objects: the lowest point of the valid clouds (points
    f32[N,P,3], mask bool[N]; m). Planar moves keep it."""
    return jnp.where(mask[:, None], points[..., 2], jnp.inf).min()


def _checked_tip(config, frames: GraspFrames, points: jax.Array, mask: jax.Array) -> jax.Array:
    """f32[N] finger tips of the highest grasp the executor tries (m; `grasp_tips`)."""
    return grasp_tips(config, frames.top, table_height(points, mask))[2]


def _others(points: jax.Array, mask: jax.Array):
    """(f32[N*P,3] every point, bool[N,N*P] points of valid objects other than each)."""
    num, num_points = points.shape[:2]
    owner = jnp.repeat(jnp.arange(num), num_points)
    other = mask[owner][None, :] & (owner[None, :] != jnp.arange(num)[:, None])
    return points.reshape(-1, 3), other


def pick_clear(config, frames: GraspFrames, points: jax.Array, mask: jax.Array) -> jax.Array:
    """bool[N,A]: grasp axes whose hand regions hold no point of another valid object at
    the objects' present places (points f32[N,P,3], mask bool[N])."""
    flat, other = _others(points, mask)
    gap = hand_clearance(config, frames.across, frames.along, frames.centre,
                         frames.half_width, _checked_tip(config, frames, points, mask)[:, None],
                         flat, other, cloud_error=True)
    return ~hand_blocked(config, gap)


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
    flat, other = _others(points, mask)
    usable = frames.usable[obj]  # [A]
    at_pick = clear[obj] & usable
    axes = jnp.where(at_pick.any(), at_pick, usable)
    centre = frames.centre[obj][None] + deltas[:, None, :2]  # [B,A,2]
    half = jnp.broadcast_to(frames.half_width[obj], centre.shape[:-1])
    tip = _checked_tip(config, frames, points, mask)[obj] + deltas[:, 2]  # [B]
    gap = hand_clearance(config, frames.across[obj], frames.along[obj], centre, half,
                         tip[:, None], flat, other[obj], cloud_error=True)  # [B,A]
    return (~hand_blocked(config, gap) & axes).any(-1) | ~usable.any()
