"""Simulated depth camera: per-object segmented partial point clouds by MJX ray casting.

One ray per pixel of the scene's "overhead" camera is cast with `mjx.ray` (vmapped over
pixels, jitted); the geom id each ray hits is the instance segmentation (the stand-in for
an unknown-object segmenter). Hit points of object k are resampled to P points by
systematic sampling (P evenly spaced draws over its pixels from one random offset: each
pixel appears floor or ceil of P / pixels times, an evenly spread subset when there are
more than P), coloured with the object's rgba (plus optional noise) and put in slot k of an
`Observation` padded to `max_objects` (slot order = problem order; alignment shuffles
later).

Rays see each object's visual mesh: the convex collision parts of a multi-part object
(`envs.world.scene.PART_GEOM_GROUP`) are skipped.

Occlusion: an object with fewer than `min_pixels` visible pixels (fully hidden, out of
view, or all its pixels dropped) gets `mask[k] = False` and zero points/colours, exactly
like a padding slot; `observe_with_counts` also returns the visible pixel count per slot
so callers can tell "occluded" (count 0, k < n) from padding (k >= n).

By default the Panda is transparent to the camera (`see_robot=False`), as if each
observation were taken with the arm out of view; then object poses are computed directly
from their free-joint qpos (exact, no full kinematics pass). With `see_robot=True` the arm
occludes objects and its pixels are discarded (MJX kinematics runs; slower to compile).

Resolution: the scene frames the table for a 4:3 image (image up = world +x, right =
world -y). At the default 128x96 a pixel covers about 6-7 mm of table; over 24 objects
of 3 problems (8 objects each) an object showed 19 / 63 / 156 pixels (min / median /
max; top face plus some sides), so its P = 256 points repeat pixels. 64x48 gives about a
quarter of that; pixel counts scale with width * height. A non-4:3 image crops or
widens the view sideways (the vertical field of view is the camera's fovy).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.sim.cache import CACHE
from envs.sim.mjx_import import mjx
from envs.sim.precision import float32_matmuls
from envs.world.scene import PART_GEOM_GROUP, ROBOT_GEOM_GROUP, Scene
from nerp_jax.types import Observation


@dataclass(frozen=True)
class CameraConfig:
    """Image, pose and noise model of the simulated depth camera (metres)."""

    width: int = 128  # Image width (pixels); the scene frames the table for 4:3.
    height: int = 96  # Image height (pixels).
    camera_name: str = "overhead"  # Scene camera whose pose and fovy are used.
    position_jitter: float = 0.0  # Std of a random camera offset per observation (m).
    num_points: int = 256  # P, points per object after resampling.
    depth_noise_std: float = 0.0  # Std of Gaussian noise on each ray's depth (m).
    dropout_prob: float = 0.0  # Probability a pixel loses its segmentation label.
    color_noise_std: float = 0.0  # Std of Gaussian noise on each point's RGB.
    min_pixels: int = 1  # Fewer visible pixels than this -> slot invalid (mask False).
    see_robot: bool = False  # True: the Panda occludes objects; False: it is transparent.


def _validate(config: CameraConfig):
    if config.width < 2 or config.height < 2:
        raise ValueError(f"image size must be at least 2x2, got {config.width}x{config.height}")
    if config.num_points < 1 or config.min_pixels < 1:
        raise ValueError("num_points and min_pixels must be >= 1")
    for name in ("position_jitter", "depth_noise_std", "color_noise_std"):
        if not getattr(config, name) >= 0:
            raise ValueError(f"CameraConfig.{name} must be >= 0, got {getattr(config, name)}")
    if not 0.0 <= config.dropout_prob < 1.0:
        raise ValueError(f"dropout_prob must be in [0, 1), got {config.dropout_prob}")


def pixel_rays(config: CameraConfig, fovy_deg: float) -> np.ndarray:
    """f32[H*W, 3] unit ray directions in the camera frame (MuJoCo: looks along -z,
    x right, y up), row-major from the top-left pixel."""
    f = (config.height / 2) / np.tan(np.deg2rad(fovy_deg) / 2)
    col, row = np.meshgrid(np.arange(config.width), np.arange(config.height))
    dirs = np.stack([(col + 0.5 - config.width / 2) / f, -(row + 0.5 - config.height / 2) / f,
                     -np.ones_like(col, dtype=np.float64)], axis=-1).reshape(-1, 3)
    return (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)


def _quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """f[..., 3, 3] rotation of quaternions (w, x, y, z), normalised first."""
    w, x, y, z = jnp.moveaxis(q / jnp.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def make_observer(scene: Scene, config: CameraConfig = CameraConfig(),
                  max_objects: int | None = None) -> Callable:
    """Builds a jitted `fn(qpos f[nq], key) -> (Observation, pixel_counts int32[N])`.

    The returned function is pure (vmappable over qpos and key). N = max_objects
    (default scene.num_objects), P = config.num_points; points in world metres. Calls
    with the same (scene, config, max_objects) return the same compiled function.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"make_observer needs a Scene, got {type(scene).__name__}")
    _validate(config)
    max_objects = scene.num_objects if max_objects is None else int(max_objects)
    return CACHE.get_or_build("observer", (config, max_objects),
                              lambda: _build_observer(scene, config, max_objects), (scene,))


