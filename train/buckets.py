"""Object-count buckets of the core training task.

The 1-2-3-GNN's cost grows with the slot count N (C(N,3) triples with 3(N-3) neighbours
each), so padding every demonstration of a mixture to its largest N makes every step pay
for the largest scene. Bucketing groups the samples by their number of valid objects:
a sample with c valid objects goes to the smallest bucket of at least c slots, its
valid slots first (order kept), cut or padded to that many slots. The encoder is
permutation equivariant and padding never changes a valid slot's outputs, so a
sample's loss terms are the same in every bucket that holds it (to float rounding).

An epoch visits every sample exactly once: each bucket is shuffled, cut into batches
of `batch_size`, its last batch filled up by repeating samples with weight 0 (they do
not count in the pooled losses), and the batches of all buckets are shuffled together.
The order is a function of (seed, epoch) only (`epoch_schedule`), so a resumed run
repeats exactly what an uninterrupted one does.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Sequence

import numpy as np

DEFAULT_BUCKETS = (3, 5, 8, 10, 12)  # slot counts of the core task's buckets by default
SLOT_KEYS = ("nodes", "mask", "select_options")  # demonstration arrays with a slot axis


@dataclasses.dataclass(frozen=True)
class BucketedData:
    """A demonstration set split by object count (host arrays)."""

    slots: tuple[int, ...]  # slot count of each non-empty bucket, increasing
    parts: tuple[dict, ...]  # each bucket's arrays, slot axes cut to its slot count
    sources: tuple[np.ndarray, ...]  # int[S_b] index of each part's samples in the data

    @property
    def sizes(self) -> tuple[int, ...]:
        """Samples per bucket."""
        return tuple(len(s) for s in self.sources)

    def counts(self) -> dict[str, int]:
        """{"<slots>": samples} per non-empty bucket (for logs; JSON keys)."""
        return {str(s): n for s, n in zip(self.slots, self.sizes)}


def default_buckets(max_objects: int) -> tuple[int, ...]:
    """DEFAULT_BUCKETS fitted to a model of `max_objects` slots: those below it, then it."""
    return tuple(b for b in DEFAULT_BUCKETS if b < max_objects) + (int(max_objects),)


def check_buckets(buckets: Sequence[int], max_objects: int) -> tuple[int, ...]:
    """The bucket list as a tuple; ValueError unless strictly increasing in [1, max_objects]."""
    buckets = tuple(int(b) for b in buckets)
    if not buckets or any(b < 1 for b in buckets) or list(buckets) != sorted(set(buckets)):
        raise ValueError(f"buckets must be strictly increasing positive slot counts, "
                         f"got {buckets}")
    if buckets[-1] > max_objects:
        raise ValueError(f"bucket of {buckets[-1]} slots exceeds the model's "
                         f"max_objects={max_objects}")
    return buckets


def valid_counts(mask: np.ndarray) -> np.ndarray:
    """int[S] valid objects of each sample of mask bool[S, N]."""
    return np.asarray(mask, bool).sum(axis=1)


def compact(data: Mapping[str, np.ndarray], slots: int) -> dict[str, np.ndarray]:
    """`data` with each sample's valid slots first (stable) and `slots` slots.

    Slots past `slots` must all be padding. `selected` is renumbered; arrays without a
    slot axis are kept.
    """
    mask = np.asarray(data["mask"], bool)
    if np.any(valid_counts(mask) > slots):
        raise ValueError(f"a sample has more than {slots} valid objects")
    order = np.argsort(~mask, axis=1, kind="stable")  # [S, N]: valid slots first
    rank = np.argsort(order, axis=1)  # new position of every old slot
    out = dict(data)
    width = max(slots, mask.shape[1])
    for key in SLOT_KEYS:
        moved = np.take_along_axis(np.asarray(data[key]), order.reshape(
            order.shape + (1,) * (np.ndim(data[key]) - 2)), axis=1)
        pad = [(0, 0), (0, width - mask.shape[1])] + [(0, 0)] * (moved.ndim - 2)
        out[key] = np.pad(moved, pad)[:, :slots]
    rows = np.arange(mask.shape[0])
    out["selected"] = rank[rows, np.asarray(data["selected"])].astype(np.int32)
    return out


def split_buckets(data: Mapping[str, np.ndarray], buckets: Sequence[int],
                  max_objects: int) -> BucketedData:
    """Splits demonstrations (dict of [S, ...] arrays) into object-count buckets.

    Raises ValueError (naming both numbers) when a sample has more valid objects than
    `max_objects`, or than the largest bucket (the list does not cover the data).
    """
    buckets = check_buckets(buckets, max_objects)
    counts = valid_counts(data["mask"])
    most = int(counts.max()) if counts.size else 0
    if most > max_objects:
        raise ValueError(f"demonstrations hold a sample with {most} valid objects, more "
                         f"than the model's max_objects={max_objects}")
    if most > buckets[-1]:
        raise ValueError(f"buckets {buckets} do not cover the data: a sample has {most} "
                         f"valid objects, more than the largest bucket's {buckets[-1]} slots")
    which = np.searchsorted(np.asarray(buckets), counts)  # smallest bucket >= count
    slots, parts, sources = [], [], []
    for b, size in enumerate(buckets):
        source = np.flatnonzero(which == b)
        if source.size:
            part = {k: np.asarray(v)[source] for k, v in data.items()}
            slots.append(size)
            parts.append(compact(part, size))
            sources.append(source)
    return BucketedData(tuple(slots), tuple(parts), tuple(sources))


def steps_per_epoch(sizes: Sequence[int], batch_size: int) -> int:
    """Batches of one epoch: ceil(size / batch_size) per bucket."""
    return sum(-(-int(n) // batch_size) for n in sizes)


def epoch_schedule(seed: int, stream: int, epoch: int, sizes: Sequence[int],
                   batch_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The batches of one epoch, a function of (seed, stream, epoch, sizes, batch_size).

    Returns (part int32[T], index int32[T, batch_size], weight f32[T, batch_size]) for
    the T = `steps_per_epoch` batches: batch t holds samples index[t] of bucket part[t];
    weight 0 marks the repeated fillers of a bucket's last batch. Every sample of every
    bucket has weight 1 exactly once.
    """
    rng = np.random.default_rng((seed, stream, epoch))
    parts, indices, weights = [], [], []
    for p, n in enumerate(sizes):
        count = -(-int(n) // batch_size)
        perm = rng.permutation(int(n))
        indices.append(np.resize(perm, count * batch_size).reshape(count, batch_size))
        weights.append((np.arange(count * batch_size) < n).reshape(count, batch_size))
        parts.append(np.full(count, p))
    order = rng.permutation(steps_per_epoch(sizes, batch_size))
    return (np.concatenate(parts)[order].astype(np.int32),
            np.concatenate(indices)[order].astype(np.int32),
            np.concatenate(weights)[order].astype(np.float32))
