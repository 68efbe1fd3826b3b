"""One batched physics runner: S scenes of one layout as one pytree, stepped by MJX or C.

A `World` is S physics models of one layout (the same bodies, joints and geoms: in this
project, the same object count) with per-scene metadata arrays (object qpos and dof
addresses). For MJX it holds the models' canonical forms stacked and padded
(envs.sim.mjx_stack), for C MuJoCo the MjModels. `Rows` are R simulations (scene x
candidate): each names its scene, start state, control schedule and what to watch.
`run(world, rows, spec, backend)` steps every row with one semantics on both backends:

- at most `spec.max_steps` steps, in chunks of `spec.check_every`; step t applies the
  row's control `ctrl[min(t, T - 1)]` (T = 1: a held target);
- after each chunk from `spec.min_steps` on, with `spec.stop_at_rest`, a row ends once
  every object is at rest (below both speed thresholds) or below the row's `fallen_z`;
  a row whose state is not finite ends at once;
- contact depth: the deepest penetration (m, >= 0) of a contact between a geom of the
  row's mask `depth_a` and one of `depth_b`; `start_depth` is that of the start state
  (the first step's contacts); with `spec.record`, the depth, the watched body's position
  and the watched site's position are recorded at every step (NaN after a row ended).

MJX: one jitted program per (layout, spec, padded shapes): rows are vmapped inside a
lax.while_loop over chunks; a row that ended is frozen (a select) and the loop stops
when every row has ended, so a row's result does not depend on its batch. C MuJoCo: the
same schedule row by row with `mujoco.mj_step` (threads optional: MuJoCo releases the
GIL while it steps); it is the oracle the MJX tests compare against, and the CPU path.

The MJX runner itself is envs.sim.runner (pure `init` and `step_chunk` over a pytree
State); this module is its driver (padding, jit, the loop over chunks) and the C backend.
`cached_world` keeps Worlds in the simulator's one cache (envs.sim.cache.CACHE).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from envs.physics.backend import check_backend
from envs.sim import patches, runner
from envs.sim.batching import bucket_size, padded_rows
from envs.sim.cache import CACHE
from envs.sim.mjx_stack import cached_canonical_model, stack_models
from envs.sim.precision import float32_matmuls
from envs.sim.programs import compiled_program
from envs.sim.runner import Rows, RunSpec, World

def make_world(models: Sequence[mujoco.MjModel], qpos_adr, dof_adr, backend: str,
               size: int | None = None, max_geom_pairs: int = -1,
               merge_mesh_pairs: bool = False) -> World:
    """A World of S models of one layout.

    Args:
      models: S >= 1 MjModels with the same layout (nq, nv, nu, ngeom, object count).
      qpos_adr, dof_adr: S int arrays [n] (or one int[S, n]) of object joint addresses.
      backend: "mjx" (stacks canonical models, padded to a power of two) or "c".
      size: MJX: pad the stacked axis to at least this many models, and always gather
        (so any mix of up to `size` scenes shares one compiled program); None: a single
        scene's model is broadcast over the rows.
      max_geom_pairs: MJX: narrowphase for only this many closest geom pairs per pair
        type (envs.sim.mjx_stack.canonical_model; -1: all).
      merge_mesh_pairs: MJX: one collision call per geom-type pair, not per mesh pair
        (envs.sim.mesh_merge).
    Raises:
      ValueError: no models, an unknown backend, or models of several layouts.
    """
    models = tuple(models)
    if not models:
        raise ValueError("a World needs at least one model")
    check_backend(backend)
    sizes = {(m.nq, m.nv, m.nu, m.ngeom, m.nbody) for m in models}
    counts = {len(np.atleast_1d(a)) for a in qpos_adr}
    if len(sizes) > 1 or len(counts) > 1:
        raise ValueError(f"a World needs scenes of one layout (the same object count); got "
                         f"{len(sizes)} model sizes and object counts {sorted(counts)}")
    stacked, slots = None, len(models)
    if backend == "mjx":  # the scene axis is padded too, so varying S compiles few programs
        patches.install()
        slots = max(bucket_size(len(models)), size or 0)
        stacked = stack_models([cached_canonical_model(m, max_geom_pairs, merge_mesh_pairs)
                                for m in models], size=slots)
    pad = np.minimum(np.arange(slots), len(models) - 1)
    return World(mjx_models=stacked,
                 qpos_adr=jnp.asarray(np.asarray(qpos_adr)[pad], jnp.int32),
                 dof_adr=jnp.asarray(np.asarray(dof_adr)[pad], jnp.int32), models=models,
                 gather=len(models) > 1 or size is not None)


def cached_world(models: Sequence[mujoco.MjModel], qpos_adr, dof_adr, backend: str,
                 max_geom_pairs: int = -1, merge_mesh_pairs: bool = False) -> World:
    """`make_world(...)`, kept for the same models (by identity) and settings while they
    live (kind "world" of envs.sim.cache.CACHE), so repeated calls stack models once."""
    key = (backend, int(max_geom_pairs), bool(merge_mesh_pairs))
    return CACHE.get_or_build("world", key, lambda: make_world(
        models, qpos_adr, dof_adr, backend, max_geom_pairs=max_geom_pairs,
        merge_mesh_pairs=merge_mesh_pairs), tuple(models))


def make_rows(scene, qpos, ctrl, depth_a, depth_b=None, fallen_z=None, body=None,
              site=None) -> Rows:
    """Rows with defaults: depth_b all geoms, fallen_z -inf, body and site 0; ctrl f[R, nu]
    (held) or f[R, T, nu]. Inputs are NumPy-like; the result holds NumPy arrays."""
    qpos = np.asarray(qpos, np.float64)
    r = len(qpos)
    ctrl = np.asarray(ctrl, np.float64)
    ctrl = ctrl[:, None] if ctrl.ndim == 2 else ctrl
    depth_a = np.asarray(depth_a, bool)
    depth_b = np.ones_like(depth_a) if depth_b is None else np.asarray(depth_b, bool)
    full = lambda x, v, dt: np.full(r, v, dt) if x is None else np.asarray(x, dt)  # noqa: E731
    return Rows(scene=np.asarray(scene, np.int32), qpos=qpos, ctrl=ctrl,
                fallen_z=full(fallen_z, -np.inf, np.float64), depth_a=depth_a,
                depth_b=depth_b, body=full(body, 0, np.int32), site=full(site, 0, np.int32))


@struct.dataclass
class Outcome:
    """End states and records of R rows (NumPy, float64).

    Attributes:
      qpos: f64[R, nq], qvel: f64[R, nv] states when each row ended.
      steps: int[R] steps each row simulated.
      start_depth: f64[R] contact depth of the start state (m).
      depth: f64[R, max_steps] per-step depth (m); body_pos, site_pos: f64[R, max_steps, 3]
        (world, m); all three empty along the step axis unless spec.record.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    steps: np.ndarray
    start_depth: np.ndarray
    depth: np.ndarray
    body_pos: np.ndarray
    site_pos: np.ndarray


