"""Host-side input validation shared by `plan` and the model-free baselines.

Everything here runs in plain numpy before any jitted code, so a bad input fails fast
with a ValueError that names the problem instead of turning into NaN inside XLA.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nerp_jax.types import Observation

# A valid object whose points all lie within this distance (m) of each other is empty:
# a segment with no real points (for example an all-zero fill for a lost mask) or a
# single point.
MIN_OBJECT_EXTENT = 1e-6
# Largest accepted |coordinate| (m) of a valid object's point. Objects anywhere within
# this of the world origin are planned for (far off the table is still a valid, finite
# plan); beyond it float32 sums and covariances overflow and the networks return NaN.
MAX_COORDINATE = 1e4


def _as_numpy(name: str, value) -> np.ndarray:
    try:
        return np.asarray(value)
    except Exception as err:  # noqa: BLE001 - any conversion failure is a bad input
        raise ValueError(f"{name} cannot be converted to an array: {err}") from err


def _check_one(name: str, obs: Observation, batch_ndim: int) -> tuple[np.ndarray, ...]:
    """Checks one Observation (with `batch_ndim` leading batch axes); returns numpy arrays."""
    if not isinstance(obs, Observation):
        raise ValueError(f"{name} must be a nerp_jax.Observation, got {type(obs).__name__}")
    points = _as_numpy(f"{name}.points", obs.points)
    colors = _as_numpy(f"{name}.colors", obs.colors)
    mask = _as_numpy(f"{name}.mask", obs.mask)
    lead = "[batch, " if batch_ndim else "["
    if points.ndim != 3 + batch_ndim or points.shape[-1] != 3:
        raise ValueError(f"{name}.points must have shape {lead}N, P, 3], got {points.shape}")
    if colors.shape != points.shape:
        raise ValueError(
            f"{name}.colors must have the shape of {name}.points {points.shape}, got {colors.shape}"
        )
    if mask.shape != points.shape[:-2]:
        raise ValueError(f"{name}.mask must have shape {points.shape[:-2]}, got {mask.shape}")
    if not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"{name}.points must be floating point, got dtype {points.dtype}")
    if not np.issubdtype(colors.dtype, np.floating):
        raise ValueError(f"{name}.colors must be floating point, got dtype {colors.dtype}")
    if mask.dtype != np.bool_:
        raise ValueError(f"{name}.mask must be bool, got dtype {mask.dtype}")
    if points.shape[-2] < 1:
        raise ValueError(f"{name} has P = 0 points per object")
    valid_points = points[mask]  # [V, P, 3] over all batch entries
    if not np.all(np.isfinite(valid_points)):
        raise ValueError(f"{name}.points has NaN or inf in a valid object")
    valid_colors = colors[mask]
    if not np.all(np.isfinite(valid_colors)):
        raise ValueError(f"{name}.colors has NaN or inf in a valid object")
    if valid_colors.size and (valid_colors.min() < 0.0 or valid_colors.max() > 1.0):
        raise ValueError(f"{name}.colors must lie in [0, 1]")
    if valid_points.size and np.abs(valid_points).max() > MAX_COORDINATE:
        raise ValueError(
            f"{name}.points has a coordinate beyond {MAX_COORDINATE:g} m from the origin in a "
            "valid object (world frame in metres expected)"
        )
    counts = mask.reshape(mask.shape[:batch_ndim] + (-1,)).sum(-1)
    if np.any(counts == 0):
        raise ValueError(f"{name} has no valid objects (mask is all False)")
    extent = np.ptp(np.where(mask[..., None, None], points, 0.0), axis=-2).max(-1)  # [..., N]
    empty = mask & (extent < MIN_OBJECT_EXTENT)
    if np.any(empty):
        slot = np.argwhere(empty)[0].tolist()
        raise ValueError(
            f"{name} object at index {slot} is empty (all its points coincide, e.g. a "
            "single point)"
        )
    return points, colors, mask


def check_observation_pair(
    current: Observation,
    target: Observation,
    max_objects: int,
    aligned: bool,
    batched: bool = False,
) -> tuple[Observation, Observation]:
    """Validates a (current, target) pair for planning and returns float32 copies.

    Args:
      current, target: Observations with points f32[N, P, 3] (f32[M, N, P, 3] if batched).
      max_objects: the largest N the planner accepts.
      aligned: True if slot k of target must already be object k of current (then the
        masks must agree); False if alignment happens later (then only counts must agree).
      batched: whether both carry a leading batch axis M.

    Returns:
      (current, target) with float32 points/colors, bool masks, and padding slots'
      points and colours zeroed so that nothing in padding can leak into the result.

    Raises:
      ValueError naming the problem: wrong type, shape or dtype, NaN/inf, colours outside
      [0, 1], a point beyond MAX_COORDINATE m, no valid object, an empty or single-point
      object, N > max_objects, different shapes or
      object counts between current and target, or (aligned) different masks.
    """
    batch_ndim = 1 if batched else 0
    cur = _check_one("current", current, batch_ndim)
    tgt = _check_one("target", target, batch_ndim)
    if cur[0].shape != tgt[0].shape:
        raise ValueError(
            f"current and target must have the same shape, got points {cur[0].shape} "
            f"and {tgt[0].shape}"
        )
    if batched and cur[0].shape[0] < 1:
        raise ValueError("batched inputs need at least one problem (batch size is 0)")
    num_slots = cur[0].shape[-3]
    if num_slots > max_objects:
        raise ValueError(
            f"observation has N = {num_slots} object slots, more than the configured "
            f"max_objects = {max_objects}"
        )
    cur_count = cur[2].sum(-1)
    tgt_count = tgt[2].sum(-1)
    if np.any(cur_count != tgt_count):
        raise ValueError(
            f"current and target have different object counts: {cur_count.tolist()} vs "
            f"{tgt_count.tolist()}"
        )
    if aligned and np.any(cur[2] != tgt[2]):
        raise ValueError(
            "aligned inputs need identical masks in current and target (slot k is object k)"
        )
    return _clean(*cur), _clean(*tgt)


def _clean(points: np.ndarray, colors: np.ndarray, mask: np.ndarray) -> Observation:
    keep = mask[..., None, None]
    return Observation(
        points=jnp.asarray(np.where(keep, points, 0.0).astype(np.float32)),
        colors=jnp.asarray(np.where(keep, colors, 0.0).astype(np.float32)),
        mask=jnp.asarray(mask),
    )


def check_key(key, batch_size: int | None = None) -> jax.Array:
    """Validates a PRNG key (typed key or raw uint32[2]); with batch_size, a batch of keys.

    Returns the key unchanged (a jax array). Raises ValueError if it is not a key of the
    expected batch shape.
    """
    if isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        shape = key.shape
    else:
        raw = _as_numpy("key", key)
        if raw.dtype != np.uint32 or raw.ndim < 1 or raw.shape[-1] != 2:
            raise ValueError(
                "key must be a jax PRNG key (jax.random.key or jax.random.PRNGKey), got "
                f"dtype {raw.dtype} shape {raw.shape}"
            )
        shape = raw.shape[:-1]
        key = jnp.asarray(raw)
    want = () if batch_size is None else (batch_size,)
    if tuple(shape) != want:
        raise ValueError(f"key batch shape must be {want}, got {tuple(shape)}")
    return key


def check_params(params, required: tuple[str, ...] = ("core", "collision")) -> None:
    """Checks that params is a dict holding the `required` network trees, all finite."""
    if not isinstance(params, dict) or not set(required) <= set(params):
        got = sorted(params) if isinstance(params, dict) else type(params).__name__
        raise ValueError(f"params must be a dict with {list(required)} trees, got {got}")
    if not bool(_all_finite(params)):
        raise ValueError("params contain NaN or inf")


@jax.jit
def _all_finite(tree) -> jax.Array:
    """bool[] True when every floating leaf of tree is finite (reduced on device)."""
    flags = [
        jnp.all(jnp.isfinite(leaf))
        for leaf in jax.tree_util.tree_leaves(tree)
        if jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.inexact)
    ]
    return jnp.all(jnp.stack(flags)) if flags else jnp.bool_(True)


def check_horizon(horizon, max_horizon: int) -> int:
    """Returns horizon as int in [1, max_horizon], or 0 for None (use the config's rule)."""
    if horizon is None:
        return 0
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
        raise ValueError(f"horizon must be an int or None, got {type(horizon).__name__}")
    if not 1 <= int(horizon) <= max_horizon:
        raise ValueError(f"horizon must lie in [1, {max_horizon}], got {horizon}")
    return int(horizon)


def check_horizons(horizon, batch_size: int, max_horizon: int) -> list[int]:
    """Per-problem horizons for a batch: None, one int for all, or `batch_size` ints."""
    if horizon is None or isinstance(horizon, (int, np.integer)):
        return [check_horizon(horizon, max_horizon)] * batch_size
    values = _as_numpy("horizon", horizon)
    if values.shape != (batch_size,) or not np.issubdtype(values.dtype, np.integer):
        raise ValueError(
            f"horizon must be None, an int or {batch_size} ints, got shape {values.shape} "
            f"dtype {values.dtype}"
        )
    return [check_horizon(int(v), max_horizon) for v in values]


def check_avoid(avoid, num_slots: int, batch_size: int | None = None) -> np.ndarray:
    """Objects the first action must not move: None (none) or bool[N] (bool[M, N] for a
    batch of M problems), slots of the current observation. Returns the bool array."""
    want = (num_slots,) if batch_size is None else (batch_size, num_slots)
    if avoid is None:
        return np.zeros(want, bool)
    values = _as_numpy("avoid", avoid)
    if values.shape != want or values.dtype != np.bool_:
        raise ValueError(f"avoid must be None or bool{list(want)} (slots of current), got "
                         f"dtype {values.dtype} shape {values.shape}")
    return values
