"""One idea of the hand: the Panda's open gripper and its grasp axes, from a point cloud.

The planner's hand check (nerp_jax.hand_check) and the executor (envs.robot) both read
this module, so they agree on what the hand can do. A grasp is top-down: the fingers close
along a horizontal axis `across` through the grasp centre, the pads lying along `along`.
What the open hand fills, beside and above an object whose cloud has top height `top`:

- two finger pads: across, from the object's side out to `finger_gap + finger_thickness`;
  along, +-`finger_half_width`; from the finger tips up (the column the fingers descend
  through). The lowest tips are `finger_reach_below_top` below the top, but never less
  than `table_clearance` above the table (a short object's lowest grasp is raised by
  the table); raised grasps (`raise_steps`, keeping `min_contact` of pad on the object)
  lift them (`grasp_tips`: the heights the executor tries, the highest the planner checks).
- the hand box above the fingers: +-`hand_half_across` across (19 cm: wider than any
  object), +-`hand_half_along` along, from `hand_above_tips` above the tips up;
- the wrist above it: a vertical capsule of `wrist_radius` about the grasp centre, from
  a sphere `wrist_above_tips` above the tips up.

A point of another object within `clearance` of these regions blocks the grasp
(`hand_blocked`: `hand_clearance` <= `clearance`). A camera cloud samples a surface at its
pixels, so the true surface may stand a little beyond the points (a pixel is 6-7 mm of
table at 128x96, and a tapered or rounded side is hidden below its top's edge): the
planner, which sees only clouds, grows the regions sideways by `cloud_error_fingers` (the
pads) and `cloud_error_hand` (the hand box and the wrist) (`hand_clearance(...,
cloud_error=True)`); the executor checks its arm against the objects themselves.
Grasp axes (`grasp_frames`): `grasp_directions` closing directions sampled over [0, pi);
the local minima of the cloud's width across them, refined by a golden-section search
(where the hull's edge normals lie), narrowest first, at least `axis_separation` apart.
An elongated object is not gripped by rounded ends (a capsule's caps): within 45 deg of
its long axis, an axis whose extreme points span less than `flat_end_fraction` of the
narrowest width along the pads is dropped. The grasp centre is the middle of the extent
across and, along the pads, the cloud's mean, kept where both sides' extreme points lie
(`_pad_centre`): a long loaf is held under its weight, so it does not turn in the grip
and land off, and a mug's handle does not pull the pads off its body.

Units: metres, radians (degrees where named). Functions are pure and jit-able (the
geometry is a hashable static argument).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

_GOLDEN = 0.5 * (np.sqrt(5.0) - 1.0)


@dataclass(frozen=True)
class HandGeometry:
    """The open gripper beside an object (m unless noted; see the module docstring)."""

    finger_gap: float = 0.013  # object side to the open pad's inner face
    finger_thickness: float = 0.012  # pad thickness across the fingers
    finger_half_width: float = 0.01  # pad half width along the pads
    finger_reach_below_top: float = 0.044  # lowest finger tip below the object's top
    max_grasp_width: float = 0.078  # widest object across the fingers
    hand_half_across: float = 0.095  # hand box half length along the closing direction
    hand_half_along: float = 0.025  # hand box half width along the pads
    hand_above_tips: float = 0.0514  # hand box bottom above the finger tips
    wrist_radius: float = 0.045  # radius of the wrist capsule above the hand box
    wrist_above_tips: float = 0.1484  # its lowest sphere's centre above the finger tips
    clearance: float = 0.004  # a point nearer than this to the pads or the hand box blocks
    # them (the executor's path_clearance for its arm)
    cloud_error_fingers: float = 0.001  # sideways growth of the pads' regions, in the
    # planner's check, for a neighbour's surface beyond its cloud
    cloud_error_hand: float = 0.002  # the same for the hand box and the wrist
    raise_steps: tuple = (0.01, 0.02)  # raised grasps: tips this much above the lowest
    min_contact: float = 0.02  # vertical pad contact a raised grasp keeps
    table_clearance: float = 0.004  # finger tips stay this far above the table
    grasp_axes: int = 4  # closing directions considered per object, narrowest first (4:
    # all that `axis_separation` 40 deg leaves in [0, 180), as many as the executor finds)
    axis_separation: float = 40.0  # deg, least angle between two considered axes
    grasp_directions: int = 36  # closing directions sampled over [0, 180) deg
    refine_steps: int = 24  # golden-section steps refining each sampled width minimum
    width_band: float = 0.003  # points this close to an extreme count as touching it
    end_grip_elongation: float = 1.5  # longer than this x the narrowest width: elongated
    # (its rounded ends are not gripped; inf: the rule is off)
    flat_end_fraction: float = 0.5  # an end is flat when its extreme points span this
    # fraction of the narrowest width along the pads (a box's end; a capsule's cap is not)

    @classmethod
    def from_plan_config(cls, config) -> "HandGeometry":
        """The geometry of a planner config: its `hand` section (PlanConfig.hand is a
        HandGeometry, the one the executor shares)."""
        return config.hand

    @property
    def finger_reach(self) -> float:
        """Outer face of an open pad beyond the object's side (m)."""
        return self.finger_gap + self.finger_thickness

    @property
    def highest_tip_below_top(self) -> float:
        """Finger tips of the highest grasp tried on an object tall enough that the table
        does not raise its grasps, below its top (m; `grasp_tips` for any object)."""
        return max(self.min_contact, self.finger_reach_below_top - max((0.0, *self.raise_steps)))