def _check(world: World, rows: Rows, spec: RunSpec) -> None:
    if spec.max_steps < 1 or spec.check_every < 1 or spec.min_steps < 0:
        raise ValueError("RunSpec needs max_steps >= 1, check_every >= 1 and min_steps >= 0")
    model = world.models[0]
    r = len(rows.qpos)
    shapes = {"qpos": (r, model.nq), "depth_a": (r, model.ngeom), "depth_b": (r, model.ngeom)}
    for name, shape in shapes.items():
        if np.shape(getattr(rows, name)) != shape:
            raise ValueError(f"Rows.{name} must have shape {shape}, got "
                             f"{np.shape(getattr(rows, name))}")
    if np.ndim(rows.ctrl) != 3 or np.shape(rows.ctrl)[::2] != (r, model.nu):
        raise ValueError(f"Rows.ctrl must have shape ({r}, T, {model.nu}), got "
                         f"{np.shape(rows.ctrl)}")
    scene = np.asarray(rows.scene)
    if r < 1 or np.any((scene < 0) | (scene >= len(world.models))):
        raise ValueError(f"Rows.scene must index the world's {len(world.models)} scenes")
    if not np.all(np.isfinite(rows.qpos)):
        raise ValueError("Rows.qpos contains NaN or inf")


def run(world: World, rows: Rows, spec: RunSpec, backend: str, threads: int = 1,
        min_rows: int = 1) -> Outcome:
    """Steps every row of `rows` in its scene of `world` (module docstring).

    The driver of the MJX runner: one jitted program runs `runner.step_chunk` while
    `runner.running` from `runner.init`.

    Args:
      world, rows, spec: what to simulate and how.
      backend: "mjx" (one jitted, vmapped program) or "c" (C MuJoCo row by row).
      threads: C: rows stepped in parallel.
      min_rows: MJX: rows padded to at least this many (one compiled shape for varying R).
    Returns:
      Outcome of the R rows.
    """
    _check(world, rows, spec)
    if backend == "mjx":
        if world.mjx_models is None:
            raise ValueError("this World was made for the C backend (make_world(backend='c'))")
        return _run_mjx(world, rows, spec, min_rows)
    check_backend(backend)
    return _run_c(world, rows, spec, threads)