def _build_observer(scene: Scene, config: CameraConfig, max_objects: int) -> Callable:
    """Compiles the observer of `make_observer` (no cache)."""
    n = scene.num_objects
    if max_objects < n:
        raise ValueError(f"max_objects={max_objects} is smaller than the scene's {n} objects")
    m = scene.mj_model
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, config.camera_name)
    if cam < 0:
        raise ValueError(f"scene has no camera named {config.camera_name!r}")
    host = mujoco.MjData(m)
    host.qpos[:] = scene.home_qpos
    mujoco.mj_forward(m, host)
    if m.cam_bodyid[cam] != 0:
        raise ValueError(f"camera {config.camera_name!r} must be fixed to the world body")
    cam_pos = jnp.asarray(host.cam_xpos[cam], jnp.float32)
    dirs = jnp.asarray(pixel_rays(config, m.cam_fovy[cam]) @ host.cam_xmat[cam].reshape(3, 3).T)
    mx = mjx.put_model(m)
    d0 = mjx.put_data(m, host)
    geom_slot = np.full(m.ngeom, -1, np.int32)
    geom_slot[scene.obj_geom_ids] = np.arange(n)
    geom_slot = jnp.asarray(geom_slot)
    rgb = np.zeros((max_objects, 3), np.float32)
    rgb[:n] = [s.rgba[:3] for s in scene.problem.shapes]
    rgb = jnp.asarray(rgb)
    groups = tuple(int(g != PART_GEOM_GROUP and (config.see_robot or g != ROBOT_GEOM_GROUP))
                   for g in range(mujoco.mjNGROUP))
    body_geoms = jnp.asarray(scene.obj_geom_ids)
    geom_offset = jnp.asarray(m.geom_pos[scene.obj_geom_ids])
    geom_rot = _quat_to_mat(jnp.asarray(m.geom_quat[scene.obj_geom_ids]))
    qpos_idx = jnp.asarray(scene.obj_qpos_adr[:, None] + np.arange(7))

    def pose_data(qpos):
        if config.see_robot:
            return mjx.kinematics(mx, d0.replace(qpos=qpos))
        free = qpos[qpos_idx]  # [n, 7] position and quaternion of each free body.
        rot = _quat_to_mat(free[:, 3:])
        xpos = free[:, :3] + jnp.einsum("nij,nj->ni", rot, geom_offset)
        xmat = jnp.einsum("nij,njk->nik", rot, geom_rot).reshape(n, 9)
        return d0.replace(geom_xpos=d0.geom_xpos.at[body_geoms].set(xpos),
                          geom_xmat=d0.geom_xmat.at[body_geoms].set(xmat.reshape(n, 3, 3)))

    def observe_fn(qpos, key):
        k_cam, k_depth, k_drop, k_pick, k_rgb = jax.random.split(key, 5)
        data = pose_data(jnp.asarray(qpos, jnp.float32))
        origin = cam_pos + config.position_jitter * jax.random.normal(k_cam, (3,))
        dist, geom = jax.vmap(lambda v: mjx.ray(mx, data, origin, v, geomgroup=groups))(dirs)
        hit = (geom >= 0) & jnp.isfinite(dist)
        depth = jnp.where(hit, dist, 0.0)
        depth = depth + config.depth_noise_std * jax.random.normal(k_depth, depth.shape)
        points = origin + depth[:, None] * dirs
        label = jnp.where(hit, geom_slot[jnp.maximum(geom, 0)], -1)
        dropped = jax.random.uniform(k_drop, label.shape) < config.dropout_prob
        label = jnp.where(dropped, -1, label)

        def pick(slot, k):
            is_slot = (label == slot).astype(jnp.int32)
            cdf = jnp.cumsum(is_slot)
            count = cdf[-1]
            u = (jnp.arange(config.num_points) + jax.random.uniform(k)) / config.num_points \
                * count  # systematic resampling: every pixel drawn equally often (+-1)
            idx = jnp.clip(jnp.searchsorted(cdf, u, side="right"), 0, label.shape[0] - 1)
            return points[idx], count

        slots = jnp.arange(max_objects)
        pts, counts = jax.vmap(pick)(slots, jax.random.split(k_pick, max_objects))
        valid = counts >= config.min_pixels
        colors = rgb[:, None, :] + config.color_noise_std * jax.random.normal(
            k_rgb, (max_objects, config.num_points, 3))
        colors = jnp.clip(colors, 0.0, 1.0)
        obs = Observation(points=jnp.where(valid[:, None, None], pts, 0.0).astype(jnp.float32),
                          colors=jnp.where(valid[:, None, None], colors, 0.0).astype(jnp.float32),
                          mask=valid)
        return obs, counts.astype(jnp.int32)

    return jax.jit(float32_matmuls(observe_fn))


