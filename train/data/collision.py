"""Collision dataset for the collision net u_xi: object cloud pairs with exact labels.

Each item is one pair of objects resting on a table top (both bottoms on the plane
z = table height, each with its own random yaw): object A at a random spot of the
workspace, object B displaced from it along a random horizontal direction. The label is
the exact signed distance between the two convex meshes (MuJoCo's `mj_geomDistance`,
GJK outside and EPA penetration depth inside, negative when they interpenetrate);
`collides = distance < 0`.

Balance and near contact: each pair first draws whether it collides (probability
`collide_fraction`) and whether it is a near-contact case (`near_fraction`), then a
target signed distance in [-near_band, 0) / (0, near_band] for near cases, or in
[-far_band, -near_band) / (near_band, far_band] otherwise. The displacement that reaches
the target is found by bisection; this is exact because the signed distance of two
convex bodies is a convex function of their relative position, so along a ray it crosses
each level once. Deep targets a shape pair cannot reach fall back to a uniformly random
offset inside the contact range. The stored label is always the distance measured at
the final placement, never the target.

Clouds (decision): camera-like partial clouds by default, since the planner feeds u_xi
the clouds it observes, translated by a proposed delta. For a convex object the faces a
camera sees are exactly those facing it, so each cloud samples points uniformly (by
area) on the hull faces facing `camera_pos` and adds depth noise along the viewing ray.
Occlusion of one object by the other is ignored: at plan time the two clouds come from
different placements anyway. `cloud_mode = "surface"` samples the whole hull instead.
Train pairs use train-split shapes, test pairs test-split shapes (`envs.world.objects`).
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from envs.world.objects import ObjectShape, sample_shape
from train.data import shards

SPLIT_STREAM = {"train": 0, "test": 1}  # separates the seed streams of the two splits
CLOUD_MODES = ("camera", "surface")


@dataclasses.dataclass(frozen=True)
class CollisionDataConfig:
    """How collision pairs are drawn."""

    seed: int = 0  # pair i is drawn from seed + i (and the split's stream)
    split: str = "train"  # "train" or "test": which shape families are used
    num_points: int = 256  # points per cloud, P
    cloud_mode: str = "camera"  # "camera" (faces facing the camera) or "surface" (whole hull)
    collide_fraction: float = 0.5  # share of interpenetrating pairs
    near_fraction: float = 0.5  # share of pairs with |signed distance| <= near_band
    near_band: float = 0.005  # near-contact band (m)
    far_band: float = 0.04  # largest |signed distance| of the other pairs (m)
    min_abs_distance: float = 2e-4  # smallest |target distance| (m): keeps labels unambiguous
    workspace_x: tuple[float, float] = (0.15, 0.60)  # x range of object A (m, robot base frame)
    workspace_y: tuple[float, float] = (-0.35, 0.35)  # y range of object A (m)
    table_height: tuple[float, float] = (0.40, 0.40)  # range of the table top z (m)
    camera_pos: tuple[float, float, float] = (0.38, 0.0, 1.0)  # eye, z above the table top (m)
    depth_noise_std: float = 0.001  # noise along the viewing ray (m)

    def __post_init__(self):
        if self.split not in SPLIT_STREAM:
            raise ValueError(f"split must be one of {tuple(SPLIT_STREAM)}, got {self.split!r}")
        if self.cloud_mode not in CLOUD_MODES:
            raise ValueError(f"cloud_mode must be one of {CLOUD_MODES}, got {self.cloud_mode!r}")
        if self.num_points < 1:
            raise ValueError(f"num_points must be positive, got {self.num_points}")
        for name in ("collide_fraction", "near_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.min_abs_distance < self.near_band < self.far_band:
            raise ValueError("need 0 < min_abs_distance < near_band < far_band")


def yaw_matrix(yaw: float) -> np.ndarray:
    """f64[3,3] rotation about +z by `yaw` (rad)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_vertices(shape: ObjectShape, pos, yaw: float) -> np.ndarray:
    """f64[V,3] hull vertices of `shape` placed at bottom-centre `pos` with `yaw`."""
    return shape.vertices @ yaw_matrix(yaw).T + np.asarray(pos, np.float64)


class PairDistance:
    """Exact signed distance of two convex meshes placed by translation and yaw."""

    def __init__(self, shape_a: ObjectShape, shape_b: ObjectShape):
        spec = mujoco.MjSpec()
        for name, shape in (("a", shape_a), ("b", shape_b)):
            spec.add_mesh(name=name, uservert=shape.vertices.ravel().tolist())
            body = spec.worldbody.add_body(name=name, mocap=True)
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)

    def __call__(self, pos_a, yaw_a, pos_b, yaw_b, distmax: float = 1.0) -> float:
        """Signed distance (m), negative when penetrating, capped at `distmax`."""
        for k, (pos, yaw) in enumerate(((pos_a, yaw_a), (pos_b, yaw_b))):
            self.data.mocap_pos[k] = np.asarray(pos, np.float64)
            self.data.mocap_quat[k] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        mujoco.mj_kinematics(self.model, self.data)
        return float(mujoco.mj_geomDistance(self.model, self.data, 0, 1, distmax, None))


def signed_distance(shape_a: ObjectShape, pos_a, yaw_a: float, shape_b: ObjectShape, pos_b,
                    yaw_b: float) -> float:
    """Exact signed distance (m) between two placed convex objects (negative: overlap)."""
    return PairDistance(shape_a, shape_b)(pos_a, yaw_a, pos_b, yaw_b)


