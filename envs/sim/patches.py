"""The project's patches of MJX internals, installed by one explicit `install()`.

Nothing patches MJX when imported. Entry points call `install()` first, and so does
what builds MJX programs (envs.physics.world.make_world for the MJX backend, canonical
models with merged mesh pairs); it is idempotent. The patches rewrite private MJX
modules, so each is tied to the mujoco-mjx release it was written against
(MJX_VERSION, pinned in pyproject.toml): on any other release `install()` raises a
RuntimeError naming both versions instead of patching something it does not know.

PATCHES:
  "highest_dots"  mujoco.mjx._src.collision_convex.jp: jax.numpy whose `dot` runs at
                  HIGHEST precision (envs.sim.precision; GPUs ran MJX's HIGH at TF32).
  "merged_meshes" mujoco.mjx._src.collision_driver: one narrowphase call per geom-type
                  pair for canonical models marked for it (envs.sim.mesh_merge).
"""

from __future__ import annotations

import importlib.metadata
from typing import Callable, NamedTuple

from envs.sim import mesh_merge, precision

MJX_VERSION = "3.17.0"  # the mujoco-mjx release the patches are written against (pyproject.toml)


class Patch(NamedTuple):
    """One patch of MJX internals."""

    name: str  # what it is called in errors and tests
    apply: Callable[[], None]  # installs it (idempotent)
    installed: Callable[[], bool]  # it is in place


PATCHES = (
    Patch("highest_dots", precision.install_highest_dots, precision.highest_dots_installed),
    Patch("merged_meshes", mesh_merge.install_merging, mesh_merge.merging_installed),
)


def installed_mjx_version() -> str:
    """The installed mujoco-mjx release."""
    return importlib.metadata.version("mujoco-mjx")


def check_version(patch: Patch) -> None:
    """Raises RuntimeError unless the installed mujoco-mjx is MJX_VERSION."""
    found = installed_mjx_version()
    if found != MJX_VERSION:
        raise RuntimeError(
            f"the MJX patch {patch.name!r} is written for mujoco-mjx {MJX_VERSION}, but "
            f"mujoco-mjx {found} is installed; install {MJX_VERSION} (pyproject.toml) or "
            f"port envs/sim/patches.py to {found}")


def install() -> None:
    """Installs every patch of PATCHES (idempotent; RuntimeError on another mujoco-mjx)."""
    for patch in PATCHES:
        check_version(patch)
        if not patch.installed():
            patch.apply()