# ---- C MuJoCo ------------------------------------------------------------------------


def _depth_c(data, a: np.ndarray, b: np.ndarray) -> float:
    """Deepest penetration (m, >= 0) of a contact between a geom of `a` and one of `b`."""
    if data.ncon == 0:
        return 0.0
    g = data.contact.geom[: data.ncon]
    hit = (a[g[:, 0]] & b[g[:, 1]]) | (a[g[:, 1]] & b[g[:, 0]])
    if not hit.any():
        return 0.0
    return max(0.0, float(-data.contact.dist[: data.ncon][hit].min()))


def _at_rest_c(qpos, qvel, qpos_adr, dof_adr, fallen_z, spec: RunSpec) -> bool:
    lin = np.linalg.norm(qvel[dof_adr[:, None] + np.arange(3)], axis=-1)
    ang = np.linalg.norm(qvel[dof_adr[:, None] + 3 + np.arange(3)], axis=-1)
    still = (lin < spec.rest_lin_vel) & (ang < spec.rest_ang_vel)
    return bool(np.all(still | (qpos[qpos_adr + 2] < fallen_z)))


def run_row_c(world: World, rows: Rows, r: int, spec: RunSpec, on_step=None) -> tuple:
    """Row r in C MuJoCo: (qpos f64[nq], qvel f64[nv], steps, start depth, depth f64[L],
    body_pos f64[L,3], site_pos f64[L,3]) with L = max_steps if spec.record else 0.

    `on_step(t, model, data)`, if given, is called after every step (e.g. to render; the
    row is then stepped one step at a time).
    """
    s = int(rows.scene[r])
    model = world.models[s]
    qpos_adr, dof_adr = np.asarray(world.qpos_adr[s]), np.asarray(world.dof_adr[s])
    a, b = np.asarray(rows.depth_a[r]), np.asarray(rows.depth_b[r])
    ctrl = np.asarray(rows.ctrl[r], np.float64)
    body, site, fallen_z = int(rows.body[r]), int(rows.site[r]), float(rows.fallen_z[r])
    length = spec.max_steps if spec.record else 0
    depth, body_pos, site_pos = (np.full((length,), np.nan), np.full((length, 3), np.nan),
                                 np.full((length, 3), np.nan))
    data = mujoco.MjData(model)
    data.qpos[:] = rows.qpos[r]
    data.ctrl[:] = ctrl[0]
    mujoco.mj_forward(model, data)
    start_depth = _depth_c(data, a, b)
    min_chunks, _ = spec.chunks()
    stepwise = spec.record or len(ctrl) > 1 or on_step is not None
    t, chunks = 0, 0
    while t < spec.max_steps:
        todo = min(spec.check_every, spec.max_steps - t)
        finite = True
        if stepwise:
            for _ in range(todo):
                data.ctrl[:] = ctrl[min(t, len(ctrl) - 1)]
                mujoco.mj_step(model, data)
                if spec.record:
                    depth[t] = _depth_c(data, a, b)
                    body_pos[t], site_pos[t] = data.xpos[body], data.site_xpos[site]
                if on_step is not None:
                    on_step(t, model, data)
                t += 1
                if not np.isfinite(data.qpos).all():
                    if spec.record:
                        depth[t - 1:], body_pos[t - 1:], site_pos[t - 1:] = np.nan, np.nan, np.nan
                    finite = False
                    break
        else:
            mujoco.mj_step(model, data, nstep=todo)
            t += todo
        chunks += 1
        finite = finite and np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
        if not finite:
            break
        if (spec.stop_at_rest and chunks >= min_chunks
                and _at_rest_c(data.qpos, data.qvel, qpos_adr, dof_adr, fallen_z, spec)):
            break
    return (data.qpos.copy(), data.qvel.copy(), t, start_depth, depth, body_pos, site_pos)


