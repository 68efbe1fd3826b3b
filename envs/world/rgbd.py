"""Simulated RGB-D frames: depth, instance labels and colour images of the overhead camera.

The same pixel rays as `envs.world.camera` (one per pixel, C MuJoCo `mj_multiRay`, the
Panda and the objects' collision parts transparent), returned as images in the
conventions of `nerp_jax.perception` (OpenCV/ROS): depth is the optical-frame z in metres
(0 where a ray hits nothing), K the pinhole intrinsics with pixel centres at integer
coordinates, `pose` the camera-to-world transform of the optical frame (z forward, x
right, y down). Labels are 0 for the table, the floor and empty space and k + 1 for
object k of the problem. Colours are each hit geom's material (or geom) RGB, without
shading. No OpenGL is involved.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from envs.world import camera
from envs.world.scene import Scene, build_scene, object_qpos

# MuJoCo cameras look along their -z with y up; the optical frame looks along +z, y down.
MUJOCO_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])
L515_DEPTH_SCALE = 0.00025  # m per unit of a RealSense L515's uint16 depth


class RGBDFrame(NamedTuple):
    """One rendered frame (H, W: the camera config's height and width)."""

    depth: np.ndarray  # f32[H,W] optical-frame z (m), 0 where nothing was hit
    labels: np.ndarray  # int32[H,W] 0 table/floor/nothing, k + 1 object k
    rgb: np.ndarray  # uint8[H,W,3] colour of the hit geom (0 where nothing was hit)
    intrinsics: np.ndarray  # f64[3,3] K (pixels)
    pose: np.ndarray  # f64[4,4] camera-to-world, optical frame


def intrinsics(config: camera.CameraConfig, fovy_deg: float) -> np.ndarray:
    """f64[3,3] K of the simulated camera (square pixels, principal point at the centre)."""
    f = (config.height / 2) / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, config.width / 2 - 0.5], [0.0, f, config.height / 2 - 0.5],
                     [0.0, 0.0, 1.0]])


def _geom_rgb(model: mujoco.MjModel) -> np.ndarray:
    """uint8[ngeom + 1, 3] each geom's material RGB (its own rgba without a material);
    the last row (no hit) black."""
    rgba = np.where((model.geom_matid >= 0)[:, None],
                    model.mat_rgba[np.maximum(model.geom_matid, 0)], model.geom_rgba)
    return np.concatenate([np.round(rgba[:, :3] * 255), [[0, 0, 0]]]).astype(np.uint8)


def render_rgbd(scene: Scene, positions, config: camera.CameraConfig = camera.CameraConfig()
                ) -> RGBDFrame:
    """The overhead camera's RGB-D frame of the objects at `positions` f[n,3] (bottom
    centres, world m). The camera's noise fields are not applied (see
    `nerp_jax.perception.noise` for a model of depth and segmentation errors)."""
    if not isinstance(scene, Scene):
        raise ValueError(f"render_rgbd needs a Scene, got {type(scene).__name__}")
    positions = np.asarray(positions, np.float64)
    if positions.shape != (scene.num_objects, 3) or not np.all(np.isfinite(positions)):
        raise ValueError(f"positions must be finite with shape ({scene.num_objects}, 3), "
                         f"got {positions.shape}")
    model, data, cam, dirs_cam, groups, geom_slot = camera._c_ray_setup(scene, config)
    data.qpos[:] = object_qpos(scene, positions)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    rotation = data.cam_xmat[cam].reshape(3, 3)
    dirs = np.ascontiguousarray(dirs_cam @ rotation.T)
    n_rays = len(dirs)
    geom, dist = np.zeros(n_rays, np.int32), np.zeros(n_rays)
    mujoco.mj_multiRay(model, data, data.cam_xpos[cam], dirs.ravel(), groups, 1, -1, geom,
                       dist, None, n_rays, np.inf)
    hit = geom >= 0
    depth = np.where(hit, dist * -dirs_cam[:, 2], 0.0)  # ray length -> optical z
    labels = np.where(hit, geom_slot[np.maximum(geom, 0)] + 1, 0)
    rgb = _geom_rgb(model)[np.where(hit, geom, model.ngeom)]
    pose = np.eye(4)
    pose[:3, :3] = rotation @ MUJOCO_TO_OPTICAL
    pose[:3, 3] = data.cam_xpos[cam]
    shape = (config.height, config.width)
    return RGBDFrame(depth.reshape(shape).astype(np.float32),
                     labels.reshape(shape).astype(np.int32), rgb.reshape(shape + (3,)),
                     intrinsics(config, model.cam_fovy[cam]), pose)


def save_example(path: str, problem, config: camera.CameraConfig = camera.CameraConfig(),
                 edge_margin: float = 0.0) -> dict:
    """Writes `problem`'s current (start) and target (goal) frames to a compressed .npz
    as a RealSense L515 would give them (uint16 depth in 0.25 mm units, uint8 labels and
    RGB, K, the optical-frame pose) with the table's usable extent (`workspace` f32[4],
    m, the table less `edge_margin`); returns the arrays."""
    scene = build_scene(problem)
    arrays = {"depth_scale": np.float64(L515_DEPTH_SCALE)}
    for name, positions in (("current", problem.start_pos), ("target", problem.goal_pos)):
        frame = render_rgbd(scene, positions, config)
        arrays[f"{name}_depth"] = np.round(frame.depth / L515_DEPTH_SCALE).astype(np.uint16)
        arrays[f"{name}_labels"] = frame.labels.astype(np.uint8)
        arrays[f"{name}_rgb"] = frame.rgb
        arrays["K"], arrays["pose"] = frame.intrinsics, frame.pose
    lo = np.asarray(problem.table_center) - problem.table_half_extents + edge_margin
    hi = np.asarray(problem.table_center) + problem.table_half_extents - edge_margin
    arrays["workspace"] = np.array([lo[0], hi[0], lo[1], hi[1]], np.float32)
    np.savez_compressed(path, **arrays)
    return arrays
