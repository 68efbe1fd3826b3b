"""`ClosedLoopConfig`: the settings of the closed-loop protocol (eval.loop.closed_loop).

Its `physics` ("auto", "mjx" or "c") is the loop's one physics setting: the entry point
resolves it once (`resolved_physics`, envs.physics.backend) and passes the backend down to
the settles and the Panda (`settle_config(backend)`, `panda_config(backend)`); the nested
settle and executor settings take every other field from here, never their backend.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Annotated

import numpy as np

from envs import cli
from envs.physics.backend import check_physics, resolve_physics
from envs.physics.settle import SettleConfig
from envs.robot.executor import ExecutorConfig
from envs.world import camera
from eval.loop.cli import Resolution
from nerp_jax.horizon import check_horizon_mode
from nerp_jax.perception.noise import noise_level

EXECUTORS = ("teleport", "panda")
OBSERVERS = ("direct", "rgbd")
NESTED_BACKEND = "c"  # the backend field of `settle` and `executor_config`: unused, `physics` decides


@dataclasses.dataclass(frozen=True)
class ClosedLoopConfig:
    """Closed-loop protocol settings."""

    success_tolerance: float = 0.005  # m, every object this close to its target (paper)
    horizon_mode: Annotated[str, cli.flag("--horizon")] = "2K"  # planning budget: "2K" (simulation) or "K+1"
    max_failed_executions: int | None = None  # rejected placements tolerated (None: K)
    plan_batch: Annotated[int, cli.flag("--plan-batch")] = 16  # most problems planned per jitted call (padded to a power of two)
    camera: Annotated[Resolution, cli.flag("--camera")] = camera.CameraConfig()  # overhead camera model (128x96: the training data's; finer locates objects better)
    settle: SettleConfig = dataclasses.field(
        default_factory=lambda: SettleConfig(backend=NESTED_BACKEND))  # physics check (its backend: --physics)
    executor: Annotated[str, cli.flag("--executor")] = "teleport"  # "teleport" (paper protocol) or "panda" (envs.robot.executor)
    executor_config: ExecutorConfig = ExecutorConfig(backend=NESTED_BACKEND)  # its settings (its backend: --physics)
    placement_fallbacks: Annotated[int, cli.flag("--placement-fallbacks")] = 4  # teleport: placement points tried, in cost order, when the physics rejects the planned delta (0: paper)
    avoid_failed_objects: bool = True  # Panda: an object whose execution moved nothing is not chosen again until the scene changes
    settle_threads: int | None = None  # C physics: threads settling one plan call's placements (None: one per CPU core)
    physics: Annotated[str, cli.flag("--physics")] = "auto"  # physics of the settles and the Panda: "auto" (MJX on a GPU/TPU, else C), "mjx" or "c"
    table_workspace: bool = True  # planners get each problem's usable table top as their workspace (False: the observed extent of the clouds)
    observer: Annotated[str, cli.flag("--observer")] = "direct"  # "direct" (the ray caster's segmented clouds) or "rgbd" (depth, label and colour images through nerp_jax.perception)
    segmentation_noise: Annotated[str, cli.flag("--segmentation-noise")] = "none"  # rgbd: segmentation errors of every frame (nerp_jax.perception.noise.LEVELS: none, mild, realistic, harsh)

    def __post_init__(self):
        check_horizon_mode(self.horizon_mode)
        check_physics(self.physics, "physics")
        for name, nested in (("settle", self.settle), ("executor-config", self.executor_config)):
            if nested.backend != NESTED_BACKEND:
                raise ValueError(f"--loop.{name}.backend is not used: set the physics with "
                                 f"--physics, got {nested.backend!r}")
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {self.executor!r}")
        if self.settle_threads is not None and (
                int(self.settle_threads) != self.settle_threads or self.settle_threads < 1):
            raise ValueError(f"settle_threads must be None or an integer >= 1, got "
                             f"{self.settle_threads!r}")
        if not isinstance(self.avoid_failed_objects, (bool, np.bool_)):
            raise ValueError(f"avoid_failed_objects must be a bool, got "
                             f"{self.avoid_failed_objects!r}")
        if self.observer not in OBSERVERS:
            raise ValueError(f"observer must be one of {OBSERVERS}, got {self.observer!r}")
        noise_level(self.segmentation_noise)
        if self.segmentation_noise != "none" and self.observer != "rgbd":
            raise ValueError("--segmentation-noise acts on images: pass --observer rgbd")
        if int(self.placement_fallbacks) != self.placement_fallbacks or self.placement_fallbacks < 0:
            raise ValueError(f"placement_fallbacks must be an integer >= 0, got "
                             f"{self.placement_fallbacks!r}")

    def resolved_physics(self) -> str:
        """"mjx" or "c": `physics` with "auto" resolved (once, by the entry point) for the
        loop's main job: the Panda's execution, or the teleport's settles."""
        return resolve_physics(self.physics, "executor" if self.executor == "panda" else "settle")

    def settle_config(self, backend: str) -> SettleConfig:
        """`settle` on the resolved `backend` ("mjx" or "c") with the loop's C threads."""
        threads = self.settle_threads or max(1, os.cpu_count() or 1)
        return dataclasses.replace(self.settle, backend=_resolved(backend), threads=threads)

    def panda_config(self, backend: str) -> ExecutorConfig:
        """`executor_config` on the resolved `backend` ("mjx" or "c")."""
        return dataclasses.replace(self.executor_config, backend=_resolved(backend))

    def max_failed(self, num_objects: int) -> int:
        """Rejected placements an episode of `num_objects` objects tolerates."""
        return num_objects if self.max_failed_executions is None else self.max_failed_executions


def _resolved(backend: str) -> str:
    """`backend` if it is "mjx" or "c" (a resolved physics), else a ValueError."""
    if backend not in ("mjx", "c"):
        raise ValueError(f"the physics must be resolved to mjx or c first, got {backend!r}")
    return backend
