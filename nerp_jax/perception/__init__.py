"""RGB-D front end: a segmented depth frame in, the planner's `Observation` out.

    obs, report = perceive(depth, K, pose, labels, rgb, depth_scale=0.001)

Pure NumPy/JAX (no MuJoCo): `camera` (depth units, intrinsics, the optical-frame pose),
`segments` (the jitted core: slots, table removal, mask cleaning, sampling to P points),
`frame` (`perceive` with its input checks, `plan_frames`), `fusion` (a burst of frames
of a static scene fused), `reconcile` (current and
target frames with different object counts) and `noise` (a seeded model of segmentation
errors). docs/perception.md shows a frame planned end to end.
"""

from nerp_jax.perception.camera import (backproject, checked_pose, depth_metres,
                                        intrinsics_matrix, pose_from_extrinsic)
from nerp_jax.perception.fusion import fuse_frames
from nerp_jax.perception.frame import FramePlan, perceive, plan_frames
from nerp_jax.perception.noise import LEVELS, SegmentationNoise, corrupt, noise_level
from nerp_jax.perception.reconcile import ReconcileConfig, Reconciled, reconcile
from nerp_jax.perception.segments import PerceptionConfig, PerceptionReport, segment_frame

__all__ = [
    "FramePlan", "LEVELS", "PerceptionConfig", "PerceptionReport", "ReconcileConfig",
    "Reconciled", "SegmentationNoise", "backproject", "checked_pose", "corrupt",
    "depth_metres", "fuse_frames", "intrinsics_matrix", "noise_level", "perceive", "plan_frames",
    "pose_from_extrinsic", "reconcile", "segment_frame",
]
