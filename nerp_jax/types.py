"""Data contracts shared by every layer: fixed-shape, padded pytrees.

`N` is the maximum number of objects (padded) and `P` the number of points per object;
both are static so that everything jits and vmaps. Units are metres, world frame, z up.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


# Points within this height below an object's highest point form its top surface (m).
TOP_BAND_M = 0.004


def cloud_centroids(points, mask, top_band: float = TOP_BAND_M) -> jnp.ndarray:
    """f32[..., N, 3] reference point of each object cloud: x, y the mean of its top surface
    (points within `top_band` m of its highest point), z the mean of all its points.

    An overhead depth camera sees an object's top surface the same wherever it stands but
    a different part of its sides (perspective), so the mean of the whole cloud moves with
    the object's place in the image. On 8-object test scenes at 128x96 pixels, the move
    read off two observations (target minus current) was off the true one by 6.6 mm on
    average with whole-cloud means and by 1.3 mm with top-surface means (98 % within 4 mm).

    Args:
      points: f32[..., N, P, 3] (m); mask: bool[..., N]; padding slots give zeros.
    """
    points = jnp.asarray(points, jnp.float32)
    z = points[..., 2]
    top = (z >= z.max(axis=-1, keepdims=True) - top_band).astype(jnp.float32)  # >= 1 point
    xy = jnp.sum(points[..., :2] * top[..., None], axis=-2) / jnp.sum(top, -1, keepdims=True)
    centroid = jnp.concatenate([xy, z.mean(axis=-1, keepdims=True)], axis=-1)
    return jnp.where(jnp.asarray(mask)[..., None], centroid, 0.0)


@struct.dataclass
class Observation:
    """Segmented per-object point clouds of one scene.

    Attributes:
      points: f32[N, P, 3] points of each object (metres, world frame, z up).
      colors: f32[N, P, 3] RGB of each point in [0, 1].
      mask: bool[N] True for real objects, False for padding slots.
    """

    points: jnp.ndarray
    colors: jnp.ndarray
    mask: jnp.ndarray

    @property
    def num_slots(self) -> int:
        """N, the padded object capacity."""
        return self.points.shape[-3]

    @property
    def num_points(self) -> int:
        """P, points per object."""
        return self.points.shape[-2]

    def centroids(self) -> jnp.ndarray:
        """f32[N, 3] reference point of each object (`cloud_centroids`; zeros for padding)."""
        return cloud_centroids(self.points, self.mask)

    def permute(self, perm: jnp.ndarray) -> "Observation":
        """Reorder objects so that new slot k holds old slot perm[k]."""
        return Observation(
            points=jnp.take(self.points, perm, axis=-3),
            colors=jnp.take(self.colors, perm, axis=-3),
            mask=jnp.take(self.mask, perm, axis=-1),
        )


def make_observation(points, colors=None, mask=None) -> Observation:
    """Builds an Observation from array-likes (host side, no validation of values).

    Args:
      points: [N, P, 3] metres.
      colors: [N, P, 3] in [0, 1]; grey when None.
      mask: bool[N]; all True when None.
    """
    points = np.asarray(points, dtype=np.float32)
    if colors is None:
        colors = np.full_like(points, 0.5)
    if mask is None:
        mask = np.ones(points.shape[:-2], dtype=bool)
    return Observation(
        points=jnp.asarray(points),
        colors=jnp.asarray(np.asarray(colors, dtype=np.float32)),
        mask=jnp.asarray(np.asarray(mask, dtype=bool)),
    )


@struct.dataclass
class PlanResult:
    """One planned action. Batched results carry a leading problem axis on every field."""

    object: jax.Array  # int32[]: slot of `current` to move; -1 when done
    delta: jax.Array  # f32[3]: translation to apply to it (m); zeros if done/no candidate
    placement_points: jax.Array  # f32[K,3]: candidate placements (moved centroids, m)
    placement_mask: jax.Array  # bool[K]: which placement slots are real
    cost_map: jax.Array  # f32[K]: distance of each placement to p_best (m); inf on padding
    predicted_error: jax.Array  # f32[]: imagined error where the chosen rollout scored best (m)
    no_free_candidate: jax.Array  # bool[]: no rollout found a collision-free first move
    done: jax.Array  # bool[]: every object already within goal_tolerance of its target
    target_order: jax.Array  # int32[N]: perm with target.permute(perm) aligned to current
    rollout_errors: jax.Array  # f32[R]: score of each rollout, error plus step costs (m; inf: invalid first step)
    outside_workspace: jax.Array  # bool[]: a valid cloud sticks out of the workspace (a warning)
