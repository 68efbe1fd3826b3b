"""Data contracts shared by every layer: fixed-shape, padded pytrees.

`N` is the maximum number of objects (padded) and `P` the number of points per object;
both are static so that everything jits and vmaps. Units are metres, world frame, z up.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct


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
        """f32[N, 3] mean point of each object (zeros for padding slots)."""
        c = jnp.mean(self.points, axis=-2)
        return jnp.where(self.mask[..., None], c, 0.0)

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
