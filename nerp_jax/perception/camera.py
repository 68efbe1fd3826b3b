"""Camera geometry of an RGB-D frame: depth units, intrinsics, the optical-frame pose.

Conventions (those of OpenCV, ROS `CameraInfo` and Open3D):

- Pixel (u, v) is column u, row v, counted from the top-left pixel, whose centre is at
  (0, 0). K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] maps a point (x, y, z) of the optical
  frame to pixel (fx x / z + cx, fy y / z + cy).
- Depth is the z coordinate of the point in the optical frame (metres), what RealSense,
  Kinect and Open3D call depth, not the length of the ray.
- The optical frame: z forward (along the viewing direction), x right, y down in the
  image. `pose` is the 4x4 camera-to-world transform of that frame: world = R @ cam + t.

From Open3D: a `PinholeCameraParameters.extrinsic` is world-to-camera in the same optical
frame, so `pose = np.linalg.inv(extrinsic)` (`pose_from_extrinsic`). From ROS: the TF of
`<camera>_color_optical_frame` in the world frame is the pose itself; a `*_link` frame (x
forward, z up) is not the optical frame. A MuJoCo camera looks along its -z with y up:
pose = [[R_mj @ diag(1, -1, -1), pos], [0, 0, 0, 1]].
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

RIGID_TOLERANCE = 1e-4  # |R^T R - I| and |det R - 1| allowed in a pose (rounding of stored poses)


def intrinsics_matrix(intrinsics) -> np.ndarray:
    """f64[3,3] K from a 3x3 matrix or (fx, fy, cx, cy) in pixels.

    ValueError (naming K) if it is neither, not finite, not of the pinhole form (last row
    0 0 1, no skew beyond rounding) or singular (fx or fy zero or negative).
    """
    k = np.asarray(intrinsics, np.float64)
    if k.shape == (4,):
        fx, fy, cx, cy = k
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if k.shape != (3, 3):
        raise ValueError(f"K must be 3x3 (or fx, fy, cx, cy), got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise ValueError("K has NaN or inf entries")
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or abs(k[1, 0]) > 1e-9:
        raise ValueError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}")
    if abs(np.linalg.det(k)) < 1e-9 or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f"K is singular or has a focal length <= 0: fx={k[0, 0]}, fy={k[1, 1]}")
    return k


def checked_pose(pose) -> np.ndarray:
    """f64[4,4] camera-to-world pose, ValueError (naming the pose) unless it is a rigid
    transform: shape 4x4, finite, last row 0 0 0 1, R orthonormal with det +1."""
    t = np.asarray(pose, np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"pose must be a 4x4 camera-to-world transform, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("pose has NaN or inf entries")
    r = t[:3, :3]
    if (not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=RIGID_TOLERANCE)
            or np.abs(r.T @ r - np.eye(3)).max() > RIGID_TOLERANCE
            or abs(np.linalg.det(r) - 1.0) > RIGID_TOLERANCE):
        raise ValueError("pose is not a rigid transform (rotation must be orthonormal with "
                         "det +1, last row 0 0 0 1)")
    return t


def pose_from_extrinsic(extrinsic) -> np.ndarray:
    """f64[4,4] camera-to-world pose from Open3D's world-to-camera `extrinsic` (the
    inverse of a rigid transform, computed exactly as [R^T, -R^T t])."""
    e = checked_pose(extrinsic)
    pose = np.eye(4)
    pose[:3, :3] = e[:3, :3].T
    pose[:3, 3] = -e[:3, :3].T @ e[:3, 3]
    return pose


def depth_metres(depth, depth_scale: float | None = None) -> np.ndarray:
    """f32[H,W] depth in metres, 0 where invalid (0, NaN, inf or negative).

    depth: float metres (`depth_scale` None or 1), or an integer image (uint16 from a
    RealSense or Kinect) with its `depth_scale` in metres per unit, required: 0.001 for
    millimetres (D400 series, Kinect), 0.00025 for the L515's quarter millimetres.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be an [H, W] image, got shape {d.shape}")
    if np.issubdtype(d.dtype, np.integer):
        if depth_scale is None:
            raise ValueError(f"an integer depth image ({d.dtype}) needs depth_scale "
                             "(metres per unit, e.g. 0.001 for mm, 0.00025 for the L515)")
    elif not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"depth must be float metres or an integer image, got {d.dtype}")
    scale = 1.0 if depth_scale is None else float(depth_scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"depth_scale must be a positive number of metres, got {depth_scale!r}")
    metres = d.astype(np.float64) * scale
    return np.where(np.isfinite(metres) & (metres > 0), metres, 0.0).astype(np.float32)


def backproject(depth, k, pose) -> jnp.ndarray:
    """f32[H*W, 3] world points of every pixel, row-major (jittable).

    Args:
      depth: f32[H,W] optical-frame z (m; an invalid pixel's 0 gives the camera origin,
        so mask invalid pixels separately); k: f[3,3] intrinsics; pose: f[4,4]
        camera-to-world in the optical frame.
    """
    depth = jnp.asarray(depth, jnp.float32)
    k, pose = jnp.asarray(k, jnp.float32), jnp.asarray(pose, jnp.float32)
    h, w = depth.shape
    v, u = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32),
                        indexing="ij")
    z = depth.reshape(-1)
    y_n = (v.reshape(-1) - k[1, 2]) / k[1, 1]  # normalised image coordinates
    x_n = (u.reshape(-1) - k[0, 2] - k[0, 1] * y_n) / k[0, 0]
    cam = jnp.stack([x_n * z, y_n * z, z], axis=-1)
    return cam @ pose[:3, :3].T + pose[:3, 3]
