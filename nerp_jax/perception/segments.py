"""From checked images to per-object clouds: slots, table removal, mask cleaning, sampling.

`segment_frame` is the jittable core of `nerp_jax.perception.perceive` (the config is
static; every array has a static shape). Its steps, each counted in the report:

1. Slots: the object label ids (not 0, not `background_ids`) with the most pixels, at
   most N, in ascending id order. Pixels of ids beyond N are `unassigned`.
2. Invalid depth: 0 (no return), beyond `max_depth`.
3. Table: points less than `table_margin` above the table plane, either given
   (`table="plane"`), fitted to the background pixels (`table="fit"`: the best of
   `fit_trials` random three-point planes by inliers within `fit_inlier` m, refined by a
   least-squares fit to its inliers) or kept (`table="none"`).
4. Edges: masks grow by `grow_px` pixels onto unlabelled pixels above the table whose
   depth is within `grow_jump` of their labelled neighbour's (what an eroded mask lost);
   with `depth_median_px`, each object pixel's depth is then replaced by the median of
   the valid depths of its (grown) mask nearby; `erode_px` pixels of each mask's
   boundary go (a segment that erosion would leave with fewer than `erode_keep` pixels
   is not eroded), and so do pixels `edge_jump` m or more farther than a 4-neighbour of
   the same label (bleeding onto what lies behind).
5. Outliers: points farther from the object's median point than `outlier_scale` times
   their median distance to it (and at least `outlier_floor` m).
6. Sampling to P points: "systematic" (P evenly spaced draws over the kept pixels in
   row-major order from one random offset, as the simulator's camera), "random" (P
   uniform draws with replacement) or "fps" (farthest-point sampling from a random
   first point). A slot with fewer than `min_points` kept points is masked.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
from flax import struct

from nerp_jax.perception.camera import backproject
from nerp_jax.types import Observation

TABLE_MODES = ("fit", "plane", "none")
SAMPLING = ("systematic", "random", "fps")


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """How an RGB-D frame becomes an Observation (metres, pixels)."""

    max_objects: int = 12  # N, slots of the Observation (the planner's max_objects or fewer)
    num_points: int = 256  # P, points per object (the shipped model's)
    max_label: int = 255  # largest label id accepted (ids 0..max_label; larger is refused)
    background_ids: tuple[int, ...] = ()  # label ids treated as table or background, like 0
    table: str = "fit"  # "fit" (plane fitted to background pixels), "plane" (table_plane) or "none"
    table_plane: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 0.0)  # a, b, c, d of a x + b y + c z + d = 0 (world, m; normal pointing up): the table for "plane", the fallback of "fit"
    table_margin: float = 0.004  # m, object points closer than this above the table are table
    fit_trials: int = 64  # random three-point planes tried by the table fit
    fit_inlier: float = 0.005  # m, a background point this close to a plane supports it
    max_depth: float = 4.0  # m, farther depth is invalid
    depth_median_px: int = 0  # each depth replaced by the median of the valid same-label depths within this many pixels (0: off)
    grow_px: int = 0  # masks grow this many pixels onto unlabelled pixels above the table at their depth (0: off)
    grow_jump: float = 0.004  # m, a grown pixel's depth is within this of its labelled neighbour's
    erode_px: int = 0  # boundary pixels eroded off every mask (0: none)
    erode_keep: int = 20  # a segment erosion would leave with fewer pixels is not eroded
    edge_jump: float = 0.0  # m, drop a pixel this much farther than a same-label 4-neighbour (0: off)
    outlier_scale: float = 0.0  # drop points beyond this times the median distance to the object's median point (0: off)
    outlier_floor: float = 0.01  # m, the outlier radius is at least this
    sampling: str = "systematic"  # "systematic", "random" or "fps"
    min_points: int = 1  # objects with fewer kept points are masked (as occluded)

    def __post_init__(self):
        if self.max_objects < 1 or self.num_points < 1 or self.min_points < 1:
            raise ValueError("max_objects, num_points and min_points must be >= 1")
        if self.max_label < 1:
            raise ValueError(f"max_label must be >= 1, got {self.max_label}")
        bad = [i for i in self.background_ids if not 0 <= int(i) <= self.max_label]
        if bad:
            raise ValueError(f"background_ids {bad} out of range 0..{self.max_label}")
        if self.table not in TABLE_MODES:
            raise ValueError(f"table must be one of {TABLE_MODES}, got {self.table!r}")
        if self.sampling not in SAMPLING:
            raise ValueError(f"sampling must be one of {SAMPLING}, got {self.sampling!r}")
        for name in ("grow_jump", "table_margin", "fit_inlier", "max_depth", "edge_jump", "outlier_scale",
                     "outlier_floor"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PerceptionConfig.{name} must be >= 0")
        if min(self.erode_px, self.erode_keep, self.depth_median_px, self.grow_px) < 0 or self.fit_trials < 1:
            raise ValueError("erode_px, erode_keep, depth_median_px must be >= 0 and "
                             "fit_trials >= 1")


@struct.dataclass
class PerceptionReport:
    """Per-slot accounting of one frame (int32[N] unless noted; pixels = points)."""

    label: jnp.ndarray  # label id of each slot (-1: empty slot)
    pixels: jnp.ndarray  # pixels carrying the label
    invalid_depth: jnp.ndarray  # dropped: no depth or beyond max_depth
    table: jnp.ndarray  # dropped: within table_margin of the table plane
    grown: jnp.ndarray  # added: unlabelled pixels the mask grew onto (grow_px)
    edge: jnp.ndarray  # dropped: eroded boundary or depth jump
    outlier: jnp.ndarray  # dropped: outlier rejection
    kept: jnp.ndarray  # points the P samples were drawn from
    unassigned: jnp.ndarray  # int32[]: object pixels of ids beyond the N largest
    plane: jnp.ndarray  # f32[4]: the table plane used (a, b, c, d; unit normal up)


def _slot_labels(labels, config: PerceptionConfig):
    """(int32[N] slot label ids (-1 empty), int32[H*W] slot of each pixel (-1 none))."""
    flat = labels.reshape(-1)
    counts = jnp.bincount(flat, length=config.max_label + 1)
    counts = counts.at[jnp.asarray((0,) + tuple(config.background_ids), jnp.int32)].set(0)
    n = min(config.max_objects, config.max_label + 1)
    top_count, top_id = jax.lax.top_k(counts, n)
    ids = jnp.sort(jnp.where(top_count > 0, top_id, config.max_label + 1))
    ids = jnp.where(ids > config.max_label, -1, ids)
    ids = jnp.pad(ids, (0, config.max_objects - n), constant_values=-1)
    lut = jnp.full(config.max_label + 2, -1, jnp.int32).at[
        jnp.where(ids >= 0, ids, config.max_label + 1)].set(jnp.arange(config.max_objects))
    return ids.astype(jnp.int32), lut[flat]


def _plane_through(p):
    """f32[4] plane (unit normal up) through the three points p f32[3,3]."""
    normal = jnp.cross(p[1] - p[0], p[2] - p[0])
    normal = normal / jnp.maximum(jnp.linalg.norm(normal), 1e-12)
    normal = jnp.where(normal[2] < 0, -normal, normal)
    return jnp.concatenate([normal, -normal @ p[0][None].T])


def fit_table(points, candidate, key, config: PerceptionConfig):
    """f32[4] table plane fitted to `points` f32[M,3] where `candidate` bool[M] (module
    docstring, step 3); `config.table_plane` when fewer than 3 candidates."""
    cdf = jnp.cumsum(candidate.astype(jnp.int32))  # inverse-CDF draws of candidates
    u = jax.random.uniform(key, (config.fit_trials, 3)) * cdf[-1]
    picks = jnp.clip(jnp.searchsorted(cdf, u, side="right"), 0, points.shape[0] - 1)
    planes = jax.vmap(_plane_through)(points[picks])  # [T,4]
    dist = jnp.abs(points @ planes[:, :3].T + planes[:, 3])  # [M,T]
    support = jnp.sum((dist < config.fit_inlier) & candidate[:, None], axis=0)
    best = planes[jnp.argmax(support)]
    inlier = candidate & (jnp.abs(points @ best[:3] + best[3]) < config.fit_inlier)
    w = inlier.astype(jnp.float32)
    centre = jnp.sum(points * w[:, None], 0) / jnp.maximum(w.sum(), 1.0)
    centred = (points - centre) * w[:, None]
    normal = jnp.linalg.eigh(centred.T @ centred)[1][:, 0]
    normal = jnp.where(normal[2] < 0, -normal, normal)
    refined = jnp.concatenate([normal, -(normal @ centre)[None]])
    fallback = jnp.asarray(config.table_plane, jnp.float32)
    fallback = fallback / jnp.linalg.norm(fallback[:3])
    return jnp.where(jnp.sum(candidate) >= 3, refined, fallback)


def _shifted(image, dv: int, du: int, fill):
    """image [H,W] moved so that entry (v, u) holds image[v + dv, u + du] (fill outside)."""
    h, w = image.shape
    padded = jnp.pad(image, ((abs(dv), abs(dv)), (abs(du), abs(du))), constant_values=fill)
    return padded[abs(dv) + dv: abs(dv) + dv + h, abs(du) + du: abs(du) + du + w]


def median_depth(depth, labels, r: int, objects):
    """f32[H,W] depth with each valid pixel of `objects` bool[H,W] replaced by the median
    of the valid depths of its label within Chebyshev distance r (edges between objects
    and the table are kept; background pixels keep their depth, so that a mask can grow
    onto them)."""
    stack = []
    for dv in range(-r, r + 1):
        for du in range(-r, r + 1):
            d, lab = _shifted(depth, dv, du, 0.0), _shifted(labels, dv, du, -1)
            stack.append(jnp.where((lab == labels) & (d > 0), d, jnp.nan))
    filtered = jnp.where(depth > 0, jnp.nanmedian(jnp.stack(stack), axis=0), 0.0)
    return jnp.where(objects, filtered, depth)


def grown(slot, depth, free, config: PerceptionConfig):
    """int32[H,W] slot image with masks grown `grow_px` times by one pixel onto `free`
    bool[H,W] pixels (unlabelled, valid, above the table) whose depth is within
    `grow_jump` of a labelled 4-neighbour's (the part of an object a segmenter missed)."""
    for _ in range(config.grow_px):
        new = slot
        for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            ns, nd = _shifted(slot, dv, du, -1), _shifted(depth, dv, du, 0.0)
            ok = free & (new < 0) & (ns >= 0) & (jnp.abs(nd - depth) < config.grow_jump)
            new = jnp.where(ok, ns, new)
        slot = new
    return slot


