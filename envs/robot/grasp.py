"""Top-down grasps of one object from its point cloud, ranked by room for the hand.

The grasp axes are the planner's (nerp_jax.hand.grasp_frames with `ExecutorConfig.hand`):
closing directions at the cloud's width minima, narrowest first, not by a capsule's caps;
the fingers close through the middle of the extent, the pads where its two sides touch.
By default the cloud is the object's camera cloud (`ExecutorConfig.grasp_source`
"cloud"); "hull" takes the simulator's hull vertices (`object_points`, an oracle).

Heights per axis (`grasp_candidates`): the preferred TCP height, where the object is
widest across the fingers (horizontal contact normals, so a taper does not squeeze it out),
then the lowest and the raised ones of `HandGeometry.raise_steps` (those within 2 mm of
the preferred one left out, but never the highest: the one the planner's hand check
judges); never with finger tips below `HandGeometry.table_clearance` above the table nor
less than `min_contact` of pad on the object (`nerp_jax.hand.grasp_tips`, the rule the
planner's check reads). `grasp_clearance` scores every grasp at the pick and at every
placement by the least distance of its open hand (pads, hand box, their descent columns)
to the other objects' clouds, in one vectorised call: the executor drops those at 0
before any IK and tries the clearest first. An object wider than `max_grasp_width` cannot be grasped
("too_wide"); a cloud too thin for a grasp gives `NoGraspFromCloud`.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import ConvexHull

from envs.sim.batching import bucket_size
from envs.world import camera, panda
from envs.robot.config import ExecutorConfig
from nerp_jax import hand

# Inner face of a finger pad beyond its slide position (m): pad centre y - half width.
PAD_INNER_OFFSET = panda.FINGER_BOX[1][1] - panda.FINGER_BOX[0][1]
# Finger pad tip below the TCP (m): finger frame z + pad centre z + half height - TCP offset.
PAD_TIP_BELOW_TCP = (panda.FINGER_POS[2] + panda.FINGER_BOX[1][2] + panda.FINGER_BOX[0][2]
                     - panda.TCP_OFFSET)
MAX_GRIPPER_GAP = 2 * (panda.FINGER_RANGE[1] + PAD_INNER_OFFSET)  # fully open (m)


class NoGraspFromCloud(ValueError):
    """The object's cloud has too few distinct points or a degenerate footprint."""


@dataclass(frozen=True)
class Grasp:
    """A top-down grasp of one object (world frame)."""

    centre: np.ndarray  # f64[3] TCP at the grasp (m)
    yaw: float  # hand x axis angle (rad); the fingers close along (sin yaw, -cos yaw)
    width: float  # object width across the fingers (m)
    top: float  # highest point of the object (m)

    @property
    def across(self) -> np.ndarray:
        """f64[2] unit closing direction of the fingers."""
        return np.array([np.sin(self.yaw), -np.cos(self.yaw)])


def object_points(scene, positions, obj: int) -> np.ndarray:
    """f64[V,3] the hull vertices of object `obj` at `positions[obj]` (world, m)."""
    shape = scene.problem.shapes[obj]
    yaw = float(scene.problem.yaw[obj])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return shape.vertices @ rot.T + np.asarray(positions, np.float64)[obj]


_frames = jax.jit(hand.grasp_frames, static_argnums=(0, 2))