def grasp_tips(geometry, top, table):
    """(lowest, levels, highest): the finger-tip heights (m) of the grasps tried on an
    object whose top is at `top` on a table at `table` (floats, numpy or jax arrays of one
    shape; jax in, jax out).

    lowest: `finger_reach_below_top` below the top, but `table_clearance` above the table;
    levels [..., L]: the lowest, raised by each of `raise_steps`, and the tall object's
    highest (`highest_tip_below_top` below the top), each kept within [lowest, ceiling],
    ceiling being `min_contact` below the top (or the lowest, if that is higher); highest:
    the highest level, where the planner checks the hand (raising it only clears it).
    A short object (under `finger_reach_below_top + table_clearance`) is gripped higher
    on its side than a tall one: its tips stand on the table's limit, not the reach's.
    """
    g = as_geometry(geometry)
    xp = jnp if isinstance(top, jax.Array) or isinstance(table, jax.Array) else np
    top, table = xp.asarray(top), xp.asarray(table)
    lowest = xp.maximum(table + g.table_clearance, top - g.finger_reach_below_top)
    ceiling = xp.maximum(lowest, top - g.min_contact)
    levels = xp.stack([lowest + r for r in (0.0, *g.raise_steps)]
                      + [top - g.highest_tip_below_top + 0.0 * lowest], -1)
    levels = xp.clip(levels, lowest[..., None], ceiling[..., None])
    return lowest, levels, levels.max(-1)


def as_geometry(config) -> HandGeometry:
    """`config` itself if a HandGeometry, else a PlanConfig's `hand` section."""
    return config if isinstance(config, HandGeometry) else HandGeometry.from_plan_config(config)


@struct.dataclass
class GraspFrames:
    """The grasp axes of N objects (A per object), world xy (m)."""

    across: jax.Array  # f32[N,A,2] unit closing direction of the fingers
    along: jax.Array  # f32[N,A,2] unit direction along the pads (across turned +90 deg)
    centre: jax.Array  # f32[N,A,2] grasp centre (see the module docstring)
    half_width: jax.Array  # f32[N,A] half the object's width across the fingers
    contact_z: jax.Array  # f32[N,A] mean height of the points touching the pads
    top: jax.Array  # f32[N] highest point
    tip_z: jax.Array  # f32[N] lowest finger tip height
    found: jax.Array  # bool[N,A] real axes (a width minimum, not by rounded ends)
    usable: jax.Array  # bool[N,A] real axes the open fingers can take


def _widths(points, dirs):
    """f32[..., D] extent of points f32[..., P, 2] along unit directions dirs f32[..., D, 2]."""
    proj = jnp.einsum("...pk,...dk->...dp", points, dirs)
    return proj.max(-1) - proj.min(-1)


def _unit(angle):
    """f32[..., 2] unit vectors at angles f32[...] (rad) from +x."""
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)


