"""Top-down grasps of one object from its point cloud, and the finger opening for them.

From the object's cloud (world, m; by default the simulator's hull vertices,
`object_points`): closing directions along hull edge normals, narrowest first (rotating
calipers); the fingers close through the middle of the object's extent, at the height
where it is widest across the fingers (horizontal contact normals, so a taper does not
squeeze it out), finger tips above the table, the hand box above the object's top; raised
variants follow for tight spots. An elongated object is not gripped by rounded ends (a
capsule by its caps, where it dropped in transfer): `_rounded_end_grip`. An object wider than the open gripper (MAX_GRIPPER_GAP)
minus `finger_margin` each side cannot be grasped ("too_wide", envs.robot.executor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from envs.world import panda
from envs.robot.config import ExecutorConfig

# Inner face of a finger pad beyond its slide position (m): pad centre y - half width.
PAD_INNER_OFFSET = panda.FINGER_BOX[1][1] - panda.FINGER_BOX[0][1]
# Finger pad tip below the TCP (m): finger frame z + pad centre z + half height - TCP offset.
PAD_TIP_BELOW_TCP = (panda.FINGER_POS[2] + panda.FINGER_BOX[1][2] + panda.FINGER_BOX[0][2]
                     - panda.TCP_OFFSET)
MAX_GRIPPER_GAP = 2 * (panda.FINGER_RANGE[1] + PAD_INNER_OFFSET)  # fully open (m)


@dataclass(frozen=True)
class Grasp:
    """A top-down grasp of one object (world frame)."""

    centre: np.ndarray  # f64[3] TCP at the grasp (m)
    yaw: float  # hand x axis angle (rad); the fingers close along (sin yaw, -cos yaw)
    width: float  # object width across the fingers (m)
    top: float  # highest point of the object (m)


def object_points(scene, positions, obj: int) -> np.ndarray:
    """f64[V,3] the hull vertices of object `obj` at `positions[obj]` (world, m)."""
    shape = scene.problem.shapes[obj]
    yaw = float(scene.problem.yaw[obj])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return shape.vertices @ rot.T + np.asarray(positions, np.float64)[obj]


def grasp_candidates(points, table_height: float, config: ExecutorConfig = ExecutorConfig(),
                     max_axes: int = 3) -> list[Grasp]:
    """Top-down grasps of an object's point cloud, narrowest first.

    Args:
      points: f[P,3] points of the object (world, m; P >= 3, a partial cloud works).
      table_height: z of the surface it stands on (m).
      max_axes: at most this many closing directions (hull edge normals at least
        `axis_separation` apart, by increasing width).
    Returns:
      Grasps: the fingers close along the normal of a hull edge, centred on the object's
      extent along that normal and along the edge, at the height where the object is
      widest across the fingers (so contact normals are horizontal and nothing wedges it
      out), no lower than finger tips `pad_table_clearance` above the table and the hand
      box clear of the top, no higher than leaves `min_contact` of pad on the object.
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise ValueError(f"points must have shape (P >= 3, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points contain NaN or inf")
    xy = points[:, :2]
    try:
        hull = xy[ConvexHull(xy).vertices]
    except Exception as exc:  # qhull: collinear or repeated points
        raise ValueError("the object's points have a degenerate footprint") from exc
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    proj = hull @ normals.T  # [H, E]
    widths = proj.max(axis=0) - proj.min(axis=0)
    top = float(points[:, 2].max())
    # Lowest TCP: finger tips above the table and the hand box above the object's top.
    lowest = max(float(table_height) + PAD_TIP_BELOW_TCP + config.pad_table_clearance,
                 top - config.hand_clearance_below_top)
    highest = max(lowest, top + PAD_TIP_BELOW_TCP - config.min_contact)
    grasps, axes = [], []
    order = np.argsort(widths, kind="stable")
    narrow = normals[order[0]]
    for e in order:
        across = normals[e]
        if any(abs(float(across @ a)) > np.cos(np.deg2rad(config.axis_separation)) for a in axes):
            continue
        if _rounded_end_grip(points, hull, across, narrow, float(widths[order[0]]), config):
            continue
        axes.append(across)
        along = np.array([-across[1], across[0]])
        a, b = hull @ across, hull @ along
        centre = across * 0.5 * (a.max() + a.min()) + along * 0.5 * (b.max() + b.min())
        p = points[:, :2] @ across
        near = lambda x: np.abs(p - x) < config.width_band  # noqa: E731
        widest = 0.5 * (points[near(p.max()), 2].mean() + points[near(p.min()), 2].mean())
        tcp_z = float(np.clip(widest - config.contact_above_tcp, lowest, highest))
        # Fingers close along the hand y axis (sin yaw, -cos yaw): make it `across`.
        yaw = float(np.arctan2(across[0], -across[1]))
        grasps.append([Grasp(centre=np.array([centre[0], centre[1], z]), yaw=yaw,
                             width=float(widths[e]), top=top)
                       for z in _grasp_heights(tcp_z, top, config)])
        if len(grasps) == max_axes:
            break
    # Every axis at its preferred height first, then the raised fallbacks.
    return [g for level in range(len(config.raise_steps) + 1) for axis in grasps
            for g in axis[level:level + 1]]


def _rounded_end_grip(points, hull, across, narrow, width: float,
                      config: ExecutorConfig) -> bool:
    """Whether closing along `across` grips an elongated object by rounded ends.

    points f[P,3] the cloud, hull f[H,2] its footprint hull (m); across, narrow: unit xy
    closing directions, this one and the narrowest (`width` m wide). True when the object
    is at least `end_grip_elongation` times longer than `width` along its long axis
    (perpendicular to `narrow`), `across` lies within 45 deg of that axis, and on either
    side the points within `width_band` of the extreme span less than `flat_end_fraction`
    of `width` along the pads: the pads would pinch a cap, not a face.
    """
    long_axis = np.array([-narrow[1], narrow[0]])
    length = float(np.ptp(hull @ long_axis))
    if length < config.end_grip_elongation * width or abs(float(across @ long_axis)) < np.sqrt(0.5):
        return False
    p, q = points[:, :2] @ across, points[:, :2] @ np.array([-across[1], across[0]])
    spans = [np.ptp(q[np.abs(p - x) < config.width_band]) for x in (p.max(), p.min())]
    return min(spans) < config.flat_end_fraction * width


def _grasp_heights(tcp_z: float, top: float, config: ExecutorConfig) -> list[float]:
    """The preferred TCP height, then the raised ones that keep `min_contact` of pad."""
    cap = max(tcp_z, top + PAD_TIP_BELOW_TCP - config.min_contact)
    heights = [tcp_z]
    for dz in config.raise_steps:
        z = tcp_z + dz
        if z <= cap:
            heights.append(z)
    return heights


def plan_grasp(points, table_height: float, config: ExecutorConfig = ExecutorConfig()) -> Grasp:
    """The narrowest top-down grasp of an object's point cloud (see `grasp_candidates`)."""
    return grasp_candidates(points, table_height, config, max_axes=1)[0]


def finger_opening(width: float, config: ExecutorConfig) -> float:
    """Finger slide position (m, each finger) leaving `finger_margin` plus `open_extra`
    beside an object `width` wide: no wider than needed, so the fingers meet fewer
    neighbours while opening at the release."""
    q = width / 2 + config.finger_margin + config.open_extra - PAD_INNER_OFFSET
    return float(np.clip(q, panda.FINGER_RANGE[0], panda.FINGER_RANGE[1]))
