"""The physics backend choice: `--physics {auto,mjx,c}`, one resolver for every entry point.

"mjx" steps batched scenes in one jitted, vmapped MJX program (on a CPU its mesh-collision
programs take minutes to compile); "c" steps them with C MuJoCo one row at a time on
every core (the CPU path and the oracle the MJX tests compare against). "auto" is C on a
CPU, and on a GPU or TPU the backend measured faster for the job (`AUTO_ON_ACCELERATOR`):
on one NVIDIA H200 with 16 cores (2026-12-23, docs/benchmarks.md) C verified 381
placements/s at batch 1024 (8 objects, 200 steps) against 213/s for MJX with merged mesh
pairs, and 291 against 204 at batch 4096; demonstrations were measured with C only (212
problems/min). The Panda executor keeps MJX there (no measurement says otherwise yet).
"""

from __future__ import annotations

import jax

BACKENDS = ("mjx", "c")  # the resolved backends (what the world runner steps with)
PHYSICS = ("auto",) + BACKENDS  # what a config or a flag may name
DEFAULT_PHYSICS = "auto"  # the default of every physics setting (SettleConfig, ExecutorConfig)
ACCELERATORS = ("gpu", "tpu")  # JAX backends on which "auto" may pick MJX
JOBS = ("settle", "demos", "executor")  # what the physics is for
AUTO_ON_ACCELERATOR = {"settle": "c", "demos": "c", "executor": "mjx"}  # measured (above)


def check_physics(name, what: str = "physics") -> str:
    """`name` if it is one of PHYSICS, else a ValueError naming `what` and the choices."""
    if name not in PHYSICS:
        raise ValueError(f"{what} must be one of {', '.join(PHYSICS)}; got {name!r}")
    return name


def check_backend(name) -> str:
    """`name` if it is one of BACKENDS (a resolved backend), else a ValueError."""
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    return name


def resolve_physics(name: str, job: str = "executor") -> str:
    """"mjx" or "c" for a PHYSICS name and a job of `JOBS` ("auto": C on a CPU, else the
    job's entry of `AUTO_ON_ACCELERATOR`)."""
    check_physics(name)
    if job not in JOBS:
        raise ValueError(f"physics job must be one of {JOBS}, got {job!r}")
    if name == "auto":
        return AUTO_ON_ACCELERATOR[job] if jax.default_backend() in ACCELERATORS else "c"
    return name
