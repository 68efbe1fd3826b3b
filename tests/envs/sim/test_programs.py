"""Compile-and-cache helper shared by the MJX settle and executor programs."""

import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from envs.sim.cache import CACHE, CAPACITY
from envs.sim.programs import compiled_program, signature
from nerp_jax import compile_cache


def test_programs_are_shared_by_argument_signature():
    calls = []

    def affine(x, scale):
        calls.append(1)  # traced once per compile
        return scale * x + 1.0

    before = CACHE.size("program")
    first = compiled_program("affine-test", affine, (jnp.arange(3.0), jnp.float32(2.0)), False)
    again = compiled_program("affine-test", affine, (jnp.ones(3), jnp.float32(5.0)), False)
    assert again is first and len(calls) == 1  # same shapes and dtypes: the same program
    np.testing.assert_allclose(again(jnp.ones(3), jnp.float32(5.0)), [6.0, 6.0, 6.0])
    other = compiled_program("affine-test", affine, (jnp.arange(4.0), jnp.float32(2.0)), True)
    assert other is not first and len(calls) == 2
    np.testing.assert_allclose(other(jnp.arange(4.0), jnp.float32(2.0)), [1.0, 3.0, 5.0, 7.0])
    assert CACHE.size("program") == min(before + 2, CAPACITY["program"])
    assert signature(jnp.ones(3)) != signature(jnp.ones(4))
    assert signature({"a": jnp.ones(3)}) != signature({"b": jnp.ones(3)})


def test_cache_drops_least_recently_used(monkeypatch):
    monkeypatch.setitem(CACHE.capacity, "program", 2)
    fns = [compiled_program(f"p{k}", lambda x: x + k, (jnp.ones(2),), True) for k in range(3)]
    assert CACHE.size("program") == 2
    assert compiled_program("p2", None, (jnp.ones(2),), True) is fns[2]  # still cached
    np.testing.assert_allclose(fns[0](jnp.ones(2)), [1.0, 1.0])


_CACHE_PROBE = """
import sys, jax, jax.numpy as jnp
from envs.sim.programs import compiled_program
from nerp_jax.compile_cache import enable_compilation_cache
events = []
jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
enable_compilation_cache(sys.argv[1], min_compile_seconds=0.0)
run = compiled_program("probe", lambda x: jnp.cumsum(jnp.sin(x) * 3.0), (jnp.ones(7),), False)
hits = "/jax/compilation_cache/cache_hits" in events
print(float(run(jnp.ones(7))[-1]), "hit" if hits else "miss")
"""


def test_persistent_cache_serves_a_second_process(tmp_path):
    """The first process compiles and stores the program; a second one loads it."""
    cache = tmp_path / "xla"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    runs = [subprocess.run([sys.executable, "-c", _CACHE_PROBE, str(cache)], env=env,
                           capture_output=True, text=True, timeout=120) for _ in range(2)]
    outputs = [r.stdout.split() for r in runs]
    assert all(r.returncode == 0 for r in runs), [r.stderr[-500:] for r in runs]
    expected = float(np.cumsum(np.sin(np.ones(7)) * 3.0)[-1])
    assert [o[1] for o in outputs] == ["miss", "hit"]
    np.testing.assert_allclose([float(o[0]) for o in outputs], expected, rtol=1e-6)
    assert any(cache.iterdir())


def test_cache_directory_must_be_a_directory(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        compile_cache.enable_compilation_cache(str(tmp_path / "file"))
    with pytest.raises(ValueError, match="min_compile_seconds"):
        compile_cache.enable_compilation_cache(str(tmp_path / "d"), min_compile_seconds=-1)
