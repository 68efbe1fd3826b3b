"""MJX backend of the executor: B executions of one scene in one jitted, vmapped rollout.

Each execution is a jax.lax.scan of `mjx.step` over its control schedule, recording the
moved object, the TCP and the arm's penetration per step: the records of the C backend
(envs.executor_sim._run_c), for the same outcome rules (envs.executor_sim.classify). For
the GPU: compiling convex-mesh collisions takes minutes on a small CPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.batching import padded_rows
from envs.executor_config import ExecutorConfig
from envs.executor_sim import _arm_hits, _Engine, _other_geoms
from envs.mjx_programs import compile_cached, contact
from envs.precision import float32_matmuls

_MJX_RUNNERS: dict = {}


def _mjx_runner(engine: _Engine, batch: int, steps: int, config: ExecutorConfig,
                lower_only: bool = False):
    """Compiled f(qpos f[B,nq], ctrl f[B,T,nu], body int[B], other bool[B,ngeom]) ->
    (qpos f[B,nq], obj_pos f[B,T,3], tcp f[B,T,3], depth f[B,T]).

    lower_only: return the traced and lowered program without compiling it (a cheap check
    that the MJX program builds, e.g. on a CPU where compiling takes very long).
    """
    from mujoco import mjx

    key = (id(engine), batch, steps, config.fast_compile)
    if key in _MJX_RUNNERS and not lower_only:
        return _MJX_RUNNERS[key]
    mjx_model = mjx.put_model(engine.model)
    arm = jnp.asarray(engine.arm_geoms)
    site = engine.tcp_site

    @float32_matmuls
    def one(qpos, ctrl, body, other):
        d0 = mjx.make_data(mjx_model).replace(qpos=qpos)
        d0 = mjx.forward(mjx_model, d0)

        def step(d, u):
            d = mjx.step(mjx_model, d.replace(ctrl=u))
            c = contact(d)
            hit = _arm_hits(arm, other, c.geom)
            depth = jnp.maximum(jnp.max(jnp.where(hit, -c.dist, 0.0), initial=0.0), 0.0)
            return d, (d.xpos[body], d.site_xpos[site], depth)

        d, rec = jax.lax.scan(step, d0, ctrl)
        return (d.qpos,) + rec

    run = jax.jit(jax.vmap(one))
    specs = (jax.ShapeDtypeStruct((batch, engine.model.nq), jnp.float32),
             jax.ShapeDtypeStruct((batch, steps, engine.model.nu), jnp.float32),
             jax.ShapeDtypeStruct((batch,), jnp.int32),
             jax.ShapeDtypeStruct((batch, engine.model.ngeom), jnp.bool_))
    lowered = run.lower(*specs)
    if lower_only:
        return lowered
    return compile_cached(lowered, config.fast_compile, _MJX_RUNNERS, key, engine)


def _run_mjx(engine: _Engine, qpos0: np.ndarray, ctrls: list, objs, config: ExecutorConfig
             ) -> list[tuple]:
    """Replays B schedules `ctrls` (each f[T,9], one T) from `qpos0` f[B,nq] in one rollout.

    objs int[B] moved objects. Returns, per row, (qpos f64[nq] at the end, obj_pos
    f64[T,3], tcp f64[T,3], depth f64[T]) as `envs.executor_sim._run_c`.
    """
    steps = len(ctrls[0])
    # Pad the batch to a power of two (repeating the last row) to limit recompiles.
    rows = padded_rows(len(ctrls))
    full = np.zeros((len(rows), steps, engine.model.nu))
    full[:, :, engine.ctrl_index] = np.stack([ctrls[r] for r in rows])
    other = np.stack([_other_geoms(engine, objs[r]) for r in rows])
    run = _mjx_runner(engine, len(rows), steps, config)
    res = run(jnp.asarray(qpos0[rows], jnp.float32), jnp.asarray(full, jnp.float32),
              jnp.asarray(engine.obj_bodies[np.asarray(objs)[rows]], jnp.int32),
              jnp.asarray(other))
    res = [np.asarray(r, np.float64) for r in res]
    return [tuple(r[b] for r in res) for b in range(len(ctrls))]
