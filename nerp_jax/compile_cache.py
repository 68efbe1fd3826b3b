"""JAX's persistent compilation cache, on by default in the user's cache directory.

Importing `nerp_jax` points JAX's persistent compilation cache at
`$NERP_JAX_CACHE_DIR`, else `$XDG_CACHE_HOME/nerp_jax/jax`, else `~/.cache/nerp_jax/jax`,
so that a second process loads the compiled planner (and the simulator's MJX programs)
instead of running XLA again. It leaves alone a cache directory the user configured
already, and `NERP_JAX_CACHE_DIR=off` turns it off.
"""

from __future__ import annotations

import os

import jax

CACHE_ENV = "NERP_JAX_CACHE_DIR"
OFF_VALUES = ("", "0", "off", "none", "false")


def default_cache_dir() -> str | None:
    """The cache directory to use by default (None: the user turned it off)."""
    if CACHE_ENV in os.environ:
        value = os.environ[CACHE_ENV]
        return None if value.strip().lower() in OFF_VALUES else value
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "nerp_jax", "jax")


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
