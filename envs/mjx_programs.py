"""Compiling and caching the simulator's MJX programs (settle and executor rollouts)."""

import weakref

# Low XLA optimisation: compiles about 4x faster, steps slower.
FAST_COMPILE_OPTIONS = {"xla_backend_optimization_level": 0,
                        "xla_llvm_disable_expensive_passes": True}


def contact(data):
    """The contacts of an mjx.Data (a public field in older MJX, under `_impl` in newer)."""
    return data.contact if hasattr(data, "contact") else data._impl.contact


def compile_cached(lowered, fast_compile: bool, cache: dict, key, owner):
    """Compiles a lowered program (FAST_COMPILE_OPTIONS when fast_compile) into cache[key];
    the entry is dropped when `owner` (the engine it was built for) is collected."""
    compiled = lowered.compile(FAST_COMPILE_OPTIONS if fast_compile else None)
    cache[key] = compiled
    weakref.finalize(owner, cache.pop, key, None)
    return compiled