def _cleaned(slot, depth, config: PerceptionConfig):
    """bool[H,W] pixels kept by step 4 for the slot image `slot` int32[H,W]."""
    keep = jnp.ones(slot.shape, bool)
    if config.erode_px:
        r = config.erode_px
        for dv in range(-r, r + 1):
            for du in range(-r, r + 1):
                keep = keep & (_shifted(slot, dv, du, -1) == slot)
        n = config.max_objects
        before = jnp.bincount(jnp.where(slot >= 0, slot, n).reshape(-1), length=n + 1)
        after = jnp.bincount(jnp.where((slot >= 0) & keep, slot, n).reshape(-1), length=n + 1)
        spared = (after < config.erode_keep) & (before > 0)
        keep = keep | spared[jnp.where(slot >= 0, slot, n)]
    if config.edge_jump:
        for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            same = _shifted(slot, dv, du, -1) == slot
            nearer = _shifted(depth, dv, du, jnp.inf) < depth - config.edge_jump
            keep = keep & ~(same & nearer)
    return keep


def _sample(member, points, key, config: PerceptionConfig):
    """int32[P] point indices drawn from `member` bool[M] (module docstring, step 6)."""
    p = config.num_points
    if config.sampling == "fps":
        first = jax.random.categorical(key, jnp.log(member.astype(jnp.float32) + 1e-30))

        def body(i, state):
            idx, dist = state
            d = jnp.sum((points - points[idx[i - 1]]) ** 2, -1)
            dist = jnp.minimum(dist, d)
            return idx.at[i].set(jnp.argmax(jnp.where(member, dist, -1.0))), dist

        idx = jnp.zeros(p, jnp.int32).at[0].set(first)
        return jax.lax.fori_loop(1, p, body, (idx, jnp.full(member.shape, jnp.inf)))[0]
    cdf = jnp.cumsum(member.astype(jnp.int32))
    if config.sampling == "random":
        u = jnp.sort(jax.random.uniform(key, (p,))) * cdf[-1]
    else:
        u = (jnp.arange(p) + jax.random.uniform(key)) / p * cdf[-1]
    return jnp.clip(jnp.searchsorted(cdf, u, side="right"), 0, member.shape[0] - 1)


