"""`perceive`: one RGB-D frame with instance labels -> the planner's Observation.

The host-side checks (ValueError naming the input) run before anything is computed, then
the jitted core `segments.segment_frame` runs. A frame with no valid depth or no object
label gives an Observation with every slot masked (zeros, no NaN); `plan_frames` turns
such a frame into a clear "nothing to plan" answer instead of calling the planner.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nerp_jax.perception.camera import checked_pose, depth_metres, intrinsics_matrix
from nerp_jax.perception.segments import PerceptionConfig, PerceptionReport, segment_frame
from nerp_jax.types import Observation


def checked_labels(labels, shape, config: PerceptionConfig) -> np.ndarray:
    """int32[H,W] label image; ValueError if its shape differs from the depth's `shape`,
    it is not integer or an id lies outside 0..config.max_label."""
    lab = np.asarray(labels)
    if lab.shape != tuple(shape):
        raise ValueError(f"labels shape {lab.shape} does not match depth shape {tuple(shape)}")
    if not (np.issubdtype(lab.dtype, np.integer) or lab.dtype == np.bool_):
        raise ValueError(f"labels must be an integer image, got dtype {lab.dtype}")
    if lab.size and (lab.min() < 0 or lab.max() > config.max_label):
        bad = int(lab.min()) if lab.min() < 0 else int(lab.max())
        raise ValueError(f"label id {bad} out of range 0..{config.max_label} "
                         "(PerceptionConfig.max_label)")
    return lab.astype(np.int32)


def checked_rgb(rgb, shape) -> np.ndarray:
    """f32[H,W,3] colours in [0, 1] from uint8 or float [0, 1] RGB (grey when None)."""
    if rgb is None:
        return np.full(tuple(shape) + (3,), 0.5, np.float32)
    image = np.asarray(rgb)
    if image.shape != tuple(shape) + (3,):
        raise ValueError(f"rgb shape {image.shape} does not match depth shape {tuple(shape)} + (3,)")
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    image = image.astype(np.float32)
    if not (np.all(np.isfinite(image)) and image.min() >= 0 and image.max() <= 1):
        raise ValueError("a float rgb image must hold values in [0, 1]")
    return image


def perceive(depth, intrinsics, pose, labels, rgb=None, *, depth_scale: float | None = None,
             config: PerceptionConfig = PerceptionConfig(), key=None
             ) -> tuple[Observation, PerceptionReport]:
    """The Observation of one segmented RGB-D frame, and its per-object report.

    Args:
      depth: [H,W] float metres, or integer units with `depth_scale` (m per unit); 0,
        NaN and inf are invalid.
      intrinsics: K f[3,3] or (fx, fy, cx, cy), pixels.
      pose: f[4,4] camera-to-world in the optical frame (z forward, x right, y down; see
        `nerp_jax.perception.camera` for Open3D and ROS).
      labels: int[H,W] instance ids, 0 background; `config.background_ids` are background
        too (e.g. the table's id); ids in 0..config.max_label.
      rgb: [H,W,3] uint8 or float in [0, 1] (None: grey).
      config: PerceptionConfig (static: each distinct config compiles once).
      key: PRNG key of the table fit and the sampling (None: key 0).
    Returns:
      (Observation with N = config.max_objects slots of P = config.num_points world
      points in ascending label id order, PerceptionReport of numpy arrays).
    Raises:
      ValueError naming the bad input.
    """
    depth_m = depth_metres(depth, depth_scale)
    k = intrinsics_matrix(intrinsics)
    t = checked_pose(pose)
    lab = checked_labels(labels, depth_m.shape, config)
    colors = checked_rgb(rgb, depth_m.shape)
    key = jax.random.key(0) if key is None else key
    obs, report = segment_frame(jnp.asarray(depth_m), jnp.asarray(lab), jnp.asarray(colors),
                                jnp.asarray(k, jnp.float32), jnp.asarray(t, jnp.float32), key,
                                config)
    return obs, jax.tree.map(np.asarray, report)


class FramePlan(NamedTuple):
    """What `plan_frames` decided."""

    result: object  # PlanResult, or None when nothing was planned
    status: str  # "planned", or why not ("no object in the current frame", ...)
    current: Observation  # the current Observation planned from (counts reconciled)
    target: Observation  # the target Observation planned to (counts reconciled)


def plan_frames(params, current: Observation, target: Observation, key, config,
                workspace=None, reconcile_config=None) -> FramePlan:
    """`nerp_jax.plan` on two perceived frames, with their object counts reconciled.

    An empty frame (every slot masked) or counts that stay different after
    `reconcile.reconcile` answer a FramePlan with result None and the reason, never a
    NaN plan. `config`: a PlanConfig; `reconcile_config`: a ReconcileConfig (None: its
    defaults).
    """
    from nerp_jax.perception.reconcile import ReconcileConfig, reconcile
    from nerp_jax.planner import plan

    for name, obs in (("current", current), ("target", target)):
        if not np.any(np.asarray(obs.mask)):
            return FramePlan(None, f"no object in the {name} frame", current, target)
    out = reconcile(current, target, reconcile_config or ReconcileConfig())
    if out.status != "ok":
        return FramePlan(None, out.status, out.current, out.target)
    result = plan(params, out.current, out.target, key, config, workspace=workspace)
    return FramePlan(result, "planned", out.current, out.target)
