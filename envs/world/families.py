"""Procedural object families of the train and test splits: the raw points of a shape.

`sample_shape` (`envs.world.objects`) draws from split-specific families and parameter
ranges, so test objects are never seen in training:

| family   | train                          | test                              |
|----------|--------------------------------|-----------------------------------|
| box      | aspect (long/short) 1.0-1.5    | aspect 1.6-2.4                    |
| prism    | regular 8 or 10 sides          | regular 9 or 11 sides             |
| capsule  | length/diameter 1.1-1.5        | length/diameter 1.6-2.1           |
| hull     | 10-16 random points            | 18-26 random points               |
| frustum  | -                              | 5-7 sided tapered prism (test only)|

Seed streams are separated by the caller (see `envs.world.problems.generate_problem`, which
seeds the generator from `(split tag, seed)`), so the same integer seed never gives the
same random draws in both splits.
"""

from __future__ import annotations

import colorsys

import numpy as np

SPLITS = ("train", "test")  # The object splits; test families and ranges are never trained on.
FAMILIES = {  # The families each split draws from.
    "train": ("box", "prism", "capsule", "hull"),
    "test": ("box", "prism", "capsule", "hull", "frustum"),
}
FOOTPRINT_RANGE = (0.03, 0.08)  # Extent of the footprint's longest side (m).
HEIGHT_RANGE = (0.03, 0.10)  # Object height (m).


def random_rgba(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A saturated colour, far from the table's grey."""
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.55, 1.0), rng.uniform(0.55, 1.0))
    return (r, g, b, 1.0)


def _regular_polygon(sides: int, radius: float, phase: float = 0.0) -> np.ndarray:
    """f[sides, 2] vertices of a regular polygon of circumradius `radius`."""
    angles = phase + 2.0 * np.pi * np.arange(sides) / sides
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _box(rng, split):
    lo, hi = (1.0, 1.5) if split == "train" else (1.6, 2.4)
    aspect = rng.uniform(lo, hi)
    long_side = rng.uniform(max(FOOTPRINT_RANGE[0] * aspect, 0.045), FOOTPRINT_RANGE[1])
    sx, sy, sz = long_side, long_side / aspect, rng.uniform(*HEIGHT_RANGE)
    corners = np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
                        for z in (0.0, sz)])
    return corners


def _prism(rng, split):
    sides = int(rng.choice([8, 10] if split == "train" else [9, 11]))
    radius = rng.uniform(*FOOTPRINT_RANGE) / 2.0
    ring = _regular_polygon(sides, radius, rng.uniform(0, 2 * np.pi / sides))
    h = rng.uniform(*HEIGHT_RANGE)
    return np.concatenate([np.c_[ring, np.zeros(sides)], np.c_[ring, np.full(sides, h)]])


def _capsule(rng, split):
    """A capsule lying along x: octagonal cylinder rings plus a hexagonal ring and a
    tip per hemispherical cap (30 points), with a flat face at the bottom."""
    lo, hi = (1.1, 1.5) if split == "train" else (1.6, 2.1)
    ratio = rng.uniform(lo, hi)
    radius = rng.uniform(0.0165, min(FOOTPRINT_RANGE[1] / (2 * ratio), 0.035))
    half_cyl = max(radius * ratio - radius, 0.002)
    ring8 = _regular_polygon(8, radius, np.pi / 8)  # Flat edges at top and bottom.
    ring6 = _regular_polygon(6, radius * np.cos(np.pi / 4), 0.0)
    cap_x = half_cyl + radius * np.sin(np.pi / 4)
    pts = []
    for sign in (-1.0, 1.0):
        pts.append(np.c_[np.full(8, sign * half_cyl), ring8])
        pts.append(np.c_[np.full(6, sign * cap_x), ring6])
        pts.append(np.array([[sign * (half_cyl + radius), 0.0, 0.0]]))
    pts = np.concatenate(pts)  # (x, y, z) with the ring's 2-D coords as (y, z).
    return pts


def _hull(rng, split):
    n = int(rng.integers(10, 17) if split == "train" else rng.integers(18, 27))
    a, b = rng.uniform(*FOOTPRINT_RANGE, size=2) / 2.0
    h = rng.uniform(*HEIGHT_RANGE)
    n_base = max(4, n // 3)
    t = np.sort(rng.uniform(0, 2 * np.pi, n_base))
    base = np.c_[a * np.cos(t), b * np.sin(t), np.zeros(n_base)]
    u = rng.normal(size=(n - n_base, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    upper = np.c_[a * u[:, 0], b * u[:, 1], h * np.abs(u[:, 2])]
    upper[np.argmax(upper[:, 2]), 2] = h  # The requested height is reached.
    return np.concatenate([base, upper])


def _frustum(rng, split):
    sides = int(rng.integers(5, 8))
    radius = rng.uniform(*FOOTPRINT_RANGE) / 2.0
    phase = rng.uniform(0, 2 * np.pi / sides)
    top = _regular_polygon(sides, radius * rng.uniform(0.45, 0.8), phase)
    h = rng.uniform(*HEIGHT_RANGE)
    return np.concatenate([np.c_[_regular_polygon(sides, radius, phase), np.zeros(sides)],
                           np.c_[top, np.full(sides, h)]])


# Raw points f64[N, 3] of a family's shape, drawn from (rng, split).
GENERATORS = {"box": _box, "prism": _prism, "capsule": _capsule, "hull": _hull,
               "frustum": _frustum}

