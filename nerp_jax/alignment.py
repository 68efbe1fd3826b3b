"""Object alignment: which target object is which current object.

The paper matches objects by L2 distance between ImageNet ResNet50 features of their RGB
crops and a Hungarian assignment. Pretrained weights are not part of this package, so
the default descriptor (`object_features`) is built from each segmented cloud and its
colours and is invariant to translation, which is what changes an object between the
current and the target scene (objects keep their yaw, and the descriptor's geometric part
is rotation invariant anyway). Pass `feature_fn` to use your own features (e.g. a ResNet
run on image crops): any function Observation -> f32[N, D].

Look-alikes. Identical objects (the same shape and colour) have descriptors that differ
only by noise, so a plain Hungarian assignment would pair them with target slots at
random, and a copy already standing on a copy's goal could be sent elsewhere. With
`lookalike_tolerance` > 0, `align` treats current objects whose descriptors lie within it
of each other as interchangeable: the cost of pairing current object i with target k is the
smallest feature distance of any of i's look-alikes (i included) to k, so all members of
a group tie exactly, and a small term (LOOKALIKE_TIE_BREAK per metre) of the distance
between i's centroid and k's breaks the tie: within a group, the matching is free and
picks the least total travel (a copy on a goal of its group keeps it). Any member may
fill a goal of its group; success on such problems is judged group-wise
(`eval.loop.metrics.displacement_stats`). It is off by default (0: the paper's matching,
strict identities). LOOKALIKE_TOLERANCE (0.1) suits the default descriptors on camera
clouds: it is below the closest pair of distinct objects measured in the paper's problems
(0.113 in 75 scenes of 5, 8 and 12 objects) and above most of the noise between copies of
one object (median 0.03, 95 % below 0.13). Without it, look-alikes are still matched
within their group (copies of different groups were 0.39 or more apart, copies of one
group 0.47 or less), by noise within it.

Input checks: shapes and dtypes always (ValueError). Called with concrete arrays (not
under jit or vmap), `align` and `object_features` also reject NaN/inf points or colours
of a valid object and points beyond `validate.MAX_COORDINATE` m, which would otherwise
give NaN features and an arbitrary matching; under tracing those values are not checked
(`plan` checks them before planning: on the host when called eagerly, on the device
under a user's trace).
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax

from nerp_jax.graph import check_observation, check_pair
from nerp_jax.types import Observation
from nerp_jax.validate import MAX_COORDINATE

COLOR_QUANTILES = (0.25, 0.5, 0.75)  # per-channel RGB quantiles in the descriptor
GEOMETRY_SCALE_M = 0.1  # geometric terms are in units of this length, so 1 cm = 0.1
LOOKALIKE_TOLERANCE = 0.1  # default descriptors closer than this: interchangeable objects
LOOKALIKE_TIE_BREAK = 1e-3  # cost per metre of centroid distance (breaks look-alike ties)

FeatureFn = Callable[[Observation], jnp.ndarray]


def _as_arrays(obs: Observation, name: str) -> Observation:
    """obs with every field an array (lists and tuples converted); ValueError otherwise."""
    if not isinstance(obs, Observation):
        raise ValueError(f"{name} must be an Observation, got {type(obs).__name__}")
    fields = {}
    for field in ("points", "colors", "mask"):
        value = getattr(obs, field)
        if not (hasattr(value, "ndim") and hasattr(value, "dtype")):
            try:
                value = np.asarray(value)
            except Exception as err:  # noqa: BLE001 - any conversion failure is a bad input
                raise ValueError(f"{name}.{field} cannot be converted to an array: {err}") from err
        fields[field] = value
    return Observation(**fields)


def _check_values(obs: Observation, name: str) -> None:
    """Value checks of a concrete observation (skipped for tracers under jit or vmap)."""
    if any(isinstance(x, jax.core.Tracer) for x in (obs.points, obs.colors, obs.mask)):
        return
    points, colors = np.asarray(obs.points), np.asarray(obs.colors)
    mask = np.asarray(obs.mask)
    for field, values in (("points", points), ("colors", colors)):
        if not (np.issubdtype(values.dtype, np.number) or values.dtype == np.bool_):
            raise ValueError(f"{name}.{field} must be numeric, got dtype {values.dtype}")
        if not np.all(np.isfinite(values[mask])):
            raise ValueError(f"{name}.{field} has NaN or inf in a valid object")
    valid = points[mask]
    if valid.size and np.abs(valid).max() > MAX_COORDINATE:
        raise ValueError(f"{name}.points has a coordinate beyond {MAX_COORDINATE:g} m from "
                         "the origin in a valid object (world frame in metres expected)")


def _checked(obs: Observation, name: str) -> Observation:
    obs = _as_arrays(obs, name)
    check_observation(obs, name)
    _check_values(obs, name)
    return obs


def object_features(obs: Observation) -> jnp.ndarray:
    """Default translation-invariant descriptor of each object.

    Per object: RGB mean (3) and quantiles 25/50/75 % (9); and, in units of
    GEOMETRY_SCALE_M, the sorted principal standard deviations of the cloud (3, rotation
    invariant), its vertical extent max z - min z (1) and the standard deviation of z (1).

    Args:
      obs: Observation, points f32[N,P,3] (m), colors f32[N,P,3] in [0,1], mask bool[N].

    Returns:
      f32[N, 17]; rows of padding slots are zeros. Raises ValueError on bad input (see
      the module docstring).
    """
    obs = _checked(obs, "obs")
    points = obs.points.astype(jnp.float32)
    colors = obs.colors.astype(jnp.float32)
    rgb_mean = colors.mean(axis=1)
    rgb_quantiles = jnp.quantile(colors, jnp.asarray(COLOR_QUANTILES), axis=1)  # [Q,N,3]
    rgb_quantiles = jnp.moveaxis(rgb_quantiles, 0, 1).reshape(points.shape[0], -1)
    centred = points - points.mean(axis=1, keepdims=True)
    cov = jnp.einsum("npi,npj->nij", centred, centred) / points.shape[1]
    principal_var = jnp.linalg.eigvalsh(cov)  # ascending
    principal_std = jnp.sqrt(jnp.maximum(principal_var, 0.0))
    z = points[..., 2]
    height = z.max(axis=1) - z.min(axis=1)
    z_std = centred[..., 2].std(axis=1)
    geometry = jnp.concatenate(
        [principal_std, height[:, None], z_std[:, None]], axis=-1
    ) / GEOMETRY_SCALE_M
    feats = jnp.concatenate([rgb_mean, rgb_quantiles, geometry], axis=-1)
    return jnp.where(obs.mask[:, None], feats, 0.0)


def feature_distances(current_features: jnp.ndarray, target_features: jnp.ndarray) -> jnp.ndarray:
    """L2 distances f32[N, N] between current rows [N,D] and target rows [N,D]."""
    diff = current_features[:, None, :] - target_features[None, :, :]
    sq = jnp.sum(diff * diff, axis=-1)
    return jnp.sqrt(jnp.maximum(sq, 0.0))


def assignment_cost(
    distances: jnp.ndarray, current_mask: jnp.ndarray, target_mask: jnp.ndarray
) -> jnp.ndarray:
    """Cost matrix f32[N,N] for the Hungarian step with padding rules.

    valid-valid: the feature distance; padding-padding: 0; valid-padding: a cost larger
    than any full assignment of valid pairs, so padding goes to padding and, when the
    counts differ, as few objects as possible are matched to padding.
    """
    distances = jnp.where(jnp.isfinite(distances), distances, 0.0)
    both = current_mask[:, None] & target_mask[None, :]
    neither = ~current_mask[:, None] & ~target_mask[None, :]
    n = distances.shape[0]
    mismatch = (n + 1.0) * (jnp.max(jnp.where(both, distances, 0.0)) + 1.0)
    return jnp.where(both, distances, jnp.where(neither, 0.0, mismatch))


def lookalike_distances(distances: jnp.ndarray, current_distances: jnp.ndarray,
                        current_mask: jnp.ndarray, tolerance: float) -> jnp.ndarray:
    """f32[N,N] distances with look-alikes interchangeable: entry (i, k) is the least
    `distances[j, k]` over current objects j within `tolerance` of i in
    `current_distances` f32[N,N] (i itself included), so look-alikes tie exactly."""
    near = (current_distances < tolerance) & current_mask[:, None] & current_mask[None, :]
    near = near | jnp.eye(distances.shape[0], dtype=bool)
    return jnp.min(jnp.where(near[:, :, None], distances[None, :, :], jnp.inf), axis=1)


def align(
    current: Observation, target: Observation, feature_fn: Optional[FeatureFn] = None,
    lookalike_tolerance: float = 0.0,
) -> jnp.ndarray:
    """Matches target objects to current objects (L2 feature distance + Hungarian), with
    look-alikes interchangeable (module docstring).

    Args:
      current, target: Observations with the same N (and P for the default features).
      feature_fn: Observation -> f32[N, D]; `object_features` when None.
      lookalike_tolerance: feature distance (in `feature_fn`'s units) below which two
        current objects are interchangeable; 0: off (strict identities, the paper's).

    Returns:
      perm int32[N] such that `target.permute(perm)` slot k is current slot k. Padding
      slots of current get padding slots of target when the valid counts agree (when
      they differ, as few objects as possible are matched to padding; an all-padding
      scene gives some permutation). Jittable (feature_fn static) and vmappable.
      Raises ValueError on bad input (see the module docstring).
    """
    current, target = _checked(current, "current"), _checked(target, "target")
    check_pair(current, target)
    feature_fn = object_features if feature_fn is None else feature_fn
    if not callable(feature_fn):
        raise ValueError(f"feature_fn must be callable, got {type(feature_fn).__name__}")
    cur_feats = feature_fn(current)
    tgt_feats = feature_fn(target)
    n = current.num_slots
    for name, feats in (("current", cur_feats), ("target", tgt_feats)):
        if feats.ndim != 2 or feats.shape[0] != n:
            raise ValueError(f"feature_fn({name}) must return shape [{n}, D], got {feats.shape}")
    if cur_feats.shape != tgt_feats.shape:
        raise ValueError(
            f"feature_fn gave different shapes {cur_feats.shape} and {tgt_feats.shape}"
        )
    if not lookalike_tolerance >= 0:
        raise ValueError(f"lookalike_tolerance must be >= 0, got {lookalike_tolerance!r}")
    distances = feature_distances(cur_feats, tgt_feats)
    if lookalike_tolerance > 0:
        distances = lookalike_distances(distances, feature_distances(cur_feats, cur_feats),
                                        current.mask, lookalike_tolerance)
        travel = jnp.linalg.norm(current.centroids()[:, None, :2]
                                 - target.centroids()[None, :, :2], axis=-1)
        distances = distances + LOOKALIKE_TIE_BREAK * travel
    cost = assignment_cost(distances, current.mask, target.mask)
    rows, cols = optax.assignment.hungarian_algorithm(cost)
    return jnp.zeros((n,), jnp.int32).at[rows].set(cols.astype(jnp.int32))