def _check_args(scene, qpos, key):
    if not isinstance(scene, Scene):
        raise ValueError(f"observe needs a Scene, got {type(scene).__name__}")
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.shape != (scene.mj_model.nq,) or not np.all(np.isfinite(qpos)):
        raise ValueError(f"qpos must be finite with shape ({scene.mj_model.nq},), got {qpos.shape}")
    key = jnp.asarray(key)
    if not (jnp.issubdtype(key.dtype, jax.dtypes.prng_key) or key.shape == (2,)):
        raise ValueError(f"key must be a jax PRNG key, got shape {key.shape}")
    return qpos, key


def observe_with_counts(scene: Scene, qpos, key, config: CameraConfig = CameraConfig(),
                        max_objects: int | None = None):
    """Like `observe`, also returning int32[N] visible pixel counts per slot."""
    qpos, key = _check_args(scene, qpos, key)
    return make_observer(scene, config, max_objects)(qpos, key)


def observe(scene: Scene, qpos, key, config: CameraConfig = CameraConfig(),
            max_objects: int | None = None) -> Observation:
    """Segmented partial clouds of every object as the overhead camera sees them.

    Args:
      scene: the scene (its "overhead" camera, or `config.camera_name`).
      qpos: f[nq] configuration to observe (e.g. `object_qpos(scene, positions)`).
      key: PRNG key for noise, dropout, jitter and point resampling.
      config: camera model; max_objects: N >= scene.num_objects (default n).
    Returns:
      Observation with points f32[N,P,3] (world, m), colors f32[N,P,3], mask bool[N];
      occluded objects and padding slots have mask False and zero points.
    """
    return observe_with_counts(scene, qpos, key, config, max_objects)[0]


