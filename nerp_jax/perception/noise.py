"""A seeded model of the errors of an unseen-object segmenter, on label and depth images.

`corrupt(depth, labels, noise, rng)` applies, in this order, each with its own rate:

- missed objects: an object's pixels become background (`miss`; `miss_small` for objects
  of fewer than `small_pixels` pixels, which segmenters lose most);
- under-segmentation: two touching objects (within `touch_px` pixels) get one id (`merge`
  per touching pair);
- over-segmentation: an object is split in two along a random line through a point near
  its centre (`split` per object);
- boundary errors: an object's mask is eroded or dilated by 1..`boundary_px` pixels
  (`boundary` per object); a dilated mask takes pixels of the table and of its
  neighbours (bleeding);
- id swaps: the frame's object ids are renumbered at random (`swap` per frame), as an
  instance segmenter without tracking numbers each frame afresh;
- depth noise: Gaussian, with standard deviation `depth_at_1m` (z / 1 m)^2, the
  quadratic growth of a structured-light or stereo sensor's error with distance.

`LEVELS` names four settings (docs/perception.md gives their rates and sources). Every
step works on whole images (numpy), looping only over objects and pixel offsets.
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType

import numpy as np


@dataclasses.dataclass(frozen=True)
class SegmentationNoise:
    """Rates of the segmentation errors of one frame (probabilities, pixels, metres)."""

    miss: float = 0.0  # probability that an object is missed (its pixels become background)
    miss_small: float = 0.0  # the same for an object of fewer than small_pixels pixels
    small_pixels: int = 40  # objects with fewer pixels count as small
    merge: float = 0.0  # probability that two touching objects are merged into one id
    touch_px: int = 1  # objects within this many pixels of each other touch
    split: float = 0.0  # probability that an object is split in two along a random line
    boundary: float = 0.0  # probability that an object's mask is eroded or dilated
    boundary_px: int = 1  # the erosion or dilation is 1..boundary_px pixels
    swap: float = 0.0  # probability that the frame's ids are renumbered at random
    depth_at_1m: float = 0.0  # m, depth noise std at 1 m (grows with z^2)

    def __post_init__(self):
        for name in ("miss", "miss_small", "merge", "split", "boundary", "swap"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SegmentationNoise.{name} must be in [0, 1]")
        if self.boundary_px < 1 or self.touch_px < 1 or self.small_pixels < 0:
            raise ValueError("boundary_px and touch_px must be >= 1, small_pixels >= 0")
        if not self.depth_at_1m >= 0:
            raise ValueError("depth_at_1m must be >= 0")


LEVELS = MappingProxyType({
    "none": SegmentationNoise(),
    "mild": SegmentationNoise(miss=0.01, miss_small=0.03, merge=0.02, split=0.02,
                              boundary=0.2, boundary_px=1, swap=0.5, depth_at_1m=0.001),
    "realistic": SegmentationNoise(miss=0.03, miss_small=0.1, merge=0.05, split=0.04,
                                   boundary=0.4, boundary_px=1, swap=1.0, depth_at_1m=0.002),
    "harsh": SegmentationNoise(miss=0.08, miss_small=0.2, merge=0.15, split=0.1,
                               boundary=0.7, boundary_px=2, swap=1.0, depth_at_1m=0.004),
})


def noise_level(name: str) -> SegmentationNoise:
    """The SegmentationNoise of a named level (ValueError naming the choices)."""
    if name not in LEVELS:
        raise ValueError(f"segmentation noise level must be one of {tuple(LEVELS)}, got {name!r}")
    return LEVELS[name]


def _offsets(r: int):
    return [(dv, du) for dv in range(-r, r + 1) for du in range(-r, r + 1) if dv or du]


def _shift(image, dv: int, du: int, fill):
    """image moved so that entry (v, u) holds image[v + dv, u + du] (`fill` outside)."""
    h, w = image.shape
    out = np.full_like(image, fill)
    out[max(-dv, 0): h - max(dv, 0), max(-du, 0): w - max(du, 0)] = \
        image[max(dv, 0): h - max(-dv, 0), max(du, 0): w - max(-du, 0)]
    return out


def dilate(mask, r: int):
    """bool[H,W] pixels within Chebyshev distance r of `mask`."""
    out = mask.copy()
    for dv, du in _offsets(r):
        out |= _shift(mask, dv, du, False)
    return out


def touching_pairs(labels, r: int) -> list[tuple[int, int]]:
    """Sorted pairs (a, b), a < b, of object ids within r pixels of each other."""
    pairs = set()
    for dv, du in _offsets(r):
        other = _shift(labels, dv, du, 0)
        both = (labels > 0) & (other > 0) & (labels != other)
        pairs.update(zip(np.minimum(labels, other)[both].tolist(),
                         np.maximum(labels, other)[both].tolist()))
    return sorted(pairs)


def _split(labels, obj: int, new_id: int, rng):
    """Labels with the pixels of `obj` on one side of a random line given `new_id`."""
    v, u = np.nonzero(labels == obj)
    if len(v) < 2:
        return labels
    angle = rng.uniform(0, np.pi)
    side = (u - u.mean()) * np.cos(angle) + (v - v.mean()) * np.sin(angle)
    cut = rng.uniform(-0.25, 0.25) * (side.max() - side.min())
    out = labels.copy()
    out[v[side > cut], u[side > cut]] = new_id
    return out


def _boundary(labels, obj: int, r: int, grow: bool):
    """Labels with `obj`'s mask dilated (over table and neighbours) or eroded by r px."""
    mask = labels == obj
    out = labels.copy()
    if grow:
        out[dilate(mask, r)] = obj
    else:
        out[mask & dilate(~mask, r)] = 0
    return out