def _run_c(world: World, rows: Rows, spec: RunSpec, threads: int) -> Outcome:
    count = len(rows.qpos)
    one = lambda r: run_row_c(world, rows, r, spec)  # noqa: E731
    if threads > 1 and count > 1:
        with ThreadPoolExecutor(min(threads, count)) as pool:
            outs = list(pool.map(one, range(count)))
    else:
        outs = [one(r) for r in range(count)]
    q, v, steps, start, depth, body, site = zip(*outs)
    return Outcome(qpos=np.stack(q), qvel=np.stack(v), steps=np.asarray(steps),
                   start_depth=np.asarray(start), depth=np.stack(depth),
                   body_pos=np.stack(body), site_pos=np.stack(site))


# ---- MJX -----------------------------------------------------------------------------


def _program(spec: RunSpec, single: bool):
    """The traced program f(stacked models, qpos_adr, dof_adr, rows) -> outputs of one spec
    (single: one scene, its model broadcast over the rows instead of gathered per row).
    The MjModels are not arguments, so every scene of a layout shares the program."""

    @float32_matmuls
    def program(models, scene_qpos_adr, scene_dof_adr, rows: Rows):
        world = World(mjx_models=models, qpos_adr=scene_qpos_adr, dof_adr=scene_dof_adr,
                      models=(), gather=not single)
        state = jax.lax.while_loop(runner.running, runner.step_chunk,
                                   runner.init(world, rows, spec))
        return (state.data.qpos, state.data.qvel, state.steps, state.start_depth) + state.record

    return program


def mjx_arguments(world: World, rows: Rows, min_rows: int):
    """The program's arguments: the world's arrays and the rows as float32 device arrays,
    padded to a power of two rows (the last repeated) so varying R compiles few programs."""
    pad = padded_rows(len(rows.qpos), min_rows)
    f32 = lambda x: jnp.asarray(np.asarray(x)[pad], jnp.float32)  # noqa: E731
    take = lambda x, dt: jnp.asarray(np.asarray(x)[pad], dt)  # noqa: E731
    padded = Rows(scene=take(rows.scene, jnp.int32), qpos=f32(rows.qpos), ctrl=f32(rows.ctrl),
                  fallen_z=f32(np.maximum(rows.fallen_z, -1e9)),
                  depth_a=take(rows.depth_a, bool), depth_b=take(rows.depth_b, bool),
                  body=take(rows.body, jnp.int32), site=take(rows.site, jnp.int32))
    return world.mjx_models, world.qpos_adr, world.dof_adr, padded


def _single(world: World) -> bool:
    return not world.gather


def lower(world: World, rows: Rows, spec: RunSpec, min_rows: int = 1):
    """The lowered (uncompiled) MJX program, for inspection (e.g. matmul precisions)."""
    args = mjx_arguments(world, rows, min_rows)
    return jax.jit(_program(spec, _single(world))).lower(*args)


def _run_mjx(world: World, rows: Rows, spec: RunSpec, min_rows: int) -> Outcome:
    args = mjx_arguments(world, rows, min_rows)
    single = _single(world)
    program = compiled_program("world", _program(spec, single), args, spec.fast_compile,
                               (spec, single))
    out = program(*args)
    count = len(rows.qpos)
    q, v, steps, start, depth, body, site = (np.asarray(x)[:count] for x in out)
    f64 = lambda x: np.asarray(x, np.float64)  # noqa: E731
    return Outcome(qpos=f64(q), qvel=f64(v), steps=np.asarray(steps, np.int64),
                   start_depth=f64(start), depth=f64(depth), body_pos=f64(body),
                   site_pos=f64(site))
