"""Full float32 matmuls for geometry and physics traced on GPUs.

GPUs with tensor cores run float32 matmuls as TensorFloat32 by default (a 10-bit mantissa,
about 5e-4 relative error). That suits the networks but not a kinematic chain: seven
chained joint transforms put the Panda's tool point millimetres off, inverse kinematics
misses its 1 mm tolerance and every placement reads as unreachable. The simulator's
traced code (kinematics, MJX settle and executor rollouts, the ray-cast camera) therefore
runs its matmuls at full float32 precision; the CPU computes them that way anyway.
"""

import functools

import jax

PRECISION = "highest"  # jax_default_matmul_precision inside the wrapped functions


def float32_matmuls(fn):
    """`fn` with every matmul it traces at full float32 precision (shapes unchanged)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision(PRECISION):
            return fn(*args, **kwargs)

    return wrapped
