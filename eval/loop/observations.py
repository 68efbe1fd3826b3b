"""The closed loop's observations: the overhead camera per problem.

Each problem observes with depth noise from its own generator seeded by (seed, problem
id), so its observations do not depend on the other problems. The plan call's inputs are
assembled from them beside the call, in eval.loop.step.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from envs.world import camera
from eval.loop.episode import EpisodeBatch, row_positions

NOISE_STREAM = 0xE7A1  # the depth-noise generators' stream: default_rng([seed, NOISE_STREAM, id])


class Observer:
    """The overhead camera of M problems (C MuJoCo), each with its own depth noise."""

    def __init__(self, scenes: Sequence, seed: int, ids: Sequence[int],
                 config: camera.CameraConfig, max_objects: int):
        self.scenes = list(scenes)  # the problems' scenes
        self.rngs = [np.random.default_rng([seed, NOISE_STREAM, i]) for i in ids]  # one per problem, drawn from in call order
        self.config = config  # the camera model
        self.max_objects = max_objects  # N object slots of every observation

    def observe(self, m: int, positions) -> object:
        """Problem m's Observation (N slots) of its objects at f[n,3] `positions`."""
        return camera.observe_c(self.scenes[m], positions, self.rngs[m], self.config,
                                self.max_objects)

    def current(self, batch: EpisodeBatch, rows) -> list:
        """The Observations of problems `rows` at their true positions, in order."""
        return [self.observe(m, row_positions(batch, m)) for m in rows]

    def views(self, batch: EpisodeBatch, rows, targets):
        """(rows planned, their current Observations, the call's eval.loop.step.Targets,
        rows lost): the planner needs every object in view (as many as in the target); an
        episode whose object left the view (e.g. knocked off the table) is lost."""
        current = self.current(batch, rows)
        seen = [in_view(c, targets.observations[m]) for c, m in zip(current, rows)]
        return ([m for m, ok in zip(rows, seen) if ok], [c for c, ok in zip(current, seen) if ok],
                targets, [m for m, ok in zip(rows, seen) if not ok])

    def owners(self, rows):
        """None: slot k of every observation is object k."""
        return None


def make_observer(kind: str, scenes: Sequence, seed: int, ids: Sequence[int],
                  config: camera.CameraConfig, max_objects: int, noise: str = "none"):
    """The closed loop's observer: "direct" (`Observer`, the ray caster's clouds) or
    "rgbd" (eval.loop.rgbd_observer: images through nerp_jax.perception, with `noise`)."""
    if kind == "rgbd":
        from eval.loop.rgbd_observer import RGBDObserver

        return RGBDObserver(scenes, seed, ids, config, max_objects, noise)
    return Observer(scenes, seed, ids, config, max_objects)


def in_view(current, target) -> bool:
    """Whether an Observation sees as many objects as the target's (none left the view)."""
    return int(np.sum(current.mask)) == int(np.sum(target.mask))
