"""Compile-and-cache helper shared by the MJX settle and executor runners."""

import gc

import jax
import jax.numpy as jnp
import numpy as np

from envs.mjx_programs import compile_cached


class _Owner:
    """Stands in for an engine: the cache entry lives as long as it does."""


def test_compiled_program_is_cached_until_its_owner_goes():
    lowered = jax.jit(lambda x: 2.0 * x + 1.0).lower(jax.ShapeDtypeStruct((3,), jnp.float32))
    cache, owner = {}, _Owner()
    for fast in (False, True):
        compiled = compile_cached(lowered, fast, cache, ("k", fast), owner)
        assert cache[("k", fast)] is compiled
        np.testing.assert_allclose(compiled(jnp.arange(3.0)), [1.0, 3.0, 5.0])
    del owner
    gc.collect()
    assert cache == {}
