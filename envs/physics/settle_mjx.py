"""The MJX backend of envs.physics.settle: B candidates (of one scene or of many) in one program.

`mjx_settle(models, scene_index, qpos, fallen_z, layout, config)` simulates each row with
`mjx.step` in chunks of `check_every` steps inside a `lax.while_loop`, until every row is
at rest (after `min_steps`) or `max_steps`. The model is an argument of the compiled
program (a canonical model, envs.physics.mjx_stack), so every scene of one layout shares it:
one scene's model is broadcast over the rows; stacked models of S scenes are gathered per
row by `scene_index`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from envs.physics.batching import padded_rows
from envs.physics.mjx_import import mjx
from envs.physics.programs import compiled_program, contact
from envs.physics.precision import float32_matmuls


@dataclass(frozen=True)
class SettleLayout:
    """Addresses shared by every scene of a layout (hashable: part of the program key)."""

    qpos_adr: tuple  # object free-joint qpos starts
    dof_adr: tuple  # object dof starts
    obj_geoms: tuple  # geom ids that belong to objects
    ngeom: int  # geoms in the model
    ctrl: tuple  # actuator targets holding the Panda at home


def chunks(config) -> tuple[int, int]:
    """(chunks before the first rest check, maximum chunks) of a SettleConfig."""
    return math.ceil(config.min_steps / config.check_every), math.ceil(
        config.max_steps / config.check_every)


def velocity_index(dof_adr) -> tuple[np.ndarray, np.ndarray]:
    """int[n,3] linear and int[n,3] angular dof indices of each object's free joint."""
    lin = np.asarray(dof_adr)[:, None] + np.arange(3)
    return lin, lin + 3


def _rollout(layout: SettleLayout, config, stacked: bool):
    """The traced program f(models, scene_index, qpos, fallen_z) of one layout and config."""
    lin_idx, ang_idx = velocity_index(layout.dof_adr)
    z_idx = np.asarray(layout.qpos_adr) + 2
    obj_mask = np.zeros(layout.ngeom, bool)
    obj_mask[list(layout.obj_geoms)] = True
    min_chunks, max_chunks = chunks(config)

    def penetration(d):
        found, mask = contact(d), jnp.asarray(obj_mask)
        involved = mask[found.geom[:, 0]] | mask[found.geom[:, 1]]
        return jnp.maximum(jnp.max(jnp.where(involved, -found.dist, 0.0), initial=0.0), 0.0)

    def chunk_one(m, d, depth, first):
        def step(i, carry):
            d, depth = carry
            d = mjx.step(m, d)  # d.contact now holds the contacts of the pre-step state
            return d, jnp.where(first & (i == 0), penetration(d), depth)

        return jax.lax.fori_loop(0, config.check_every, step, (d, depth))

    def finished(d, fallen_z):
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        lin = jnp.linalg.norm(d.qvel[lin_idx], axis=-1)
        ang = jnp.linalg.norm(d.qvel[ang_idx], axis=-1)
        still = (lin < config.rest_lin_vel) & (ang < config.rest_ang_vel)
        return ~finite | jnp.all(still | (d.qpos[z_idx] < fallen_z))

    @float32_matmuls
    def run(models, scene_index, qpos, fallen_z):
        axis = 0 if stacked else None
        m = jax.tree_util.tree_map(lambda x: x[scene_index], models) if stacked else models
        ctrl = jnp.asarray(layout.ctrl, jnp.float32)
        d = jax.vmap(lambda m, q: mjx.make_data(m).replace(qpos=q, ctrl=ctrl),
                     in_axes=(axis, 0))(m, qpos)
        depth = jnp.zeros(qpos.shape[0], qpos.dtype)

        def cond(carry):
            d, _, k = carry
            waiting = (k < min_chunks) | ~jnp.all(jax.vmap(finished)(d, fallen_z))
            return (k < max_chunks) & waiting

        def body(carry):
            d, depth, k = carry
            d, depth = jax.vmap(chunk_one, in_axes=(axis, 0, 0, None))(m, d, depth, k == 0)
            return d, depth, k + 1

        d, depth, k = jax.lax.while_loop(cond, body, (d, depth, jnp.int32(0)))
        return d.qpos, d.qvel, depth, k * config.check_every

    return run


def _program_args(models, scene_index, qpos, fallen_z):
    return (models, jnp.asarray(scene_index, jnp.int32), jnp.asarray(qpos, jnp.float32),
            jnp.asarray(fallen_z, jnp.float32))


def lower_settle(models, scene_index, qpos, fallen_z, layout: SettleLayout, config,
                 stacked: bool):
    """The lowered (uncompiled) program, for inspection (e.g. matmul precisions)."""
    run = _rollout(layout, config, stacked)
    return jax.jit(run).lower(*_program_args(models, scene_index, qpos, fallen_z))


def mjx_settle(models, scene_index, qpos, fallen_z, layout: SettleLayout, config,
               stacked: bool):
    """Settles B rows in one compiled MJX program.

    Args:
      models: one canonical mjx.Model (stacked=False), or S stacked ones (stacked=True).
      scene_index: int[B] scene of each row (ignored unless stacked).
      qpos: f[B, nq] start states; fallen_z: f[B] height below which an object counts as
        fallen (finished for the early exit).
      layout, config: the layout and SettleConfig (part of the program's cache key).
    Returns:
      (qpos f64[B,nq], qvel f64[B,nv], depth f64[B] initial penetration (m), steps int).
    """
    # Pad the batch to a power of two (repeating the last row) to limit recompiles.
    rows = padded_rows(len(qpos))
    args = _program_args(models, np.asarray(scene_index)[rows], np.asarray(qpos)[rows],
                         np.asarray(fallen_z)[rows])
    options = (layout, config.min_steps, config.check_every, config.max_steps,
               config.rest_lin_vel, config.rest_ang_vel, stacked)
    run = compiled_program("settle", _rollout(layout, config, stacked), args,
                           config.fast_compile, options)
    q_end, v_end, depth, steps = (np.asarray(x, np.float64) for x in run(*args))
    k = len(qpos)
    return q_end[:k], v_end[:k], depth[:k], int(steps)
