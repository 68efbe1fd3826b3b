"""JAX's persistent compilation cache, on by default in the user's cache directory.

Importing `nerp_jax` points JAX's persistent compilation cache at
`$NERP_JAX_CACHE_DIR`, else `$XDG_CACHE_HOME/nerp_jax/jax/<host>`, else
`~/.cache/nerp_jax/jax/<host>`, so that a second process loads the compiled planner (and
the simulator's MJX programs) instead of running XLA again. It leaves alone a cache
directory the user configured already, and `NERP_JAX_CACHE_DIR=off` turns it off.

`<host>` names the CPU (`host_tag`: its model and instruction-set flags): JAX's cache
key does not include them, so one cache directory shared by machines of different CPUs
(a home directory on a cluster) would hand one CPU's XLA:CPU programs to another, which
may not run their instructions (SIGILL). With one folder per CPU that cannot happen.

XLA:CPU's loader still logs, at level E, "Target machine feature +prefer-no-gather is
not supported on the host machine ... could lead to execution errors such as SIGILL"
for every cached program it loads on a host with AVX-512: XLA adds the tuning
preferences prefer-no-gather and prefer-no-scatter to such hosts' compile features, and
the loader then compares them with the host's instruction sets, which never list them.
The programs of the per-CPU folder were compiled for this very CPU, so these lines are
benign. They are C++ log lines, read once when jaxlib loads: `TF_CPP_MIN_LOG_LEVEL=3`
in the environment of the process (set before jax is imported) hides them, with every
other XLA C++ log line below FATAL.
"""

from __future__ import annotations

import hashlib
import os
import platform

import jax

CACHE_ENV = "NERP_JAX_CACHE_DIR"
OFF_VALUES = ("", "0", "off", "none", "false")


def default_cache_dir() -> str | None:
    """The cache directory to use by default (None: the user turned it off)."""
    if CACHE_ENV in os.environ:
        value = os.environ[CACHE_ENV]
        return None if value.strip().lower() in OFF_VALUES else value
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "nerp_jax", "jax", host_tag())


def host_tag(cpuinfo: str = "/proc/cpuinfo") -> str:
    """A short name of this machine's CPU: its architecture and a digest of its model
    name and instruction-set flags (read from `cpuinfo` where it exists, else
    `platform.processor()`), the same on every machine with this CPU."""
    parts = [platform.machine(), platform.processor()]
    try:
        with open(cpuinfo) as f:
            lines = f.read().splitlines()
    except OSError:
        lines = []
    for key in ("model name", "flags", "Features"):  # x86 and arm spell them differently
        found = next((ln.split(":", 1)[1] for ln in lines if ln.split(":")[0].strip() == key), "")
        parts.append(" ".join(sorted(found.split())))
    digest = hashlib.sha256("\n".join(parts).encode()).hexdigest()[:12]
    return f"{platform.machine() or 'cpu'}-{digest}"


def enable_compilation_cache(directory: str, min_compile_seconds: float = 1.0) -> None:
    """Turns on JAX's persistent compilation cache in `directory` (created if missing):
    every later compile of this process that took at least `min_compile_seconds` is stored
    there, and another process with the same directory, program and backend loads it
    instead of running XLA again (tracing still runs)."""
    if min_compile_seconds < 0:
        raise ValueError(f"min_compile_seconds must be >= 0, got {min_compile_seconds}")
    path = os.path.abspath(os.path.expanduser(directory))
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"compilation cache {directory!r} exists and is not a directory")
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))


def enable_default_cache() -> str | None:
    """Enables the cache in `default_cache_dir()` unless one is configured or it is off;
    returns the directory in use (None: no cache). A directory that cannot be made
    leaves the cache off rather than failing the import."""
    configured = jax.config.jax_compilation_cache_dir
    if configured:
        return configured
    directory = default_cache_dir()
    if directory is None:
        return None
    try:
        enable_compilation_cache(directory)
    except (OSError, ValueError):
        return None
    return jax.config.jax_compilation_cache_dir
