"""Several frames of a static scene fused into one Observation (host side).

A segmenter's boundary errors and the depth noise move an object's reference point
(`Observation.centroids`) by millimetres from one frame to the next, and the planner's
success tolerance is 5 mm. `fuse_frames` takes a short burst of frames of one unchanged
scene: the first frame with the most common object count is the reference; every other
frame with that count is matched to it object by object (least total distance of the
reference points, a Hungarian assignment, pairs farther than `gate` m left out), and
each reference object's cloud is translated to the median of its matched reference
points (the median over three or more frames ignores one bad frame).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from nerp_jax.types import Observation, make_observation


def fuse_frames(frames, gate: float = 0.02) -> tuple[int, Observation]:
    """(index of the reference frame, the fused Observation) of Observations [N,...] of
    one static scene (module docstring); gate: m, the farthest match between frames."""
    if not frames:
        raise ValueError("fuse_frames needs at least one frame")
    counts = [int(np.sum(np.asarray(f.mask))) for f in frames]
    best = max(counts, key=lambda c: (counts.count(c), c))
    ref = counts.index(best)
    mask = np.asarray(frames[ref].mask)
    centres = np.asarray(frames[ref].centroids(), np.float64)
    valid = np.flatnonzero(mask)
    seen = [[centres[s]] for s in valid]  # reference points of each valid object, by frame
    for i, frame in enumerate(frames):
        if i == ref or counts[i] != best:
            continue
        other = np.asarray(frame.centroids(), np.float64)[np.asarray(frame.mask)]
        dist = np.linalg.norm(centres[valid][:, None] - other[None], axis=-1)
        rows, cols = linear_sum_assignment(dist)
        for r, c in zip(rows, cols):
            if dist[r, c] <= gate:
                seen[r].append(other[c])
    shift = np.zeros_like(centres)
    for r, s in enumerate(valid):
        shift[s] = np.median(np.stack(seen[r]), axis=0) - centres[s]
    points = np.asarray(frames[ref].points) + np.where(mask[:, None, None],
                                                        shift[:, None, :], 0.0)
    return ref, make_observation(points, frames[ref].colors, mask)
