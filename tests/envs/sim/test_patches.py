"""The MJX patches: nothing at import, one idempotent install(), tied to the pinned mujoco-mjx."""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import jax.numpy as jnp
import pytest

from envs.sim import patches

REPO = Path(__file__).resolve().parents[3]


def test_pinned_version_is_the_projects_pin():
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    assert f"mujoco-mjx=={patches.MJX_VERSION}" in deps


def test_importing_the_packages_patches_nothing():
    code = ("import envs.physics.settle, envs.robot.executor, envs.world.camera, envs.sim.patches\n"
            "import jax.numpy as jnp\n"
            "from mujoco.mjx._src import collision_convex, collision_driver\n"
            "from envs.sim import mesh_merge\n"
            "assert collision_convex.jp is jnp\n"
            "assert collision_driver._geom_groups is not mesh_merge._geom_groups\n"
            "assert not any(p.installed() for p in envs.sim.patches.PATCHES)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("patch", patches.PATCHES, ids=lambda p: p.name)
def test_each_patch_installs_and_is_idempotent(patch):
    patches.install()
    assert patch.installed()
    from mujoco.mjx._src import collision_convex, collision_driver

    state = (collision_convex.jp, collision_driver._geom_groups,
             dict(collision_driver._COLLISION_FUNC))
    patches.install()
    patch.apply()
    assert state == (collision_convex.jp, collision_driver._geom_groups,
                     dict(collision_driver._COLLISION_FUNC))
    assert collision_convex.jp is not jnp


@pytest.mark.parametrize("patch", patches.PATCHES, ids=lambda p: p.name)
def test_each_patch_refuses_another_mjx_release(monkeypatch, patch):
    monkeypatch.setattr(patches, "installed_mjx_version", lambda: "99.0.1")
    message = (f"MJX patch '{patch.name}' is written for mujoco-mjx {patches.MJX_VERSION}, "
               "but mujoco-mjx 99.0.1 is installed")
    with pytest.raises(RuntimeError, match=re.escape(message)):
        patches.check_version(patch)
    with pytest.raises(RuntimeError, match="99.0.1"):
        patches.install()
