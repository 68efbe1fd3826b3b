"""The MJX world runner as two pure functions over a pytree: `init` and `step_chunk`.

A `World` is S physics models of one layout (envs.physics.world.make_world builds it),
`Rows` are R simulations of its scenes, a `RunSpec` their schedule. `init(world, rows,
spec)` gives the `State` before the first step and `step_chunk(state)` the state after
one more chunk of `spec.check_every` steps (rows that ended are frozen); `running(state)`
says whether another chunk is due. Both are traceable and vmap the rows inside; the
driver (jit, padding, the loop over chunks, the C backend) is envs.physics.world.

Semantics (the same as the C backend's): step t applies the row's control
`ctrl[min(t, T - 1)]`; after each chunk from `spec.min_steps` on, with
`spec.stop_at_rest`, a row ends once every object is at rest or below its `fallen_z`; a
row whose state is not finite ends at once. Contact depth: the deepest penetration (m,
>= 0) of a contact between a geom of the row's `depth_a` and one of `depth_b`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from envs.sim.mjx_import import mjx
from envs.sim.programs import contact


@struct.dataclass
class World:
    """S scenes of one layout as one pytree.

    Attributes:
      mjx_models: mjx.Model with leading axis S_pad >= S (canonical models, the last one
        repeated as padding), or None for the C backend.
      qpos_adr: int32[S, n] object free-joint qpos starts per scene.
      dof_adr: int32[S, n] object free-joint dof starts per scene.
      models: the S mujoco.MjModels (static).
      gather: MJX rows gather their scene's model (False: one scene, its model broadcast).
    """

    mjx_models: Any
    qpos_adr: jnp.ndarray
    dof_adr: jnp.ndarray
    models: tuple = struct.field(pytree_node=False)
    gather: bool = struct.field(pytree_node=False, default=True)


@struct.dataclass
class Rows:
    """R simulations of a World's scenes.

    Attributes:
      scene: int32[R] scene of each row.
      qpos: f[R, nq] start states (qvel starts at zero).
      ctrl: f[R, T, nu] actuator targets per step (step t uses ctrl[:, min(t, T - 1)]).
      fallen_z: f[R] an object whose qpos z is below this counts as at rest (m).
      depth_a, depth_b: bool[R, ngeom] the geom masks whose contacts' depth is measured.
      body: int32[R] body whose position is recorded (spec.record).
      site: int32[R] site whose position is recorded (spec.record).
    """

    scene: jnp.ndarray
    qpos: jnp.ndarray
    ctrl: jnp.ndarray
    fallen_z: jnp.ndarray
    depth_a: jnp.ndarray
    depth_b: jnp.ndarray
    body: jnp.ndarray
    site: jnp.ndarray


@dataclass(frozen=True)
class RunSpec:
    """How rows are stepped (hashable: part of the compiled program's key)."""

    max_steps: int  # step limit per row
    check_every: int = 25  # steps per chunk between end checks
    min_steps: int = 0  # no rest check before this many steps
    stop_at_rest: bool = True  # a row ends once its objects are at rest
    rest_lin_vel: float = 0.01  # an object is at rest below this speed (m/s)
    rest_ang_vel: float = 0.2  # ... and below this angular speed (rad/s)
    record: bool = False  # record depth, body and site positions per step
    fast_compile: bool = False  # MJX: low XLA optimisation (faster compile, slower steps)

    def chunks(self) -> tuple[int, int]:
        """(chunks before the first rest check, most chunks)."""
        return (math.ceil(self.min_steps / self.check_every),
                math.ceil(self.max_steps / self.check_every))


@struct.dataclass
class State:
    """R rows of an MJX run between chunks.

    Attributes:
      model: mjx.Model per row (leading axis R), or one model for every row (axis None).
      rows: the Rows being simulated (float32 / int32 device arrays).
      qpos_adr, dof_adr: int32[R, n] each row's object qpos and dof starts.
      data: mjx.Data with leading axis R.
      done: bool[R] rows that ended.
      steps: int32[R] steps each row simulated.
      start_depth: f32[R] contact depth of the start state (m).
      record: (depth f32[R, L], body_pos f32[R, L, 3], site_pos f32[R, L, 3]), NaN where
        not (yet) recorded; L = spec.max_steps if spec.record else 0.
      chunk: int32[] chunks run.
      spec: the schedule (static).
      model_axis: 0 (a model per row) or None (one broadcast model) (static).
    """

    model: Any
    rows: Rows
    qpos_adr: jnp.ndarray
    dof_adr: jnp.ndarray
    data: Any
    done: jnp.ndarray
    steps: jnp.ndarray
    start_depth: jnp.ndarray
    record: tuple
    chunk: jnp.ndarray
    spec: RunSpec = struct.field(pytree_node=False)
    model_axis: Any = struct.field(pytree_node=False)


def init(world: World, rows: Rows, spec: RunSpec) -> State:
    """The state of `rows` (device arrays, R of them) before their first step."""
    if world.gather:
        model, axis = jax.tree_util.tree_map(lambda x: x[rows.scene], world.mjx_models), 0
    else:
        model, axis = jax.tree_util.tree_map(lambda x: x[0], world.mjx_models), None
    count = rows.qpos.shape[0]
    length = spec.max_steps if spec.record else 0
    data = jax.vmap(lambda m, q, u: mjx.make_data(m).replace(qpos=q, ctrl=u),
                    in_axes=(axis, 0, 0))(model, rows.qpos, rows.ctrl[:, 0])
    nan = lambda *shape: jnp.full((count, length) + shape, jnp.nan, rows.qpos.dtype)  # noqa: E731
    return State(model=model, rows=rows, qpos_adr=world.qpos_adr[rows.scene],
                 dof_adr=world.dof_adr[rows.scene], data=data,
                 done=jnp.zeros(count, bool), steps=jnp.zeros(count, jnp.int32),
                 start_depth=jnp.zeros(count, rows.qpos.dtype), record=(nan(), nan(3), nan(3)),
                 chunk=jnp.int32(0), spec=spec, model_axis=axis)


def running(state: State) -> jnp.ndarray:
    """bool[]: a row is still running and the step limit is not reached."""
    return (state.chunk < state.spec.chunks()[1]) & ~jnp.all(state.done)


def _select(keep, new, old):
    """Per row: `new` where keep[row], else `old` (pytrees with a leading row axis)."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(keep.reshape((-1,) + (1,) * (x.ndim - 1)), x, y), new, old)


def _depth(d, a, b):
    """Deepest penetration (m, >= 0) of a contact of d between a geom of `a` and of `b`."""
    c = contact(d)
    g0, g1 = c.geom[:, 0], c.geom[:, 1]
    hit = (a[g0] & b[g1]) | (a[g1] & b[g0])
    return jnp.maximum(jnp.max(jnp.where(hit, -c.dist, 0.0), initial=0.0), 0.0)


def _at_rest(d, qpos_adr, dof_adr, fallen_z, spec: RunSpec):
    lin = jnp.linalg.norm(d.qvel[dof_adr[:, None] + jnp.arange(3)], axis=-1)
    ang = jnp.linalg.norm(d.qvel[dof_adr[:, None] + 3 + jnp.arange(3)], axis=-1)
    still = (lin < spec.rest_lin_vel) & (ang < spec.rest_ang_vel)
    return jnp.all(still | (d.qpos[qpos_adr + 2] < fallen_z))


def _finite(d):
    return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))


def _record(record, new, rows: Rows, depth, ok, t):
    """The per-step records with step t of the rows `ok` written."""
    body_pos = jax.vmap(lambda n, i: n.xpos[i])(new, rows.body)
    site_pos = jax.vmap(lambda n, i: n.site_xpos[i])(new, rows.site)
    put = lambda buf, x, okk: jax.lax.dynamic_update_index_in_dim(  # noqa: E731
        buf, jnp.where(okk, x, jax.lax.dynamic_index_in_dim(buf, t, 1, keepdims=False)), t, 1)
    rd, rb, rs = record
    return put(rd, depth, ok), put(rb, body_pos, ok[:, None]), put(rs, site_pos, ok[:, None])


def step_chunk(state: State) -> State:
    """`state` after one more chunk of spec.check_every steps (module docstring)."""
    spec, rows, axis = state.spec, state.rows, state.model_axis
    horizon = rows.ctrl.shape[1]
    # Rows are frozen step by step only where needed (records, or a last partial chunk);
    # else once per chunk, which saves a select of the whole state per step.
    per_step = spec.record or spec.max_steps % spec.check_every != 0
    step_rows = jax.vmap(lambda m, d, u, a, b: (lambda n: (n, _depth(n, a, b)))(
        mjx.step(m, d.replace(ctrl=u))), in_axes=(axis, 0, 0, 0, 0))
    k = state.chunk

    def one_step(i, inner):
        d, done, start_depth, record = inner
        t = k * spec.check_every + i
        live = ~done & (t < spec.max_steps)
        u = jax.lax.dynamic_index_in_dim(rows.ctrl, jnp.minimum(t, horizon - 1), 1,
                                         keepdims=False)
        new, depth = step_rows(state.model, d, u, rows.depth_a, rows.depth_b)
        start_depth = jnp.where(t == 0, depth, start_depth)
        if not per_step:  # rows that ended are restored after the chunk
            return new, done, start_depth, record
        bad = live & ~jax.vmap(lambda n: jnp.all(jnp.isfinite(n.qpos)))(new)
        if spec.record:
            record = _record(record, new, rows, depth, live & ~bad, t)
        return _select(live, new, d), done | bad, start_depth, record

    running_rows = ~state.done
    d, done, start_depth, record = jax.lax.fori_loop(
        0, spec.check_every, one_step, (state.data, state.done, state.start_depth, state.record))
    if not per_step:
        d = _select(running_rows, d, state.data)
    k = k + 1
    steps = jnp.where(running_rows, jnp.minimum(k * spec.check_every, spec.max_steps),
                      state.steps)
    end = ~jax.vmap(_finite)(d)
    if spec.stop_at_rest:
        rest = jax.vmap(lambda d, q, v, z: _at_rest(d, q, v, z, spec))(
            d, state.qpos_adr, state.dof_adr, rows.fallen_z)
        end = end | ((k >= spec.chunks()[0]) & rest)
    return state.replace(data=d, done=done | end, steps=steps, start_depth=start_depth,
                         record=record, chunk=k)
