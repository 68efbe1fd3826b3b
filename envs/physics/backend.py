"""The physics backend choice: `--physics {auto,mjx,c}`, one resolver for every entry point.

"mjx" steps batched scenes in one jitted, vmapped MJX program (fast on a GPU or TPU, where
it pays; on a CPU its mesh-collision programs take minutes to compile); "c" steps them
with C MuJoCo one row at a time (fast for small batches, the CPU path and the oracle the
MJX tests compare against). "auto" is MJX when JAX's default backend is a GPU or a TPU,
else C.
"""

from __future__ import annotations

import jax

BACKENDS = ("mjx", "c")  # the resolved backends (what the world runner steps with)
PHYSICS = ("auto",) + BACKENDS  # what a config or a flag may name
DEFAULT_PHYSICS = "auto"  # the default of every physics setting (SettleConfig, ExecutorConfig)
ACCELERATORS = ("gpu", "tpu")  # JAX backends on which "auto" picks MJX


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


def resolve_physics(name: str) -> str:
    """"mjx" or "c" for a PHYSICS name ("auto": MJX on a GPU or TPU, else C)."""
    check_physics(name)
    if name == "auto":
        return "mjx" if jax.default_backend() in ACCELERATORS else "c"
    return name