@partial(jax.jit, static_argnames="config")
def segment_frame(depth, labels, rgb, k, pose, key, config: PerceptionConfig):
    """(Observation, PerceptionReport) of one checked frame (jittable, config static).

    Args:
      depth: f32[H,W] optical-frame z in metres, 0 invalid; labels: int32[H,W] in
        0..config.max_label; rgb: f32[H,W,3] in [0, 1]; k: f32[3,3]; pose: f32[4,4]
        camera-to-world (optical frame); key: PRNG key (table fit, sampling).
    Returns:
      Observation with points f32[N,P,3] (world m), colors f32[N,P,3], mask bool[N] (slots
      in ascending label id; masked slots zero), and the PerceptionReport.
    """
    n = config.max_objects
    k_fit, k_pick = jax.random.split(key)
    ids, slot_flat = _slot_labels(labels, config)
    is_background = jnp.isin(labels.reshape(-1),
                             jnp.asarray((0,) + tuple(config.background_ids), jnp.int32))
    shape = depth.shape

    def geometry(depth):
        points = backproject(depth, k, pose)
        flat_depth = depth.reshape(-1)
        return points, (flat_depth > 0) & (flat_depth <= config.max_depth)

    points, valid = geometry(depth)
    if config.table == "fit":
        plane = fit_table(points, valid & is_background, k_fit, config)
    else:
        plane = jnp.asarray(config.table_plane, jnp.float32)
        plane = plane / jnp.linalg.norm(plane[:3])

    def above_table(points):
        if config.table == "none":
            return jnp.ones(points.shape[0], bool)
        return points @ plane[:3] + plane[3] >= config.table_margin

    labelled = slot_flat >= 0
    if config.grow_px:
        slot_flat = grown(slot_flat.reshape(shape), depth,
                          (valid & above_table(points) & is_background).reshape(shape),
                          config).reshape(-1)
    if config.depth_median_px:  # on the grown masks, then the geometry again
        slot_image = slot_flat.reshape(shape)
        depth = median_depth(depth, slot_image, config.depth_median_px, slot_image >= 0)
        points, valid = geometry(depth)
    above = above_table(points)
    clean = _cleaned(slot_flat.reshape(shape),
                     jnp.where(depth > 0, depth, jnp.inf), config).reshape(-1)

    def per_slot(s, k_slot):
        label_px = (slot_flat == s) & labelled
        grown_px = (slot_flat == s) & ~labelled  # valid and above the table
        ok_depth = label_px & valid
        ok_table = (ok_depth & above) | grown_px
        ok_edge = ok_table & clean
        kept = ok_edge
        if config.outlier_scale:
            centre = jnp.nanmedian(jnp.where(ok_edge[:, None], points, jnp.nan), axis=0)
            dist = jnp.linalg.norm(points - centre, axis=-1)
            radius = jnp.nanmedian(jnp.where(ok_edge, dist, jnp.nan))
            radius = jnp.maximum(config.outlier_scale * radius, config.outlier_floor)
            kept = ok_edge & (dist <= radius)
        counts = [jnp.sum(x) for x in (label_px, ok_depth, ok_depth & above, ok_edge, kept,
                                       grown_px, ok_table)]
        return _sample(kept, points, k_slot, config), jnp.stack(counts).astype(jnp.int32)

    idx, counts = jax.vmap(per_slot)(jnp.arange(n), jax.random.split(k_pick, n))
    mask = counts[:, 4] >= config.min_points
    colors = rgb.reshape(-1, 3)
    obs = Observation(
        points=jnp.where(mask[:, None, None], points[idx], 0.0).astype(jnp.float32),
        colors=jnp.where(mask[:, None, None], colors[idx], 0.0).astype(jnp.float32),
        mask=mask)
    object_px = (slot_flat == -1) & ~is_background
    report = PerceptionReport(
        label=ids, pixels=counts[:, 0], invalid_depth=counts[:, 0] - counts[:, 1],
        table=counts[:, 1] - counts[:, 2], grown=counts[:, 5],
        edge=counts[:, 6] - counts[:, 3], outlier=counts[:, 3] - counts[:, 4], kept=counts[:, 4],
        unassigned=jnp.sum(object_px).astype(jnp.int32), plane=plane.astype(jnp.float32))
    return obs, report
