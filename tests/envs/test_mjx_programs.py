"""Compile-and-cache helper shared by the MJX settle and executor programs."""

import jax.numpy as jnp
import numpy as np

from envs import mjx_programs
from envs.mjx_programs import cached_programs, compiled_program, signature


def test_programs_are_shared_by_argument_signature():
    calls = []

    def affine(x, scale):
        calls.append(1)  # traced once per compile
        return scale * x + 1.0

    before = cached_programs()
    first = compiled_program("affine-test", affine, (jnp.arange(3.0), jnp.float32(2.0)), False)
    again = compiled_program("affine-test", affine, (jnp.ones(3), jnp.float32(5.0)), False)
    assert again is first and len(calls) == 1  # same shapes and dtypes: the same program
    np.testing.assert_allclose(again(jnp.ones(3), jnp.float32(5.0)), [6.0, 6.0, 6.0])
    other = compiled_program("affine-test", affine, (jnp.arange(4.0), jnp.float32(2.0)), True)
    assert other is not first and len(calls) == 2
    np.testing.assert_allclose(other(jnp.arange(4.0), jnp.float32(2.0)), [1.0, 3.0, 5.0, 7.0])
    assert cached_programs() == min(before + 2, mjx_programs.MAX_PROGRAMS)
    assert signature(jnp.ones(3)) != signature(jnp.ones(4))
    assert signature({"a": jnp.ones(3)}) != signature({"b": jnp.ones(3)})


def test_cache_drops_least_recently_used(monkeypatch):
    monkeypatch.setattr(mjx_programs, "_PROGRAMS", type(mjx_programs._PROGRAMS)())
    monkeypatch.setattr(mjx_programs, "MAX_PROGRAMS", 2)
    fns = [compiled_program(f"p{k}", lambda x: x + k, (jnp.ones(2),), True) for k in range(3)]
    assert cached_programs() == 2
    assert compiled_program("p2", None, (jnp.ones(2),), True) is fns[2]  # still cached
    np.testing.assert_allclose(fns[0](jnp.ones(2)), [1.0, 1.0])