def _extreme_sides(geometry: HandGeometry, xy, dirs):
    """Of points xy f32[...,P,2] within `width_band` of either extreme along the unit
    directions dirs f32[...,D,2]: (f32[...,D,2] lowest, f32[...,D,2] highest coordinate
    along the pads of the two sides' points, f32[...,D,P] every point's coordinate along
    the pads)."""
    perp = jnp.stack([-dirs[..., 1], dirs[..., 0]], -1)
    p = jnp.einsum("...pk,...dk->...dp", xy, dirs)
    q = jnp.einsum("...pk,...dk->...dp", xy, perp)
    lows, highs = [], []
    for extreme in (p.max(-1, keepdims=True), p.min(-1, keepdims=True)):
        near = jnp.abs(p - extreme) < geometry.width_band
        highs.append(jnp.where(near, q, -jnp.inf).max(-1))
        lows.append(jnp.where(near, q, jnp.inf).min(-1))
    return jnp.stack(lows, -1), jnp.stack(highs, -1), q


def _pad_centre(geometry: HandGeometry, xy, across):
    """f32[...,A] where the pads centre along themselves: the cloud's mean there (so the
    object's weight hangs below the pads' axis and does not turn it in the grip), kept
    within the stretch where both sides' extreme points lie (the pads touch the object
    where it is widest); the middle of the two sides' stretches when they do not overlap."""
    low, high, q = _extreme_sides(geometry, xy, across)
    lo, hi = low.max(-1), high.min(-1)
    middle = 0.5 * (0.5 * (low + high)).sum(-1)
    return jnp.where(lo <= hi, jnp.clip(q.mean(-1), lo, hi), middle)


def grasp_frames(geometry, points: jax.Array, num_axes: int | None = None) -> GraspFrames:
    """The grasp axes of every object's cloud points f32[N,P,3] (world, m).

    geometry: a HandGeometry (or a PlanConfig, whose `hand` it is); num_axes:
    A, axes per object (default geometry.grasp_axes). Axes that do not exist (fewer
    minima), are wider than `max_grasp_width` or grip rounded ends are not `usable`.
    """
    g = as_geometry(geometry)
    num_dirs, num_axes = g.grasp_directions, g.grasp_axes if num_axes is None else num_axes
    mean = points.mean(-2, keepdims=True)
    xy = (points - mean)[..., :2]  # centred: float32 keeps sub-micron widths
    angle = jnp.arange(num_dirs) * (np.pi / num_dirs)
    dirs = _unit(angle)  # [D,2]
    width = _widths(xy, jnp.broadcast_to(dirs, (*xy.shape[:-2], num_dirs, 2)))  # [N,D]
    local_min = (width <= jnp.roll(width, 1, -1)) & (width <= jnp.roll(width, -1, -1))
    narrow = jnp.argmin(width, -1)  # [N]
    narrowest = jnp.take_along_axis(width, narrow[:, None], -1)[:, 0]
    long_axis = _unit(angle[narrow] + 0.5 * np.pi)  # [N,2]
    length = jnp.einsum("npk,nk->np", xy, long_axis)
    elongated = jnp.ptp(length, -1) >= g.end_grip_elongation * narrowest  # [N]
    low, high, _ = _extreme_sides(g, xy, jnp.broadcast_to(dirs, (*xy.shape[:-2], num_dirs, 2)))
    span = (high - low).min(-1)  # [N,D] the narrower side's stretch along the pads
    rounded = (elongated[:, None] & (jnp.abs(dirs @ long_axis.T).T >= np.sqrt(0.5))
               & (span < g.flat_end_fraction * narrowest[:, None]))  # [N,D]
    near = jnp.abs(dirs @ dirs.T) > np.cos(np.deg2rad(g.axis_separation))  # [D,D]

    def take_narrowest(taken, _):
        masked = jnp.where(taken | ~local_min | rounded, jnp.inf, width)
        best = jnp.argmin(masked, -1)  # [N]
        real = jnp.isfinite(jnp.take_along_axis(masked, best[:, None], -1)[:, 0])
        return taken | near[best], (best, real)

    taken0 = jnp.zeros(width.shape, bool)
    _, (best, real) = jax.lax.scan(take_narrowest, taken0, None, length=num_axes)
    best, real = best.T, real.T  # [N,A]
    theta = _refine(xy, angle[best], np.pi / num_dirs, g.refine_steps)  # [N,A]
    across = _unit(theta)  # [N,A,2]
    along = jnp.stack([-across[..., 1], across[..., 0]], -1)
    pa = jnp.einsum("npk,nak->nap", xy, across)
    mid_b = _pad_centre(g, xy, across)
    mid_a = 0.5 * (pa.max(-1) + pa.min(-1))
    half = 0.5 * (pa.max(-1) - pa.min(-1))
    touching = ((jnp.abs(pa - pa.max(-1, keepdims=True)) < g.width_band)
                | (jnp.abs(pa - pa.min(-1, keepdims=True)) < g.width_band))
    contact_z = ((touching * points[:, None, :, 2]).sum(-1)
                 / jnp.maximum(touching.sum(-1), 1))
    top = points[..., 2].max(-1)
    return GraspFrames(
        across=across, along=along,
        centre=across * mid_a[..., None] + along * mid_b[..., None] + mean[:, None, 0, :2],
        half_width=half, contact_z=contact_z, top=top,
        tip_z=top - g.finger_reach_below_top, found=real,
        usable=real & (2.0 * half <= g.max_grasp_width),
    )


