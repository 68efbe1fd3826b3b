"""MJX backend of the executor: B executions (of one scene or many) in one vmapped rollout.

Each execution is a jax.lax.scan of `mjx.step` over its control schedule, recording the
moved object, the TCP and the arm's penetration per step: the records of the C backend
(envs.robot.sim._run_c), for the same outcome rules (envs.robot.sim.classify). The
model is an argument of the compiled program (a canonical model, envs.physics.mjx_stack), so one
program serves every scene of a layout; rows of several scenes gather their own scene's
model. For the GPU: compiling convex-mesh collisions takes minutes on a small CPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.physics.batching import padded_rows
from envs.robot.config import ExecutorConfig
from envs.robot.sim import _arm_hits, _Engine, _other_geoms
from envs.physics.programs import compiled_program, contact
from envs.physics.mjx_stack import cached_canonical_model, stack_models
from envs.physics.precision import float32_matmuls

def _rollout(arm: tuple, site: int):
    """f(models [B stacked], scene_index int[B], qpos f[B,nq], ctrl f[B,T,nu], body int[B],
    other bool[B,ngeom]) -> (qpos f[B,nq], obj_pos f[B,T,3], tcp f[B,T,3], depth f[B,T])."""
    from envs.physics.mjx_import import mjx

    arm = np.asarray(arm)

    def one(m, qpos, ctrl, body, other):
        d0 = mjx.forward(m, mjx.make_data(m).replace(qpos=qpos))

        def step(d, u):
            d = mjx.step(m, d.replace(ctrl=u))
            c = contact(d)
            hit = _arm_hits(jnp.asarray(arm), other, c.geom)
            depth = jnp.maximum(jnp.max(jnp.where(hit, -c.dist, 0.0), initial=0.0), 0.0)
            return d, (d.xpos[body], d.site_xpos[site], depth)

        d, rec = jax.lax.scan(step, d0, ctrl)
        return (d.qpos,) + rec

    @float32_matmuls
    def run(models, scene_index, qpos, ctrl, body, other):
        rows = jax.tree_util.tree_map(lambda x: x[scene_index], models)
        return jax.vmap(one)(rows, qpos, ctrl, body, other)

    return run


def _arguments(engines, qpos0, ctrls, objs, min_rows: int = 1):
    """Program arguments for rows with engines[b], padded to a bucket of at least
    `min_rows` rows. The distinct scenes' models are stacked and padded to the bucket too,
    so one program serves any mix of scenes (each row gathers its scene's model)."""
    unique = list({id(e): e for e in engines}.values())
    slot = {id(e): i for i, e in enumerate(unique)}
    # Pad the batch to a power of two (repeating the last row) to limit recompiles.
    rows = padded_rows(len(ctrls), min_rows)
    models = stack_models([cached_canonical_model(e.model) for e in unique], size=len(rows))
    first = unique[0]
    full = np.zeros((len(rows), len(ctrls[0]), first.model.nu))
    full[:, :, first.ctrl_index] = np.stack([ctrls[r] for r in rows])
    other = np.stack([_other_geoms(engines[r], objs[r]) for r in rows])
    body = [engines[r].obj_bodies[objs[r]] for r in rows]
    args = (models, jnp.asarray([slot[id(engines[r])] for r in rows], jnp.int32),
            jnp.asarray(qpos0[rows], jnp.float32), jnp.asarray(full, jnp.float32),
            jnp.asarray(body, jnp.int32), jnp.asarray(other))
    return args


def _program_options(engine: _Engine) -> tuple:
    """(arm geom mask, TCP site): what the rollout closes over, its cache key."""
    return tuple(bool(a) for a in engine.arm_geoms), int(engine.tcp_site)


def lower_rollout(engines, qpos0, ctrls, objs):
    """The lowered (uncompiled) rollout, for inspection (e.g. matmul precisions)."""
    args = _arguments(engines, qpos0, ctrls, objs)
    return jax.jit(_rollout(*_program_options(engines[0]))).lower(*args)


def _run_mjx(engines, qpos0: np.ndarray, ctrls: list, objs, config: ExecutorConfig
             ) -> list[tuple]:
    """Replays B schedules `ctrls` (each f[T,9], one T) from `qpos0` f[B,nq] in one rollout.

    engines: B executor engines (one per row; several scenes must share a layout), objs
    int[B] moved objects. Returns, per row, (qpos f64[nq] at the end, obj_pos f64[T,3],
    tcp f64[T,3], depth f64[T]) as `envs.robot.sim._run_c`.
    """
    if len({len(c) for c in ctrls}) != 1:
        raise ValueError("the MJX executor needs control schedules of one length")
    args = _arguments(engines, qpos0, ctrls, objs, config.min_rows)
    options = _program_options(engines[0])
    run = compiled_program("executor", _rollout(*options), args, config.fast_compile, options)
    res = [np.asarray(r, np.float64) for r in run(*args)]
    return [tuple(r[b] for r in res) for b in range(len(ctrls))]
