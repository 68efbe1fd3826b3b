"""Reachability verifiers of settled candidates: can the Panda pick the moved object?

The settle (envs.physics.settle) does not decide reachability itself: its callers pass a
`Reachability`, a function of a `ReachQuery` (the Panda's base, the objects, the
candidates) to bool[B]. `TopDownReach` is the Panda's: the top-down grasp and pre-grasp
poses above the moved object have IK solutions (envs.world.kinematics) at its current
position and at its placement.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs.sim.precision import float32_matmuls
from envs.world import kinematics


@dataclass(frozen=True)
class ReachQuery:
    """B candidates of one scene of n objects, as a reachability verifier sees them."""

    base_pos: np.ndarray  # f64[3] Panda base position (world, m)
    base_rot: np.ndarray  # f64[3,3] Panda base orientation (world)
    heights: np.ndarray  # f64[n] object heights (m)
    yaw: np.ndarray  # f64[n] object yaws (world, rad)
    current: np.ndarray  # f64[n,3] bottom centres before the move (world, m)
    positions: np.ndarray  # f64[B,n,3] requested bottom centres per candidate (world, m)
    moved: np.ndarray  # int32[B] the moved object per candidate (-1: none)


Reachability = Callable[[ReachQuery], np.ndarray]  # ReachQuery -> bool[B] reachable


@jax.jit
@float32_matmuls
def reach_grasps(pos, height, yaw, base_pos, base_rot, grasp_depth, approach_height):
    """bool[M]: top-down grasp and pre-grasp above each object are reachable.

    pos f[M,3] bottom-centre (world, m), height f[M] (m), yaw f[M] (world, rad).
    """
    grasp_z = height - jnp.minimum(grasp_depth, 0.5 * height)
    up = jnp.array([0.0, 0.0, 1.0], jnp.float32)
    grasp = pos + grasp_z[:, None] * up
    targets = jnp.stack([grasp, grasp + approach_height * up], axis=1)  # [M, 2, 3]
    local = (targets - base_pos) @ base_rot  # world -> base frame, row vectors
    local_yaw = yaw - jnp.arctan2(base_rot[1, 0], base_rot[0, 0])
    ok = jax.vmap(
        lambda t, y: jax.vmap(lambda p: kinematics.reachable_top_down(p, y))(t)
    )(local, local_yaw)
    return jnp.all(ok, axis=1)


@dataclass(frozen=True)
class TopDownReach:
    """The Panda reaches top-down above the moved object, before and after the move."""

    grasp_depth: float = 0.02  # TCP this far below the object's top, capped at half its height (m)
    approach_height: float = 0.10  # pre-grasp TCP height above the grasp point (m)

    def __call__(self, query: ReachQuery) -> np.ndarray:
        """bool[B]: every candidate without a moved object, or whose moved object is
        reachable at its current position and at its placement."""
        moved = np.asarray(query.moved)
        if not np.any(moved >= 0):
            return np.ones(len(moved), bool)
        f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
        args = tuple(f32(a) for a in (query.base_pos, query.base_rot, self.grasp_depth,
                                      self.approach_height))
        yaw = np.asarray(query.yaw, np.float64)
        start_ok = np.asarray(reach_grasps(f32(query.current), f32(query.heights), f32(yaw),
                                           *args))
        obj = np.maximum(moved, 0)
        rows = np.arange(len(moved))
        place_ok = np.asarray(reach_grasps(f32(query.positions[rows, obj]),
                                           f32(query.heights[obj]), f32(yaw[obj]), *args))
        return (moved < 0) | (start_ok[obj] & place_ok)