def _refine(xy, theta, step: float, iterations: int):
    """f32[N,A] the angle of least width within +-step of theta f32[N,A] (golden-section
    search; the width of a convex footprint is unimodal near a sampled minimum)."""
    lo, hi = theta - step, theta + step

    def width_at(t):
        return _widths(xy[:, None], _unit(t)[..., None, :])[..., 0]  # [N,A]

    def body(_, bounds):
        lo, hi = bounds
        a = hi - _GOLDEN * (hi - lo)
        b = lo + _GOLDEN * (hi - lo)
        left = width_at(a) <= width_at(b)
        return jnp.where(left, lo, a), jnp.where(left, b, hi)

    lo, hi = jax.lax.fori_loop(0, iterations, body, (lo, hi))
    best = 0.5 * (lo + hi)
    return jnp.where(width_at(best) <= width_at(theta), best, theta)


def hand_blocked(geometry, gap):
    """bool[...]: grasps whose clearance `gap` f32[...] (`hand_clearance`, m) blocks them."""
    return gap <= as_geometry(geometry).clearance


def hand_clearance(geometry, across, along, centre, half_width, tip_z, points, weight,
                   cloud_error: bool = False):
    """f32[..., A]: least distance (m) from the open hand of each grasp axis to the points
    f32[Q,3] with weight True (bool[..., Q] broadcastable, e.g. other objects'); 0 when a
    point lies in a finger pad, the hand box or the wrist, inf when no point counts.

    across, along f32[..., A, 2] (or [A,2]) grasp axes centred at centre f32[..., A, 2],
    half_width f32[..., A] of the object, finger tips at tip_z f32[..., A] (m; each
    broadcastable). The regions
    (module docstring) reach up without end: the column the hand descends through.
    cloud_error: grow them sideways by `cloud_error_fingers` and `cloud_error_hand` (the
    planner's check, whose points are camera clouds; module docstring).
    """
    g = as_geometry(geometry)
    grow_fingers = g.cloud_error_fingers if cloud_error else 0.0
    grow_hand = g.cloud_error_hand if cloud_error else 0.0
    xy = points[:, :2]
    s = jnp.abs(jnp.einsum("...ak,qk->...aq", across, xy) - (centre * across).sum(-1)[..., None])
    t = jnp.abs(jnp.einsum("...ak,qk->...aq", along, xy) - (centre * along).sum(-1)[..., None])
    below = tip_z[..., None] - points[:, 2]  # [..., A, Q] tips above the point

    def gap(ds, dt, dz, grow):
        return jnp.sqrt(jnp.maximum(ds - grow, 0.0) ** 2 + jnp.maximum(dt - grow, 0.0) ** 2
                        + jnp.maximum(dz, 0.0) ** 2)

    fingers = gap(s - (half_width + g.finger_reach)[..., None], t - g.finger_half_width, below,
                  grow_fingers)
    hand = gap(s - g.hand_half_across, t - g.hand_half_along, below + g.hand_above_tips,
               grow_hand)
    wrist = jnp.maximum(gap(s, t, below + g.wrist_above_tips, grow_hand) - g.wrist_radius, 0.0)
    dist = jnp.minimum(jnp.minimum(fingers, hand), wrist)
    return jnp.where(weight[..., None, :], dist, jnp.inf).min(-1)
