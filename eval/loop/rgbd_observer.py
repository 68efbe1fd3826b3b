"""The closed loop's RGB-D observer (`--observer rgbd`): images, a segmenter's errors, and
`nerp_jax.perception` between the simulator and the planner.

Each observation renders the overhead camera's depth, label and colour images
(envs.world.rgbd), corrupts labels and depth with the `--segmentation-noise` level
(nerp_jax.perception.noise, from the problem's own generator) and perceives them
(nerp_jax.perception.perceive). The goal picture is perceived once per episode. Before
each plan call the current frame is reconciled with the target (reconcile: splits
re-merged; a frame that shows fewer objects than the target is looked at again, up to
`look_again` more frames, then planned with the unmatched objects left out).

What the simulator alone knows is bookkeeping, never planner input: which true object
each segment mostly covers (its owner, from the clean label image) names the object
that the executor moves when the planner picks that segment, and the slots are put in
owner order (slot k: object k's largest segment; spare slots after the n objects hold
the rest), so that the loop's matching check reads the planner's matching as with the
direct path. The planner is indifferent to slot order (it matches by appearance).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import numpy as np

from envs.world import camera, rgbd
from eval.loop.episode import EpisodeBatch, row_positions
from nerp_jax.perception import (PerceptionConfig, ReconcileConfig, fuse_frames, noise_level,
                                 perceive, reconcile)
from nerp_jax.perception.noise import corrupt
from nerp_jax.types import make_observation

NOISE_STREAM = 0xD3B7  # the frames' generators: default_rng([seed, NOISE_STREAM, id])
SPARE_SLOTS = 3  # slots beyond the objects for extra segments, when there is noise
MIN_NOISY_POINTS = 8  # with noise, smaller segments are dropped (fragments of splits and bleeding)
TARGET_FRAMES = 5  # frames fused of the goal arrangement (with noise)
CURRENT_FRAMES = 3  # frames fused of the current scene before each plan call (with noise)
LOOK_AGAIN = 3  # more frames taken when the current frame shows fewer objects than the target


class _Seen:
    """One perceived frame: its Observation (as numpy), sizes and pixel owners."""

    def __init__(self, obs, kept, owners_px):
        self.points, self.colors, self.mask = (np.array(x) for x in (obs.points, obs.colors,
                                                                      obs.mask))
        self.kept = np.asarray(kept, np.int64)  # int[S] points of each slot
        self.owners_px = owners_px  # int[S, n] pixels of slot s on true object j

    def merged(self, merges, dropped, side, obs):
        """A copy after reconcile's merges and drops of `side`, with `obs`'s clouds."""
        out = _Seen(obs, self.kept.copy(), self.owners_px.copy())
        for name, keep, gone in merges:
            if name == side:
                out.owners_px[keep] += out.owners_px[gone]
                out.owners_px[gone] = 0
                out.kept[keep] += out.kept[gone]
        for name, slot in dropped:
            if name == side:
                out.owners_px[slot] = 0
        return out

    def in_owner_order(self, n: int, slots: int):
        """(Observation, owners int[slots]) with object k's largest segment in slot k and
        the other valid segments after slot n."""
        owner = np.where(self.mask & (self.owners_px.sum(1) > 0), self.owners_px.argmax(1), -1)
        order = np.full(slots, -1)
        rest = []
        for s in np.flatnonzero(self.mask)[np.argsort(-self.kept[self.mask], kind="stable")]:
            if owner[s] >= 0 and order[owner[s]] < 0:
                order[owner[s]] = s
            else:
                rest.append(s)
        free = [k for k in range(n, slots)] + [k for k in range(n) if order[k] < 0]
        for k, s in zip(free, rest):
            order[k] = s
        take = np.where(order >= 0, order, 0)
        valid = order >= 0
        obs = make_observation(np.where(valid[:, None, None], self.points[take], 0.0),
                               np.where(valid[:, None, None], self.colors[take], 0.0), valid)
        return obs, np.where(valid, owner[take], -1)


class RGBDObserver:
    """The overhead camera of M problems as RGB-D frames through nerp_jax.perception."""

    def __init__(self, scenes: Sequence, seed: int, ids: Sequence[int],
                 config: camera.CameraConfig, max_objects: int, noise: str = "none"):
        self.scenes = list(scenes)  # the problems' scenes
        self.rngs = [np.random.default_rng([seed, NOISE_STREAM, i]) for i in ids]  # one per problem: noise and sampling keys
        self.config = config  # the camera model (resolution, P)
        self.noise = noise_level(noise)  # the segmentation errors of every frame
        self.max_objects = max_objects  # the objects' slots; spare slots come on top
        self.slots = max_objects + (0 if noise == "none" else SPARE_SLOTS)  # N of every Observation
        self.clean = noise == "none"  # no segmentation errors: the direct path's clouds
        self.second_opinion = not self.clean  # nudges reconsidered (eval.loop.nudges)
        self.perception = PerceptionConfig(
            max_objects=self.slots, num_points=config.num_points) if self.clean else \
            PerceptionConfig(max_objects=self.slots, num_points=config.num_points,
                             min_points=MIN_NOISY_POINTS, depth_median_px=1, grow_px=2,
                             outlier_scale=3.0)  # how frames become clouds
        self.reconcile = ReconcileConfig(merge_gap=2.5 * self._footprint())  # count reconciliation
        self.seen_targets = [None] * len(self.scenes)  # each problem's perceived goal
        self.last_owners = [None] * len(self.scenes)  # owners of each problem's last plan call

    def _footprint(self) -> float:
        """m, one pixel's width on the table (camera 1 m above it, as the scenes put it)."""
        if not self.scenes:
            return 0.0
        fovy = self.scenes[0].mj_model.cam_fovy[self.scenes[0].camera_id]
        return 1.0 / rgbd.intrinsics(self.config, fovy)[0, 0]

    def frame(self, m: int, positions) -> _Seen:
        """Problem m's perceived frame of its objects at f[n,3] `positions`."""
        scene, rng = self.scenes[m], self.rngs[m]
        fr = rgbd.render_rgbd(scene, positions, self.config)
        depth, labels = corrupt(fr.depth, fr.labels, self.noise, rng)
        obs, report = perceive(depth, fr.intrinsics, fr.pose, labels, fr.rgb,
                               config=self.perception,
                               key=jax.random.key(int(rng.integers(2**31))))
        n = scene.num_objects
        joint = np.bincount((labels.astype(np.int64) * (n + 1) + fr.labels).ravel(),
                            minlength=(self.perception.max_label + 1) * (n + 1))
        joint = joint.reshape(-1, n + 1)[:, 1:]
        owners_px = np.where((report.label >= 0)[:, None], joint[np.maximum(report.label, 0)], 0)
        owners_px = np.pad(owners_px, ((0, 0), (0, self.max_objects - n)))
        return _Seen(obs, report.kept, owners_px)

    def burst(self, m: int, positions, frames: int) -> _Seen:
        """Problem m's `frames` frames of its objects at `positions` fused
        (nerp_jax.perception.fuse_frames: the reference frame, objects moved to their
        median reference point over the frames)."""
        seen = [self.frame(m, positions) for _ in range(frames)]
        if frames == 1:
            return seen[0]
        ref, fused = fuse_frames([make_observation(f.points, f.colors, f.mask) for f in seen])
        return _Seen(fused, seen[ref].kept, seen[ref].owners_px)

    def observe(self, m: int, positions):
        """Problem m's goal Observation, kept for reconciling: of TARGET_FRAMES frames of
        the goal, the first whose object count is the most common (ties: the larger)."""
        self.seen_targets[m] = self.burst(m, positions, 1 if self.clean else TARGET_FRAMES)
        obs, _ = self.seen_targets[m].in_owner_order(self.scenes[m].num_objects, self.slots)
        return obs

    def _reconciled(self, m: int, positions):
        """(current Observation, target Observation, owners int[N]) of problem m's next
        plan call, or None when no frame shows an object."""
        target = self.seen_targets[m]
        target_obs = make_observation(target.points, target.colors, target.mask)
        for attempt in range(LOOK_AGAIN + 1):
            seen = self.burst(m, positions, 1 if self.clean else CURRENT_FRAMES)
            config = self.reconcile if attempt < LOOK_AGAIN else dataclasses.replace(
                self.reconcile, refuse_short=False)
            out = reconcile(make_observation(seen.points, seen.colors, seen.mask), target_obs,
                            config, seen.kept, target.kept)
            if out.status == "ok":
                break
        if out.status != "ok" or not np.any(out.current.mask):
            return None
        n = self.scenes[m].num_objects
        current, owners = seen.merged(out.merges, out.dropped, "current", out.current) \
            .in_owner_order(n, self.slots)
        goal, _ = target.merged(out.merges, out.dropped, "target", out.target) \
            .in_owner_order(n, self.slots)
        return current, goal, owners

    def views(self, batch: EpisodeBatch, rows, targets):
        """(rows planned, their current Observations, the call's eval.loop.step.Targets,
        rows lost: no frame showed an object)."""
        kept, current, lost = [], [], []
        observations = list(targets.observations)
        for m in rows:
            seen = self._reconciled(m, row_positions(batch, m))
            if seen is None:
                lost.append(m)
                continue
            kept.append(m)
            current.append(seen[0])
            observations[m] = seen[1]
            self.last_owners[m] = seen[2]
        return kept, current, targets._replace(observations=observations), lost

    def owners(self, rows) -> list:
        """int[N] true object of each slot of the rows' last current Observations."""
        return [self.last_owners[m] for m in rows]
