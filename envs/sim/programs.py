"""Compiling and caching the simulator's MJX programs (settle and executor rollouts).

The programs take their (canonical, envs.sim.mjx_stack) MJX model as an argument, so one
compiled program serves every scene of a layout: the cache key is the structure and
shapes of the arguments, not the scene.
"""

import jax
import numpy as np

from envs.sim.cache import CACHE


# Low XLA optimisation: compiles about 4x faster, steps slower.
FAST_COMPILE_OPTIONS = {"xla_backend_optimization_level": 0,
                        "xla_llvm_disable_expensive_passes": True}


def contact(data):
    """The contacts of an mjx.Data (a public field in older MJX, under `_impl` in newer)."""
    impl = getattr(data, "_impl", None)
    return impl.contact if impl is not None and hasattr(impl, "contact") else data.contact


def signature(*args):
    """Hashable structure, shapes and dtypes of a program's arguments (pytrees)."""
    leaves, treedef = jax.tree_util.tree_flatten(args)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves)


def compiled_program(name: str, fn, args, fast_compile: bool, options=()):
    """`jax.jit(fn)` compiled for `args` (arrays or ShapeDtypeStructs), cached (kind
    "program" of envs.sim.cache.CACHE) by name, argument signature, `options` (hashable
    settings `fn` closes over) and fast_compile."""
    key = (name, signature(*args), tuple(options), fast_compile)
    return CACHE.get_or_build("program", key, lambda: jax.jit(fn).lower(*args).compile(
        FAST_COMPILE_OPTIONS if fast_compile else None))