def corrupt(depth, labels, noise: SegmentationNoise, rng: np.random.Generator,
            max_label: int = 255):
    """(f32[H,W] depth, int32[H,W] labels) with the errors of `noise` drawn from `rng`.

    depth: f[H,W] optical-frame z (m, 0 invalid, kept 0); labels: int[H,W], 0 background,
    object ids > 0. New ids (splits, swaps) stay in 1..max_label.
    """
    depth = np.asarray(depth, np.float32).copy()
    out = np.asarray(labels, np.int32).copy()
    ids = [int(i) for i in np.unique(out) if i > 0]
    sizes = {i: int(np.sum(out == i)) for i in ids}
    for i in ids:
        rate = noise.miss_small if sizes[i] < noise.small_pixels else noise.miss
        if rng.random() < rate:
            out[out == i] = 0
    if noise.merge:
        for a, b in touching_pairs(out, noise.touch_px):
            if rng.random() < noise.merge and np.any(out == b) and np.any(out == a):
                out[out == b] = a
    if noise.split:
        for i in [int(i) for i in np.unique(out) if i > 0]:
            if rng.random() < noise.split:
                free = np.setdiff1d(np.arange(1, max_label + 1), np.unique(out))
                if len(free):
                    out = _split(out, i, int(free[0]), rng)
    if noise.boundary:
        for i in [int(i) for i in np.unique(out) if i > 0]:
            if rng.random() < noise.boundary:
                out = _boundary(out, i, int(rng.integers(1, noise.boundary_px + 1)),
                                bool(rng.random() < 0.5))
    present = np.unique(out[out > 0])
    if len(present) and rng.random() < noise.swap:
        lut = np.zeros(max_label + 1, np.int32)
        lut[present] = rng.choice(np.arange(1, max_label + 1), len(present), replace=False)
        out = lut[out]
    if noise.depth_at_1m:
        sigma = noise.depth_at_1m * depth.astype(np.float64) ** 2
        depth = np.where(depth > 0, depth + sigma * rng.standard_normal(depth.shape),
                         0.0).astype(np.float32)
    return depth, out