def observe_c(scene: Scene, positions, rng: np.random.Generator,
              config: CameraConfig = CameraConfig(), max_objects: int | None = None,
              return_counts: bool = False, cast_all_rays: bool = False):
    """C MuJoCo twin of `observe` for an arrangement of the objects (no per-scene jit).

    Casts the same pixel rays as `observe` with `mujoco.mj_multiRay` (the Panda
    transparent) and applies the same depth-noise, dropout, jitter and colour models with
    numpy randomness, so it suits loops over many different scenes (data generation,
    closed-loop evaluation) where compiling `observe` per scene would dominate.

    Args:
      scene: the scene; positions: f[n,3] object bottom-centre positions (m, world).
      rng: numpy Generator for noise and point resampling.
      config: camera model (`see_robot` must be False); max_objects: N >= n (default n).
      return_counts: also return int32[N] visible pixel counts per slot.
      cast_all_rays: cast every pixel's ray, not only those that may reach an object's
        bounding sphere (`sphere_pixels`); the same observation, slower (a reference).
    Returns:
      Observation (points f32[N,P,3] world metres, colors f32[N,P,3], mask bool[N]);
      occluded objects and padding slots have mask False and zero points/colours.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"observe_c needs a Scene, got {type(scene).__name__}")
    _validate(config)
    if config.see_robot:
        raise ValueError("observe_c casts rays with the Panda transparent (see_robot=False)")
    n = scene.num_objects
    max_objects = n if max_objects is None else int(max_objects)
    if max_objects < n:
        raise ValueError(f"max_objects={max_objects} is smaller than the scene's {n} objects")
    positions = np.asarray(positions, np.float64)
    if positions.shape != (n, 3) or not np.all(np.isfinite(positions)):
        raise ValueError(f"positions must be finite with shape ({n}, 3), got {positions.shape}")
    model, data, cam, dirs_cam, groups, geom_slot = _c_ray_setup(scene, config)
    from envs.world.scene import object_qpos

    data.qpos[:] = object_qpos(scene, positions)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    rotation = data.cam_xmat[cam].reshape(3, 3)
    dirs = dirs_cam @ rotation.T
    origin = data.cam_xpos[cam] + config.position_jitter * rng.normal(size=3)
    num_rays = len(dirs)
    # Only rays that can reach an object are cast; the others can hit only the table or
    # nothing, which is labelled -1 either way.
    cast = np.arange(num_rays) if cast_all_rays else np.flatnonzero(sphere_pixels(
        config, model.cam_fovy[cam], origin, rotation,
        data.geom_xpos[scene.obj_geom_ids], model.geom_rbound[scene.obj_geom_ids]))
    geom, dist = np.full(num_rays, -1, np.int32), np.zeros(num_rays)
    if len(cast):
        geom_cast, dist_cast = np.zeros(len(cast), np.int32), np.zeros(len(cast))
        mujoco.mj_multiRay(model, data, origin, np.ascontiguousarray(dirs[cast]).ravel(),
                           groups, 1, -1, geom_cast, dist_cast, None, len(cast), np.inf)
        geom[cast], dist[cast] = geom_cast, dist_cast
    hit = geom >= 0
    depth = np.where(hit, dist, 0.0) + config.depth_noise_std * rng.normal(size=num_rays)
    label = np.where(hit, geom_slot[np.maximum(geom, 0)], -1)
    label[rng.random(num_rays) < config.dropout_prob] = -1
    p = config.num_points
    points = np.zeros((max_objects, p, 3), np.float32)
    colors = np.zeros((max_objects, p, 3), np.float32)
    counts = np.bincount(label[label >= 0], minlength=max_objects).astype(np.int32)
    mask = counts >= config.min_pixels
    for k in np.flatnonzero(mask):
        pixels = np.flatnonzero(label == k)
        rank = ((np.arange(p) + rng.random()) * len(pixels) / p).astype(np.int64)
        ray = pixels[np.minimum(rank, len(pixels) - 1)]  # as in `observe`
        points[k] = origin + depth[ray, None] * dirs[ray]
        rgb = np.asarray(scene.problem.shapes[k].rgba[:3], np.float32)
        colors[k] = np.clip(rgb + config.color_noise_std * rng.normal(size=(p, 3)), 0.0, 1.0)
    obs = Observation(points=points, colors=colors, mask=mask)
    return (obs, counts) if return_counts else obs


def sphere_pixels(config: CameraConfig, fovy_deg: float, origin, rotation, centres,
                  radii) -> np.ndarray:
    """bool[H*W] (row-major, as `pixel_rays`): pixels whose ray may hit a geom inside one
    of the bounding spheres `centres` f[G,3], `radii` f[G] (m, world), for a camera at
    `origin` f[3] with rotation `rotation` f[3,3] (camera-to-world columns).

    Each sphere's box projects to a convex region that holds the sphere's image; the
    pixels of its bounding rectangle, one pixel wider each side, are marked. A box reaching
    behind the image plane marks every pixel.
    """
    f = (config.height / 2) / np.tan(np.deg2rad(fovy_deg) / 2)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # [8,3]
    box = np.asarray(centres, np.float64)[:, None] + np.asarray(radii)[:, None, None] * corners
    local = (box - np.asarray(origin, np.float64)) @ np.asarray(rotation, np.float64)  # [G,8,3]
    mask = np.zeros((config.height, config.width), bool)
    if np.any(local[..., 2] > -1e-3):
        mask[:] = True
        return mask.ravel()
    col = local[..., 0] / -local[..., 2] * f + config.width / 2 - 0.5
    row = -local[..., 1] / -local[..., 2] * f + config.height / 2 - 0.5
    for c0, c1, r0, r1 in zip(np.floor(col.min(1)) - 1, np.ceil(col.max(1)) + 1,
                              np.floor(row.min(1)) - 1, np.ceil(row.max(1)) + 1):
        mask[max(int(r0), 0):max(int(r1) + 1, 0), max(int(c0), 0):max(int(c1) + 1, 0)] = True
    return mask.ravel()


def _c_ray_setup(scene: Scene, config: CameraConfig):
    """MjData, camera id, camera-frame rays, geom groups and geom -> slot map (cached in
    envs.sim.cache.CACHE while the scene lives)."""
    return CACHE.get_or_build("c_rays", config, lambda: _build_c_ray_setup(scene, config),
                              (scene,))


def _build_c_ray_setup(scene: Scene, config: CameraConfig):
    """The setup of `_c_ray_setup` (no cache)."""
    model = scene.mj_model
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, config.camera_name)
    if cam < 0:
        raise ValueError(f"scene has no camera named {config.camera_name!r}")
    groups = np.array([g not in (ROBOT_GEOM_GROUP, PART_GEOM_GROUP)
                       for g in range(mujoco.mjNGROUP)], np.uint8)
    geom_slot = np.full(model.ngeom, -1, np.int64)
    geom_slot[scene.obj_geom_ids] = np.arange(scene.num_objects)
    setup = (model, mujoco.MjData(model), cam,
             pixel_rays(config, model.cam_fovy[cam]).astype(np.float64), groups, geom_slot)
    return setup
