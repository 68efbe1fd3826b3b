"""Current and target frames with different object counts, made plannable (host side).

A segmenter's errors change the number of objects it reports: an object split in two
adds one, two touching objects merged or a missed object removes one. The planner needs
the same count in both scenes (`nerp_jax.check_inputs`). `reconcile` tries, in order:

1. Re-merge splits: on the side with more objects, the pair of segments whose clouds come
   within `merge_gap` m of each other and whose union makes that side look most like the
   other (least total descriptor distance of a Hungarian matching, `object_features`) is
   merged into one object; repeated while that side has more.
2. Refuse a short current frame: if the current frame still has fewer objects than the
   target, a target object is missing or merged into a blob with its neighbour; moving
   the blob would carry the wrong object, so the status says so and the caller looks
   again (a new frame) instead of planning.
3. Drop what does not match (`drop_unmatched`): objects that the matching leaves without
   a partner are masked on the side with more, so that the rest can be planned.

Everything here is host-side numpy on concrete Observations; each slot keeps its index.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from nerp_jax.alignment import feature_distances, object_features
from nerp_jax.types import Observation, make_observation


@dataclasses.dataclass(frozen=True)
class ReconcileConfig:
    """How object counts are reconciled (metres)."""

    merge_gap: float = 0.01  # m, two segments closer than this may be one split object
    merge: bool = True  # step 1: re-merge splits
    refuse_short: bool = True  # step 2: refuse a current frame with fewer objects than the target
    drop_unmatched: bool = True  # step 3: mask unmatched objects on the side with more


class Reconciled(NamedTuple):
    """The outcome of `reconcile`."""

    current: Observation  # the current frame, merged/masked slots changed
    target: Observation  # the target frame, likewise
    status: str  # "ok", or why the pair cannot be planned
    merges: tuple  # ("current" | "target", kept slot, merged-away slot), in order
    dropped: tuple  # ("current" | "target", slot) masked by step 3


def _arrays(obs):
    return [np.array(x) for x in (obs.points, obs.colors, obs.mask)]


def merged_cloud(points, colors, i: int, j: int, sizes=None):
    """(f32[P,3], f32[P,3]) the union of objects i and j of f[N,P,3] clouds, P points
    drawn from each in proportion to `sizes` f[N] (their pixel counts; equal if None)."""
    p = points.shape[1]
    wi, wj = (1.0, 1.0) if sizes is None else (float(sizes[i]), float(sizes[j]))
    take_i = int(np.clip(round(p * wi / max(wi + wj, 1e-9)), 1, p - 1)) if p > 1 else 1
    pick_i = np.linspace(0, p - 1, take_i).round().astype(int)
    pick_j = np.linspace(0, p - 1, p - take_i).round().astype(int)
    return (np.concatenate([points[i, pick_i], points[j, pick_j]]),
            np.concatenate([colors[i, pick_i], colors[j, pick_j]]))


def matching_cost(obs: Observation, other: Observation) -> float:
    """Least total descriptor distance of a one-to-one matching of the valid objects."""
    d = np.asarray(feature_distances(object_features(obs), object_features(other)))
    d = d[np.asarray(obs.mask)][:, np.asarray(other.mask)]
    rows, cols = linear_sum_assignment(d)
    return float(d[rows, cols].sum())


def cloud_gaps(points, mask) -> np.ndarray:
    """f[N,N] least point-to-point distance between the valid clouds (inf elsewhere)."""
    n = points.shape[0]
    gaps = np.full((n, n), np.inf)
    valid = np.flatnonzero(mask)
    for a, i in enumerate(valid):
        for j in valid[a + 1:]:
            d = np.linalg.norm(points[i][:, None] - points[j][None], axis=-1).min()
            gaps[i, j] = gaps[j, i] = d
    return gaps


def _merge_once(obs: Observation, other: Observation, gap: float, sizes):
    """(Observation, (kept, removed)) with the best mergeable pair of `obs` merged, or
    (obs, None) when no pair lies within `gap`."""
    points, colors, mask = _arrays(obs)
    gaps = cloud_gaps(points, mask)
    best = None
    for i, j in zip(*np.nonzero(np.triu(gaps < gap))):
        pts, cols = points.copy(), colors.copy()
        pts[i], cols[i] = merged_cloud(points, colors, i, j, sizes)
        pts[j], cols[j], trial_mask = 0.0, 0.0, mask.copy()
        trial_mask[j] = False
        trial = make_observation(pts, cols, trial_mask)
        cost = matching_cost(trial, other)
        if best is None or cost < best[0]:
            best = (cost, trial, (int(i), int(j)))
    return (obs, None) if best is None else (best[1], best[2])


def _drop_unmatched(more: Observation, fewer: Observation):
    """(`more` with the objects a matching leaves unpaired masked, their slots)."""
    d = np.asarray(feature_distances(object_features(more), object_features(fewer)))
    rows_valid, cols_valid = np.flatnonzero(more.mask), np.flatnonzero(fewer.mask)
    rows, _ = linear_sum_assignment(d[rows_valid][:, cols_valid])
    drop = np.setdiff1d(rows_valid, rows_valid[rows])
    points, colors, mask = _arrays(more)
    points[drop], colors[drop], mask[drop] = 0.0, 0.0, False
    return make_observation(points, colors, mask), tuple(int(s) for s in drop)


def reconcile(current: Observation, target: Observation,
              config: ReconcileConfig = ReconcileConfig(), current_sizes=None,
              target_sizes=None) -> Reconciled:
    """Current and target Observations [N,...] with equal object counts (module docstring).

    current_sizes, target_sizes: int[N] pixels of each slot (PerceptionReport.kept),
    which weight a merged cloud's two parts; None: equal weights.
    """
    sides = {"current": current, "target": target}
    sizes = {"current": current_sizes, "target": target_sizes}
    merges, dropped = [], []
    count = lambda name: int(np.sum(np.asarray(sides[name].mask)))  # noqa: E731
    if count("current") == 0 or count("target") == 0:
        return Reconciled(current, target, "no object in the current or target frame", (), ())
    while config.merge and count("current") != count("target"):
        name = "current" if count("current") > count("target") else "target"
        other = "target" if name == "current" else "current"
        merged, pair = _merge_once(sides[name], sides[other], config.merge_gap, sizes[name])
        if pair is None:
            break
        sides[name] = merged
        merges.append((name,) + pair)
    n_cur, n_tgt = count("current"), count("target")
    status = "ok"
    if n_cur < n_tgt and config.refuse_short:
        status = (f"the current frame shows {n_cur} objects, the target {n_tgt}: an object "
                  "is missing or merged with a neighbour; look again")
    elif n_cur != n_tgt and config.drop_unmatched:
        name = "current" if n_cur > n_tgt else "target"
        other = "target" if name == "current" else "current"
        sides[name], slots = _drop_unmatched(sides[name], sides[other])
        dropped.extend((name, s) for s in slots)
    elif n_cur != n_tgt:
        status = f"different object counts: {n_cur} current, {n_tgt} target"
    return Reconciled(sides["current"], sides["target"], status, tuple(merges), tuple(dropped))
