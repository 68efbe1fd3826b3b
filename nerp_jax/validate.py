"""Input checks shared by `plan`, `plan_batch` and the model-free baselines.

Checks come in two kinds, so that the planner can be called eagerly and from inside a
user's `jax.jit`, `jax.vmap` or `lax.scan`:

- **Static** checks (types, shapes, dtypes, N <= max_objects) read only shapes and
  dtypes. They run at trace time and raise `ValueError` there, eagerly and under jit.
- **Value** checks (NaN/inf, colours outside [0, 1], coordinates beyond MAX_COORDINATE,
  no valid object, empty objects, different object counts, NaN params, a horizon out of
  range, a workspace with NaN or min >= max) are written once, for numpy and jax.numpy alike (`diagnose`). An eager call runs
  them on the host and raises `ValueError`. Traced code computes the same diagnosis on
  device and, only when something is wrong, a host callback raises the same message; the
  caller then sees `jax.errors.JaxRuntimeError` carrying the `ValueError` text. Either
  way no malformed input becomes an action.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nerp_jax import workspace as ws
from nerp_jax.types import Observation

# A valid object whose points all lie within this distance (m) of each other is empty:
# a segment with no real points (for example an all-zero fill for a lost mask) or a
# single point.
MIN_OBJECT_EXTENT = 1e-6
# Largest accepted |coordinate| (m) of a valid object's point. Objects anywhere within
# this of the world origin are planned for (far off the table is still a valid, finite
# plan); beyond it float32 sums and covariances overflow and the networks return NaN.
MAX_COORDINATE = 1e4
SIDES = ("current", "target")


def is_traced(*trees) -> bool:
    """True if any leaf of `trees` is a jax tracer (we are inside jit, vmap, scan, ...)."""
    leaves = jax.tree_util.tree_leaves(trees)
    return any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def _as_array(name: str, value, traced: bool):
    try:
        return jnp.asarray(value) if traced else np.asarray(value)
    except Exception as err:  # noqa: BLE001 - any conversion failure is a bad input
        raise ValueError(f"{name} cannot be converted to an array: {err}") from err


def _static_observation(name: str, obs, batch_ndim: int, traced: bool) -> Observation:
    """Type, shape and dtype checks of one Observation; returns it with array fields."""
    if not isinstance(obs, Observation):
        raise ValueError(f"{name} must be a nerp_jax.Observation, got {type(obs).__name__}")
    points = _as_array(f"{name}.points", obs.points, traced)
    colors = _as_array(f"{name}.colors", obs.colors, traced)
    mask = _as_array(f"{name}.mask", obs.mask, traced)
    lead = "[batch, " if batch_ndim else "["
    if points.ndim != 3 + batch_ndim or points.shape[-1] != 3:
        raise ValueError(f"{name}.points must have shape {lead}N, P, 3], got {points.shape}")
    if colors.shape != points.shape:
        raise ValueError(
            f"{name}.colors must have the shape of {name}.points {points.shape}, got {colors.shape}"
        )
    if mask.shape != points.shape[:-2]:
        raise ValueError(f"{name}.mask must have shape {points.shape[:-2]}, got {mask.shape}")
    if not jnp.issubdtype(points.dtype, jnp.floating):
        raise ValueError(f"{name}.points must be floating point, got dtype {points.dtype}")
    if not jnp.issubdtype(colors.dtype, jnp.floating):
        raise ValueError(f"{name}.colors must be floating point, got dtype {colors.dtype}")
    if mask.dtype != np.bool_:
        raise ValueError(f"{name}.mask must be bool, got dtype {mask.dtype}")
    if points.shape[-2] < 1:
        raise ValueError(f"{name} has P = 0 points per object")
    if points.shape[-2] == 1:
        raise ValueError(f"{name} has P = 1 point per object: every object is empty (all its "
                         "points coincide)")
    return Observation(points=points, colors=colors, mask=mask)


def check_pair_static(current, target, max_objects: int, batched: bool = False,
                      traced: bool = False) -> tuple[Observation, Observation]:
    """Static checks of a (current, target) pair; returns both with array fields.

    Raises ValueError naming the problem: not an Observation, a field that is no array,
    wrong shape or dtype, P = 0, different shapes, an empty batch, N > max_objects.
    """
    batch_ndim = 1 if batched else 0
    cur = _static_observation("current", current, batch_ndim, traced)
    tgt = _static_observation("target", target, batch_ndim, traced)
    if cur.points.shape != tgt.points.shape:
        raise ValueError(
            f"current and target must have the same shape, got points {cur.points.shape} "
            f"and {tgt.points.shape}"
        )
    if batched and cur.points.shape[0] < 1:
        raise ValueError("batched inputs need at least one problem (batch size is 0)")
    num_slots = cur.points.shape[-3]
    if num_slots > max_objects:
        raise ValueError(
            f"observation has N = {num_slots} object slots, more than the configured "
            f"max_objects = {max_objects}"
        )
    return cur, tgt


def diagnose(current: Observation, target: Observation, aligned: bool, xp=jnp) -> dict:
    """Value checks of a statically valid pair, in numpy (`xp=np`) or traced jax.numpy.

    Leading batch axes are allowed. Returns a dict of arrays: per side, bool[] flags
    `<side>_nonfinite_points`, `_nonfinite_colors`, `_color_range`, `_far`, `_no_objects`
    and the bool[..., N] map `<side>_empty`; the object counts int[...] of both sides;
    bool[] `count_mismatch`, and bool[] `mask_mismatch` (aligned inputs only). Every bool
    entry is a check that failed where it is True (callers may add more, e.g.
    `params_nonfinite`); `first_error` turns the first into a message.
    """
    out = {}
    for side, obs in zip(SIDES, (current, target)):
        valid = obs.mask[..., None, None]
        out[f"{side}_nonfinite_points"] = xp.any(valid & ~xp.isfinite(obs.points))
        out[f"{side}_nonfinite_colors"] = xp.any(valid & ~xp.isfinite(obs.colors))
        colors = xp.where(valid, obs.colors, 0.5)
        out[f"{side}_color_range"] = xp.any((colors < 0.0) | (colors > 1.0))
        out[f"{side}_far"] = xp.any(valid & (xp.abs(obs.points) > MAX_COORDINATE))
        out[f"{side}_count"] = obs.mask.sum(-1)
        out[f"{side}_no_objects"] = xp.any(out[f"{side}_count"] == 0)
        extent = xp.ptp(xp.where(valid, obs.points, 0.0), axis=-2).max(-1)  # [..., N]
        out[f"{side}_empty"] = obs.mask & (extent < MIN_OBJECT_EXTENT)
    out["count_mismatch"] = xp.any(out["current_count"] != out["target_count"])
    out["mask_mismatch"] = xp.any(current.mask != target.mask) if aligned else xp.bool_(False)
    return out


def first_error(diag: dict) -> str | None:
    """The message of the first failed check in a `diagnose` result (None: all passed)."""
    diag = {k: np.asarray(v) for k, v in diag.items()}
    for side in SIDES:
        if f"{side}_nonfinite_points" not in diag:  # a diagnosis of other inputs only
            continue
        if diag[f"{side}_nonfinite_points"]:
            return f"{side}.points has NaN or inf in a valid object"
        if diag[f"{side}_nonfinite_colors"]:
            return f"{side}.colors has NaN or inf in a valid object"
        if diag[f"{side}_color_range"]:
            return f"{side}.colors must lie in [0, 1]"
        if diag[f"{side}_far"]:
            return (f"{side}.points has a coordinate beyond {MAX_COORDINATE:g} m from the "
                    "origin in a valid object (world frame in metres expected)")
        if diag[f"{side}_no_objects"]:
            return f"{side} has no valid objects (mask is all False)"
        if diag[f"{side}_empty"].any():
            slot = np.argwhere(diag[f"{side}_empty"])[0].tolist()
            return (f"{side} object at index {slot} is empty (all its points coincide, e.g. "
                    "a single point)")
    if diag.get("count_mismatch", False):
        return (f"current and target have different object counts: "
                f"{np.atleast_1d(diag['current_count']).tolist()} vs "
                f"{np.atleast_1d(diag['target_count']).tolist()}")
    if diag.get("mask_mismatch", False):
        return "aligned inputs need identical masks in current and target (slot k is object k)"
    for name, message in (("params_nonfinite", "params contain NaN or inf"),
                          ("horizon_range", "horizon must lie in [1, {max}]"),
                          ("workspace_nonfinite", "workspace has NaN or inf"),
                          ("workspace_far", "workspace has a coordinate beyond "
                           f"{MAX_COORDINATE:g} m from the origin"),
                          ("workspace_order", "workspace must be (x_min, x_max, y_min, "
                           "y_max[, reach_min, reach_max]) with x_min < x_max, y_min < y_max "
                           "and 0 <= reach_min < reach_max (m)")):
        if name in diag and diag[name]:
            return message.format(max=int(diag.get("max_horizon", 0)))
    return None


def _raise_first_error(diag: dict) -> None:
    message = first_error(diag)
    if message is not None:
        raise ValueError(message)


def raise_on_device(diag: dict) -> None:
    """Traced code: raises `first_error(diag)` from a host callback when a check failed.

    The callback runs only when a flag is set (a `lax.cond`; under vmap it runs on every
    call with these few small arrays). The error reaches the caller as a
    `jax.errors.JaxRuntimeError` holding the ValueError's message.
    """
    bad = jnp.any(jnp.stack([jnp.any(v) for v in diag.values() if v.dtype == jnp.bool_]))
    jax.lax.cond(bad, lambda d: jax.debug.callback(_raise_first_error, d), lambda d: None,
                 diag)


def clean_padding(obs: Observation, xp=jnp) -> Observation:
    """float32 points/colours with padding slots zeroed, so padding cannot leak into plans."""
    keep = obs.mask[..., None, None]
    return Observation(points=xp.where(keep, obs.points, 0.0).astype(xp.float32),
                       colors=xp.where(keep, obs.colors, 0.0).astype(xp.float32),
                       mask=obs.mask)


def check_observation_pair(
    current: Observation,
    target: Observation,
    max_objects: int,
    aligned: bool,
    batched: bool = False,
) -> tuple[Observation, Observation]:
    """Validates a (current, target) pair on the host and returns float32 copies.

    Args:
      current, target: Observations with points f32[N, P, 3] (f32[M, N, P, 3] if batched).
      max_objects: the largest N the planner accepts.
      aligned: True if slot k of target must already be object k of current (then the
        masks must agree); False if alignment happens later (then only counts must agree).
      batched: whether both carry a leading batch axis M.

    Returns:
      (current, target) as jax arrays: float32 points/colors, bool masks, padding slots'
      points and colours zeroed.

    Raises:
      ValueError naming the problem (see `check_pair_static` and `diagnose`).
    """
    cur, tgt = check_pair_static(current, target, max_objects, batched)
    _raise_first_error(diagnose(cur, tgt, aligned, xp=np))
    return (jax.tree_util.tree_map(jnp.asarray, clean_padding(cur, np)),
            jax.tree_util.tree_map(jnp.asarray, clean_padding(tgt, np)))


def check_key(key, batch_size: int | None = None):
    """Validates a PRNG key (typed key or raw uint32[2]); with batch_size, a batch of keys.

    Trace-safe (reads only dtype and shape). Returns the key as a jax array. Raises
    ValueError if it is not a key of the expected batch shape.
    """
    if isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        shape = key.shape
    else:
        raw = _as_array("key", key, is_traced(key))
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


def check_params_static(params, required: tuple[str, ...] = ("core", "collision")) -> None:
    """Checks that params is a dict holding the `required` network trees (trace-safe)."""
    if not isinstance(params, dict) or not set(required) <= set(params):
        got = sorted(params) if isinstance(params, dict) else type(params).__name__
        raise ValueError(f"params must be a dict with {list(required)} trees, got {got}")


def check_params(params, required: tuple[str, ...] = ("core", "collision")) -> None:
    """Host check: `check_params_static` and every floating leaf finite."""
    check_params_static(params, required)
    if not bool(params_finite(params)):
        raise ValueError("params contain NaN or inf")


@jax.jit
def params_finite(tree) -> jax.Array:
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


def traced_horizon(horizon, batch_shape: tuple = ()):
    """A possibly traced horizon as int32[*batch_shape] (0: the config's rule).

    `horizon` is None or an integer scalar or array of shape `batch_shape`; dtype and
    shape are checked statically (ValueError). Its range is checked in the traced core
    (`diagnose`'s `horizon_range`): a value below 0 or above the scan length is an error.
    """
    if horizon is None:
        return jnp.zeros(batch_shape, jnp.int32)
    value = jnp.asarray(horizon)
    if value.shape not in ((), batch_shape) or not jnp.issubdtype(value.dtype, jnp.integer) \
            or value.dtype == jnp.bool_:
        raise ValueError(f"horizon must be None, an int or integer{list(batch_shape)}, got "
                         f"dtype {value.dtype} shape {value.shape}")
    return jnp.broadcast_to(value.astype(jnp.int32), batch_shape)


def check_horizons(horizon, batch_size: int, max_horizon: int) -> list[int]:
    """Per-problem horizons for a batch: None, one int for all, or `batch_size` ints."""
    if horizon is None or isinstance(horizon, (int, np.integer)):
        return [check_horizon(horizon, max_horizon)] * batch_size
    values = _as_array("horizon", horizon, False)
    if values.shape != (batch_size,) or not np.issubdtype(values.dtype, np.integer):
        raise ValueError(
            f"horizon must be None, an int or {batch_size} ints, got shape {values.shape} "
            f"dtype {values.dtype}"
        )
    return [check_horizon(int(v), max_horizon) for v in values]


def check_avoid(avoid, num_slots: int, batch_size: int | None = None):
    """Objects the first action must not move: None (none) or bool[N] (bool[M, N] for a
    batch of M problems), slots of the current observation. Trace-safe (shape and dtype
    only). Returns the bool array (numpy eagerly, jax when traced)."""
    want = (num_slots,) if batch_size is None else (batch_size, num_slots)
    if avoid is None:
        return np.zeros(want, bool)
    values = _as_array("avoid", avoid, is_traced(avoid))
    if values.shape != want or values.dtype != np.bool_:
        raise ValueError(f"avoid must be None or bool{list(want)} (slots of current), got "
                         f"dtype {values.dtype} shape {values.shape}")
    return values


def workspace_static(workspace, batch_size: int | None = None, traced: bool = False):
    """Static checks of a workspace: None, or (x_min, x_max, y_min, y_max) in metres,
    optionally followed by (reach_min, reach_max) (`nerp_jax.workspace`), as a real [4] or
    [6] array (for a batch of M problems [M, 4] or [M, 6], or one for all). Returns None
    or the float32 array of shape [6] ([M, 6]; numpy eagerly, jax when traced; a box
    alone gets the reach (0, FAR)); raises ValueError naming `workspace` on a wrong shape
    or dtype."""
    if workspace is None:
        return None
    values = _as_array("workspace", workspace, traced)
    wants = [(n,) if batch_size is None else (batch_size, n) for n in ws.SIZES]
    real = np.issubdtype(values.dtype, np.floating) or (
        np.issubdtype(values.dtype, np.integer) and values.dtype != np.bool_)
    if values.shape not in [(n,) for n in ws.SIZES] + wants or not real:
        raise ValueError(f"workspace must be None or a real array of shape "
                         f"{' or '.join(str(list(w)) for w in wants)} (x_min, x_max, y_min, "
                         f"y_max[, reach_min, reach_max] in m), got dtype {values.dtype} "
                         f"shape {values.shape}")
    xp = jnp if traced else np
    want = (6,) if batch_size is None else (batch_size, 6)
    return xp.broadcast_to(ws.full(values.astype(xp.float32)), want)


def diagnose_workspace(workspace, xp=jnp) -> dict:
    """Value checks of a statically valid workspace f32[..., 6] (None: none), in numpy
    or traced jax.numpy: bool[] `workspace_nonfinite`, `workspace_far` and
    `workspace_order` (a min not below its max, or a negative reach_min), True where the
    check failed."""
    if workspace is None:
        return {}
    finite = xp.isfinite(workspace)
    ordered = ((workspace[..., 0] < workspace[..., 1]) & (workspace[..., 2] < workspace[..., 3])
               & (workspace[..., 4] >= 0.0) & (workspace[..., 4] < workspace[..., 5]))
    return {"workspace_nonfinite": xp.any(~finite),
            "workspace_far": xp.any(finite & (xp.abs(workspace) > MAX_COORDINATE)),
            "workspace_order": xp.any(finite.all(-1) & ~ordered)}


def check_workspace(workspace, batch_size: int | None = None):
    """Host check of a workspace (`workspace_static` and `diagnose_workspace`); returns
    None or the float32 jax array [6] ([M, 6]). Raises ValueError naming it."""
    values = workspace_static(workspace, batch_size)
    if values is None:
        return None
    _raise_first_error(diagnose_workspace(values, xp=np))
    return jnp.asarray(values)