def sample_cloud(shape: ObjectShape, pos, yaw: float, rng: np.random.Generator,
                 num_points: int, camera_pos=None, depth_noise_std: float = 0.0) -> np.ndarray:
    """f32[P,3] points on the placed hull: faces facing `camera_pos`, or all when None.

    Points are uniform by area on the chosen triangles (world frame, m); with a camera,
    each point is pushed along its viewing ray by N(0, depth_noise_std) noise.
    """
    verts = world_vertices(shape, pos, yaw)
    tri = verts[shape.faces]  # [F, 3, 3]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(normal, axis=-1)
    weight = area.copy()
    if camera_pos is not None:
        to_eye = np.asarray(camera_pos, np.float64) - tri.mean(axis=1)
        facing = np.einsum("fk,fk->f", normal, to_eye) > 0.0
        if np.any(facing & (area > 0)):
            weight = np.where(facing, area, 0.0)
    face = rng.choice(len(tri), size=num_points, p=weight / weight.sum())
    u, v = rng.random((2, num_points))
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    t = tri[face]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    if camera_pos is not None and depth_noise_std > 0.0:
        ray = points - np.asarray(camera_pos, np.float64)
        ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
        points = points + ray * rng.normal(0.0, depth_noise_std, size=(num_points, 1))
    return points.astype(np.float32)


def _bisect(fn, lo: float, hi: float, target: float, iters: int = 40) -> float:
    """s in [lo, hi] with fn(s) = target, given fn(lo) < target < fn(hi) and fn convex."""
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fn(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def pair_rng(config: CollisionDataConfig, index: int) -> np.random.Generator:
    """The generator of pair `index` (depends on seed + index and the split only)."""
    return np.random.default_rng([config.seed + index, SPLIT_STREAM[config.split]])


def make_pair_geometry(config: CollisionDataConfig, index: int) -> dict:
    """Shapes, placements and exact signed distance of pair `index` (plus its rng)."""
    rng = pair_rng(config, index)
    shape_a, shape_b = sample_shape(rng, config.split), sample_shape(rng, config.split)
    yaw_a, yaw_b = rng.uniform(-np.pi, np.pi, size=2)
    table_z = rng.uniform(*config.table_height)
    pos_a = np.array([rng.uniform(*config.workspace_x), rng.uniform(*config.workspace_y), table_z])
    angle = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(angle), np.sin(angle), 0.0])
    collide = rng.random() < config.collide_fraction
    near = rng.random() < config.near_fraction
    lo_d, hi_d = ((config.min_abs_distance, config.near_band) if near
                  else (config.near_band, config.far_band))
    target = rng.uniform(lo_d, hi_d) * (-1.0 if collide else 1.0)

    dist = PairDistance(shape_a, shape_b)
    along = lambda s: dist(pos_a, yaw_a, pos_a + s * direction, yaw_b)  # noqa: E731
    s_far = shape_a.footprint_radius + shape_b.footprint_radius + config.far_band + 0.01
    if along(0.0) < target:
        s = _bisect(along, 0.0, s_far, target)
    else:  # deeper than this pair can interpenetrate along the ray: any overlapping offset
        contact = _bisect(along, 0.0, s_far, -config.min_abs_distance) if along(0.0) < 0 else 0.0
        s = rng.uniform(0.0, contact)
    pos_b = pos_a + s * direction
    return dict(shape_a=shape_a, pos_a=pos_a, yaw_a=yaw_a, shape_b=shape_b, pos_b=pos_b,
                yaw_b=yaw_b, table_z=table_z, distance=dist(pos_a, yaw_a, pos_b, yaw_b),
                rng=rng)


def make_pair(config: CollisionDataConfig, index: int) -> dict[str, np.ndarray]:
    """One collision item: arrays with a leading axis of length 1 (see train.data)."""
    g = make_pair_geometry(config, index)
    camera = None
    if config.cloud_mode == "camera":
        camera = np.asarray(config.camera_pos) + np.array([0.0, 0.0, g["table_z"]])
    clouds = [sample_cloud(g[f"shape_{k}"], g[f"pos_{k}"], g[f"yaw_{k}"], g["rng"],
                           config.num_points, camera, config.depth_noise_std) for k in "ab"]
    return {
        "points_a": clouds[0][None], "points_b": clouds[1][None],
        "collides": np.array([g["distance"] < 0.0]),
        "distance": np.array([g["distance"]], np.float32),
        "problem_index": np.array([index], np.int32),
        "pair_seed": np.array([config.seed + index], np.int64),
    }


def summarize(arrays: dict[str, np.ndarray], near_band: float) -> dict:
    """Label statistics of a collision dataset (for meta.json)."""
    d = arrays["distance"]
    return {"num_pairs": int(len(d)), "collide_rate": float(np.mean(arrays["collides"])),
            "near_contact_rate": float(np.mean(np.abs(d) <= near_band)),
            "distance_min": float(d.min()), "distance_max": float(d.max())}


def generate_collision(out_dir: str, config: CollisionDataConfig, num_pairs: int,
                       pairs_per_shard: int = 5000, progress: bool = True,
                       workers: int = 1) -> dict:
    """Generates (or resumes) a collision dataset of `num_pairs` pairs; returns meta."""
    return shards.generate_sharded(
        out_dir, kind="collision", split=config.split, config=config, num_items=num_pairs,
        items_per_shard=pairs_per_shard, make_item=functools.partial(make_pair, config),
        summarize=functools.partial(summarize, near_band=config.near_band),
        progress=progress, workers=workers)