def checked_cloud(points, min_points: int = 3) -> np.ndarray:
    """f64[P,3] `points` if they can give a grasp: finite, at least `min_points` distinct
    ones, a footprint of non-zero area. Raises NoGraspFromCloud otherwise."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise NoGraspFromCloud(f"points must have shape (P, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise NoGraspFromCloud("points contain NaN or inf")
    distinct = np.unique(np.round(points, 6), axis=0)
    if len(distinct) < max(3, min_points):
        raise NoGraspFromCloud(f"{len(distinct)} distinct points, fewer than "
                               f"{max(3, min_points)}")
    try:
        ConvexHull(distinct[:, :2])
    except Exception as exc:  # qhull: collinear or repeated points
        raise NoGraspFromCloud("the object's points have a degenerate footprint") from exc
    return points


def grasp_candidates(points, table_height: float, config: ExecutorConfig = ExecutorConfig(),
                     max_axes: int = 3) -> list[Grasp]:
    """Top-down grasps of an object's point cloud: every axis (narrowest first) at its
    preferred height, then the other heights (module docstring).

    Args:
      points: f[P,3] points of the object (world, m; a partial cloud works).
      table_height: z of the surface it stands on (m).
      max_axes: at most this many closing directions.
    Raises:
      NoGraspFromCloud when the cloud is too thin for a grasp.
    """
    points = checked_cloud(points, config.min_cloud_points)
    g = config.hand
    size = bucket_size(len(points))
    padded = points[np.minimum(np.arange(size), len(points) - 1)]
    frames = jax.tree.map(lambda a: np.asarray(a[0], np.float64),
                          _frames(g, jnp.asarray(padded[None], jnp.float32), int(max_axes)))
    top = float(points[:, 2].max())
    # TCP heights: the lowest, the raised ones and the highest, where the planner checks
    # the hand (nerp_jax.hand.grasp_tips, the rule nerp_jax.hand_check reads)
    lowest, levels, _ = (np.asarray(a, np.float64) + PAD_TIP_BELOW_TCP
                         for a in hand.grasp_tips(g, top, float(table_height)))
    lowest = float(lowest)
    highest = max(lowest, top + PAD_TIP_BELOW_TCP - g.min_contact)
    levels = np.unique(np.round(levels, 6))
    per_axis = []
    for a in np.flatnonzero(frames.found):
        preferred = float(np.clip(frames.contact_z[a] - config.contact_above_tcp, lowest,
                                  min(highest, levels[-1])))
        # levels near the preferred one are left out, but the highest (the planner's) never
        heights = [preferred] + [float(z) for z in levels if abs(z - preferred) > 2e-3
                                 or z > preferred and z == levels[-1]]
        across = frames.across[a]
        yaw = float(np.arctan2(across[0], -across[1]))  # the hand y axis along `across`
        per_axis.append([Grasp(centre=np.array([*frames.centre[a], z]), yaw=yaw,
                               width=float(2.0 * frames.half_width[a]), top=top)
                         for z in heights])
    if not per_axis:
        raise NoGraspFromCloud("the cloud gives no grasp axis")
    depth = max(len(h) for h in per_axis)
    return [axis[level] for level in range(depth) for axis in per_axis if level < len(axis)]


def grasp_clearance(grasps: list[Grasp], obstacles, moves, config: ExecutorConfig
                    ) -> np.ndarray:
    """f64[M,G] least distance (m) of each grasp's open hand to the obstacle points
    f[Q,3] (other objects' clouds) after moving the object by moves f[M,3] (row 0 the
    zero move: the pick); 0: a point lies in a pad, the hand box or their columns; at most
    `HandGeometry.clearance`: blocked (nerp_jax.hand.hand_blocked); inf: no obstacle
    point. One vectorised call for all M x G."""
    moves = np.asarray(moves, np.float64)
    obstacles = np.asarray(obstacles, np.float64).reshape(-1, 3)
    if len(obstacles) == 0:
        return np.full((len(moves), len(grasps)), np.inf)
    across = np.stack([g.across for g in grasps])  # [G,2]
    along = np.stack([-across[:, 1], across[:, 0]], -1)
    centre = np.stack([g.centre for g in grasps])  # [G,3]
    half = np.array([0.5 * g.width for g in grasps])
    tip = centre[:, 2] - PAD_TIP_BELOW_TCP
    gap = hand.hand_clearance(
        config.hand, jnp.asarray(across, jnp.float32), jnp.asarray(along, jnp.float32),
        jnp.asarray(centre[None, :, :2] + moves[:, None, :2], jnp.float32),
        jnp.asarray(half, jnp.float32), jnp.asarray(tip[None] + moves[:, None, 2], jnp.float32),
        jnp.asarray(obstacles, jnp.float32), jnp.ones(len(obstacles), bool))
    return np.asarray(gap, np.float64)


def grasp_clouds(scene, positions, obj: int, config: ExecutorConfig, clouds=None,
                 cloud_mask=None, points=None):
    """(f64[P,3] the cloud the grasp is taken from, f64[Q,3] the other objects' points).

    grasp_source "cloud": the object's slot of `clouds` f[N>=n,P,3] (mask bool[N]; an
    invalid slot gives no points), by default the camera's view now (envs.world.camera,
    the loop's camera model); "hull": its hull vertices. The other objects' points are
    their valid cloud slots when `clouds` is given, else their hull vertices. `points`
    f[P,3] replaces the object's cloud.
    """
    n = scene.num_objects
    if clouds is None and config.grasp_source == "cloud":
        seen = camera.observe_c(scene, positions, np.random.default_rng(0))
        clouds, cloud_mask = np.asarray(seen.points), np.asarray(seen.mask)
    if clouds is not None:
        clouds = np.asarray(clouds, np.float64)[:n]
        mask = np.ones(n, bool) if cloud_mask is None else np.asarray(cloud_mask, bool)[:n]
        others = clouds[(np.arange(n) != obj) & mask].reshape(-1, 3)
    else:
        others = np.concatenate([object_points(scene, positions, j) for j in range(n)
                                 if j != obj] or [np.zeros((0, 3))])
    if points is None and config.grasp_source == "cloud":
        points = clouds[obj] if mask[obj] else np.zeros((0, 3))
    elif points is None:
        points = object_points(scene, positions, obj)
    return np.asarray(points, np.float64), others


def grasp_order(gap: np.ndarray, config: ExecutorConfig) -> np.ndarray:
    """int[K,G]: per placement, the grasps by decreasing clearance (capped at
    `comfort_clearance`, then in candidate order) from gap f[1+K,G] (`grasp_clearance`:
    row 0 the pick, row 1+k placement k); hopeless ones (clearance 0) last."""
    score = np.minimum(np.minimum(gap[:1], gap[1:]), config.comfort_clearance)  # [K,G]
    return np.argsort(-score, axis=1, kind="stable")


def plan_grasp(points, table_height: float, config: ExecutorConfig = ExecutorConfig()) -> Grasp:
    """The narrowest top-down grasp of an object's point cloud (see `grasp_candidates`)."""
    return grasp_candidates(points, table_height, config, max_axes=1)[0]


def finger_opening(width: float, config: ExecutorConfig) -> float:
    """Finger slide position (m, each finger) leaving `HandGeometry.finger_gap` beside an
    object `width` wide: no wider than needed, so the fingers meet fewer neighbours while
    opening at the release."""
    q = width / 2 + config.hand.finger_gap - PAD_INNER_OFFSET
    return float(np.clip(q, panda.FINGER_RANGE[0], panda.FINGER_RANGE[1]))
