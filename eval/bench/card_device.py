"""What the card's parts run on: the device probe and the checked-out commit.

The probe asks a short-lived process, so that the caller never starts a JAX backend and
holds no GPU memory.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

PROBE_TIMEOUT_S = 90.0  # the longest the device probe may take


_PROBE = """
import json, os
import jax
d = jax.devices()[0]
print(json.dumps({"backend": jax.default_backend(), "device_kind": d.device_kind,
                  "jax": jax.__version__, "count": jax.device_count()}))
"""


def probe_device(root: Path) -> dict:
    """What the parts will run on, asked of a short-lived process (this one never starts a
    JAX backend, so it holds no GPU memory): backend, device_kind, jax version, GPU count,
    nvidia-smi's name and memory, CPU cores; "error" when JAX could not be asked.
    root: the directory the probe runs in (the repository root)."""
    info = {"backend": "cpu", "device_kind": "cpu", "jax": "?", "count": 0,
            "cpus": os.cpu_count() or 1}
    env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                             timeout=PROBE_TIMEOUT_S, env=env, cwd=root)
        if out.returncode == 0:
            info.update(json.loads(out.stdout.strip().splitlines()[-1]))
        else:
            info["error"] = (out.stderr.strip().splitlines() or ["no output"])[-1]
    except (subprocess.TimeoutExpired, ValueError, IndexError) as err:
        info["error"] = f"{type(err).__name__}: {err}"
    try:
        smi = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total",
                              "--format=csv,noheader"], capture_output=True, text=True,
                             timeout=30)
        if smi.returncode == 0 and smi.stdout.strip():
            info["nvidia_smi"] = smi.stdout.strip().splitlines()[0].strip()
    except (OSError, subprocess.TimeoutExpired):
        pass
    return info


def is_accelerator(info: dict) -> bool:
    """Whether the probed JAX backend is a GPU or TPU."""
    return info.get("backend") in ("gpu", "cuda", "rocm", "tpu")


def describe_device(info: dict) -> str:
    """The device line of the results files, e.g. "one NVIDIA H100 80GB HBM3 (81559 MiB),
    16 CPU cores, jax 0.11.2" or "2-core CPU, jax 0.9.2"."""
    if is_accelerator(info):
        count = info.get("count") or 1
        smi = info.get("nvidia_smi", "")
        memory = f" ({smi.split(',', 1)[1].strip()})" if "," in smi else ""
        name = f"{'one' if count == 1 else count} {info['device_kind']}{memory}"
        return f"{name}, {info['cpus']} CPU cores, jax {info['jax']}"
    return f"{info['cpus']}-core CPU, jax {info['jax']}"


def checkout_commit(root: Path) -> str | None:
    """The commit checked out at `root` (with "+changes" when the tree differs), None
    without git."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                              capture_output=True, timeout=10)
        if head.returncode:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, text=True, capture_output=True, timeout=10)
        return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")
    except (OSError, subprocess.TimeoutExpired):
        return None

