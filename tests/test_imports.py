"""Importing the packages prints nothing (no notice about MJX's optional Warp backend)."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_importing_the_packages_prints_nothing():
    code = ("import envs, train, eval\n"
            "import envs.world.camera, envs.physics.settle, envs.robot.executor, envs.sim.precision\n"
            "import train.main, train.data, train.data.jobs, eval.rollout, eval.bench.bench_plan\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr == ""
