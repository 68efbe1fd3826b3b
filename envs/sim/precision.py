"""Full float32 matmuls for geometry and physics traced on GPUs.

GPUs with tensor cores run float32 matmuls as TensorFloat32 by default (a 10-bit mantissa,
about 5e-4 relative error). That suits the networks but not a kinematic chain: seven
chained joint transforms put the Panda's tool point millimetres off, inverse kinematics
misses its 1 mm tolerance and every placement reads as unreachable. The simulator's
traced code (kinematics, MJX settle and executor rollouts, the ray-cast camera) therefore
runs its matmuls at full float32 precision; the CPU computes them that way anyway.

MJX's convex-mesh collision (its separating-axis test) asks for `Precision.HIGH` in its
own dots, which a context default does not override, and which the GPU runs at reduced
precision: on an H100 a box resting on the table then reported a contact 13 cm deep and
was thrown off its spot (the CPU gave no contact). `install_highest_dots` (one of the
patches of envs.sim.patches, installed by `envs.sim.patches.install()`, never on import)
therefore gives MJX's convex collision module a jax.numpy whose `dot` always runs at
HIGHEST precision.
"""

import functools

import jax
import jax.numpy as jnp

PRECISION = "highest"  # jax_default_matmul_precision inside the wrapped functions


def float32_matmuls(fn):
    """`fn` with every matmul it traces at full float32 precision (shapes unchanged)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision(PRECISION):
            return fn(*args, **kwargs)

    return wrapped


class HighestDotNumpy:
    """jax.numpy, except that `dot` runs at HIGHEST precision whatever it is asked for."""

    def __getattr__(self, name):
        return getattr(jnp, name)

    @staticmethod
    def dot(a, b, *, precision=None, preferred_element_type=None, **kwargs):
        del precision  # HIGH and DEFAULT are reduced precision on GPUs
        return jnp.dot(a, b, precision=jax.lax.Precision.HIGHEST,
                       preferred_element_type=preferred_element_type, **kwargs)


def install_highest_dots() -> None:
    """MJX's convex collision module gets `HighestDotNumpy` as its jax.numpy (idempotent)."""
    from envs.sim.mjx_import import mjx  # noqa: F401  (loads mujoco.mjx quietly first)
    from mujoco.mjx._src import collision_convex

    if not highest_dots_installed():
        collision_convex.jp = HighestDotNumpy()


def highest_dots_installed() -> bool:
    """MJX's convex collisions run their dots at HIGHEST precision."""
    from envs.sim.mjx_import import mjx  # noqa: F401
    from mujoco.mjx._src import collision_convex

    return isinstance(collision_convex.jp, HighestDotNumpy)
