"""The executor's MuJoCo model and its physics: rollouts on the world runner, outcome rules.

`executor_model` builds, once per scene, a copy of the scene model for the executor (the scene's
own model, used by settle and the camera, is untouched) and a second copy for static path
checks. `run_executions` replays B control schedules as rows of the world runner
(envs.physics.world: MJX, one vmapped program for rows of several scenes of one layout;
or C MuJoCo, row by row), recording the moved object, the TCP and the arm's penetration
per step; `run_c` is one C row with a per-step hook (the video). `classify` turns the
records into an outcome, the first that applies: "nan" (state not finite),
"grasp_slipped" (after the lift the object did not rise with the hand), "dropped_early" (it
left the hand before the release: moved `slip_tol` sideways or sank `drop_height` in it),
"arm_collided" (an arm geom penetrated the table or another object deeper than
`collision_depth`, or another object was pushed farther than `disturb_tol`), else "ok".
Final positions are read after the release, the return home and a short settle.

Holding: pure finger contact, no weld and no attachment. The object is held by the
friction of the two finger pads, squeezed by the finger position actuators (70 N force
limit). The executor model differs from the scene's in:
  - finger pads: friction `finger_friction` (rubber), torsional friction (condim 4),
    stiffer contacts (`finger_solimp`, `finger_solref`), finger slide armature
    `finger_armature`; and `impratio` for the whole model. With the scene's light fingers
    and soft contacts the pads chattered (4-5 mm penetration) and objects crept out of
    the grip: 75 % of 200 expert moves ended within 1 cm, against about 90 % now.
  - arm: the joints' viscous damping moves into the torque-limited actuators (kv) and the
    targets get a velocity feed-forward (ctrl = q + lead * dq/dt). With the damping on the
    joints, outside the torque limits, joint 7 (60 N m s/rad, 12 N m) could not turn
    faster than 0.2 rad/s, and the arm lagged its targets by a radian.
  - grip creep: with pyramidal friction cones, `impratio` sets how hard friction is
    against the normal force. At 10, objects with tapered sides (frustums, hulls, the
    wedge of a sloped face pushing them down between the pads) crept out of the grip in
    transfer: 10 of 515 executed expert moves were `dropped_early` (80 problems of 5
    objects). At 30 the grip holds them: 3 drops, and 99.0 % of the executed moves land
    within 1 cm (96.9 % before); docs/reliability.md has the table.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from envs.physics import world as world_lib
from envs.physics.engine import Engine, engine_fields, scene_model, world_of
from envs.sim.cache import CACHE
from envs.sim.runner import Rows, RunSpec, World
from envs.sim.batching import bucket_size
from envs.world import panda
from envs.robot.config import (ARM_COLLIDED, DROPPED_EARLY, GRASP_SLIPPED, NAN, OK, PHASES,
                                  ExecutorConfig)
from envs.world.scene import object_positions


@dataclass(frozen=True, eq=False)
class ExecutorModel(Engine):
    """What the executor builds once per scene (envs.physics.engine.Engine's fields: its
    model, a copy of the scene's with grippy finger pads, object addresses and heights,
    the Panda base, world-aligned; plus these)."""

    arm_geoms: np.ndarray  # bool[ngeom] Panda geoms
    geom_object: np.ndarray  # int[ngeom] object of each colliding object geom (all parts
    # of a multi-part object), -1 for the others and for visual-only geoms
    obj_bodies: np.ndarray  # int[n] object body ids
    table_geom: int  # table-top geom id
    tcp_site: int  # TCP site id
    ctrl_index: np.ndarray  # int[9] actuator ids of panda joints 1..7, fingers 1, 2
    home_arm: np.ndarray  # f64[7] home joint angles (rad)
    steps_per_phase: tuple  # physics steps of each phase
    lead: np.ndarray  # f64[7] velocity feed-forward of the arm targets (s): ctrl = q + lead * v
    dt: float  # physics time step (s)
    check_model: mujoco.MjModel  # copy for static path checks: arm and object geoms have
    # a collision margin of `path_clearance`
    check_data: mujoco.MjData  # its scratch data
    panda_qpos_adr: np.ndarray  # int[9] qpos addresses of the 7 arm joints and 2 fingers


def build_executor_model(scene, config: ExecutorConfig) -> ExecutorModel:
    """The ExecutorModel of `scene` (module docstring; no cache)."""
    model = scene_model(scene)
    name2id = lambda kind, name: mujoco.mj_name2id(model, kind, name)  # noqa: E731
    geom_body = model.geom_bodyid
    finger_bodies = [name2id(mujoco.mjtObj.mjOBJ_BODY, b) for b in panda.BODY_NAMES[9:]]
    for g in np.flatnonzero(np.isin(geom_body, finger_bodies)):
        model.geom_friction[g] = [config.finger_friction, config.finger_torsion, 0.0001]
        model.geom_condim[g] = 4
        model.geom_solimp[g, :3] = config.finger_solimp
        model.geom_solref[g] = config.finger_solref
    model.opt.impratio = config.impratio
    if config.elliptic_cones:
        model.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    panda_bodies = [name2id(mujoco.mjtObj.mjOBJ_BODY, b) for b in panda.BODY_NAMES]
    arm_geoms = np.isin(geom_body, panda_bodies)
    ctrl_index = np.array([name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in panda.ACTUATOR_NAMES])
    if np.any(ctrl_index < 0):
        raise ValueError("scene model lacks a Panda actuator")
    # The arm's damping moves from the joints into the torque-limited actuators, which get
    # a velocity reference through the lead term (see the module docstring).
    dof = np.asarray(scene.panda_dof_adr[:7])
    damping = model.dof_damping[dof].copy()
    model.dof_armature[np.asarray(scene.panda_dof_adr[7:])] = config.finger_armature
    passive = np.minimum(config.arm_joint_damping, damping)
    model.dof_damping[dof] = passive
    arm_act = ctrl_index[:7]
    model.actuator_biasprm[arm_act, 2] = -(damping - passive)
    lead = damping / model.actuator_gainprm[arm_act, 0]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    base = name2id(mujoco.mjtObj.mjOBJ_BODY, panda.BODY_NAMES[0])
    if not np.allclose(data.xmat[base].reshape(3, 3), np.eye(3), atol=1e-9):
        raise ValueError("the executor expects a world-aligned Panda base")
    check = copy.deepcopy(model)
    check.geom_margin[arm_geoms] = config.path_clearance
    geom_object = colliding_geom_object(scene, model)
    check.geom_margin[geom_object >= 0] = config.path_clearance
    dt = model.opt.timestep
    steps = tuple(max(1, int(round(s / dt))) for s in config.phase_seconds)
    return ExecutorModel(
        **engine_fields(scene, model, data), arm_geoms=arm_geoms, geom_object=geom_object,
        obj_bodies=np.asarray(scene.obj_body_ids),
        table_geom=int(scene.table_geom_id),
        tcp_site=name2id(mujoco.mjtObj.mjOBJ_SITE, panda.TCP_SITE), ctrl_index=ctrl_index,
        home_arm=np.asarray(scene.home_qpos[scene.panda_qpos_adr[:7]], np.float64),
        steps_per_phase=steps, lead=lead, dt=float(dt), check_model=check,
        check_data=mujoco.MjData(check), panda_qpos_adr=np.asarray(scene.panda_qpos_adr))


def colliding_geom_object(scene, model: mujoco.MjModel) -> np.ndarray:
    """int[ngeom] the object each colliding geom of `model` belongs to, -1 elsewhere.

    A procedural object is its one mesh geom; a real object (envs.world.scene) is its
    convex parts, while its visual mesh collides with nothing and is left out.
    """
    if scene.geom_object is None:
        owner = np.full(model.ngeom, -1)
        owner[np.asarray(scene.obj_geom_ids)] = np.arange(scene.num_objects)
    else:
        owner = np.asarray(scene.geom_object).copy()
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    owner[~colliding] = -1
    if np.any(np.bincount(owner[owner >= 0], minlength=scene.num_objects) == 0):
        raise ValueError("every object needs a colliding geom")
    return owner


def executor_model(scene, config: ExecutorConfig) -> ExecutorModel:
    key = (config.finger_friction, config.finger_torsion, config.phase_seconds,
           config.arm_joint_damping, config.impratio, config.elliptic_cones,
           config.finger_solimp, config.finger_solref, config.path_clearance,
           config.finger_armature)
    return CACHE.get_or_build("executor", key, lambda: build_executor_model(scene, config), (scene,))


def other_geoms(engine: ExecutorModel, obj: int) -> np.ndarray:
    """bool[ngeom]: the table and every colliding geom of every object but `obj`."""
    mask = (engine.geom_object >= 0) & (engine.geom_object != obj)
    mask[engine.table_geom] = True
    return mask


def arm_hits(arm, other, geom):
    """bool[C] contacts between an arm geom and an `other` geom.

    arm, other: bool[ngeom] geom masks; geom: int[C,2] geom pairs of the contacts (NumPy
    or JAX arrays).
    """
    g0, g1 = geom[:, 0], geom[:, 1]
    return (arm[g0] & other[g1]) | (arm[g1] & other[g0])


def execution_spec(steps: int, config: ExecutorConfig) -> RunSpec:
    """The world runner's schedule of an execution: every step recorded, no early end."""
    return RunSpec(max_steps=steps, check_every=min(100, steps), stop_at_rest=False,
                   record=True, fast_compile=config.fast_compile)


def execution_rows(engines, unique, qpos0, ctrls, objs) -> Rows:
    """Rows of B executions: engines[b] (one of `unique`), start qpos0 f[B,nq], schedules
    ctrls (B arrays f[T,9]), moved objects objs int[B]."""
    first = unique[0]
    slot = {id(e): i for i, e in enumerate(unique)}
    full = np.zeros((len(ctrls), len(ctrls[0]), first.model.nu))
    full[:, :, first.ctrl_index] = np.stack(ctrls)
    return world_lib.make_rows(
        scene=[slot[id(e)] for e in engines], qpos=qpos0, ctrl=full,
        depth_a=np.repeat(first.arm_geoms[None], len(ctrls), 0),
        depth_b=np.stack([other_geoms(e, o) for e, o in zip(engines, objs)]),
        body=[e.obj_bodies[o] for e, o in zip(engines, objs)],
        site=[e.tcp_site for e in engines])


def executor_world(unique, backend: str, rows: int = 1) -> World:
    """The World of the executor models `unique` (MJX: stacked to a bucket of `rows`, so
    any mix of scenes shares one compiled program)."""
    return world_of(unique, backend, size=bucket_size(rows) if backend == "mjx" else None)


def run_executions(engines, qpos0: np.ndarray, ctrls: list, objs, config: ExecutorConfig,
                   backend: str) -> list[tuple]:
    """Replays B schedules `ctrls` (each f[T,9], one T) from `qpos0` f[B,nq] on the world
    runner ("mjx": one vmapped rollout per layout of the rows' scenes; "c": C MuJoCo).

    engines: B executor engines (one per row), objs int[B] moved objects. Returns, per row,
    (qpos f64[nq] at the end, obj_pos f64[T,3] moved body, tcp f64[T,3], depth f64[T] arm
    penetration into the table or another object), NaN from a non-finite step on.
    """
    if len({len(c) for c in ctrls}) != 1:
        raise ValueError("control schedules of one execution batch must have one length")
    qpos0 = np.asarray(qpos0, np.float64)
    groups: dict = {}  # layout -> rows: scenes of real objects differ in geom counts
    for b, e in enumerate(engines):
        m = e.model
        groups.setdefault((m.nq, m.nv, m.nu, m.ngeom, m.nbody), []).append(b)
    out = [None] * len(ctrls)
    for rows_b in groups.values():
        group = [engines[b] for b in rows_b]
        unique = list({id(e): e for e in group}.values())
        min_rows = max(len(rows_b), config.min_rows)
        world = executor_world(unique, backend, min_rows)
        rows = execution_rows(group, unique, qpos0[rows_b], [ctrls[b] for b in rows_b],
                     [objs[b] for b in rows_b])
        res = world_lib.run(world, rows, execution_spec(len(ctrls[0]), config), backend,
                            min_rows=min_rows)
        for k, b in enumerate(rows_b):
            out[b] = (res.qpos[k], res.body_pos[k], res.site_pos[k], res.depth[k])
    return out


def run_c(engine: ExecutorModel, scene, qpos0: np.ndarray, ctrl: np.ndarray, obj: int,
           on_step=None):
    """Replays `ctrl` f[T,9] from `qpos0` f[nq] in C MuJoCo (one row of the world runner).

    `on_step(t, model, data)`, if given, is called after every step (e.g. to render).
    Returns (qpos f64[nq] at the end, obj_pos f64[T,3], tcp f64[T,3], depth f64[T]).
    """
    del scene  # the engine holds what the rollout needs
    world = executor_world([engine], "c")
    rows = execution_rows([engine], [engine], np.asarray(qpos0, np.float64)[None], [ctrl], [obj])
    q, _, _, _, depth, obj_pos, tcp = world_lib.run_row_c(
        world, rows, 0, execution_spec(len(ctrl), ExecutorConfig()), on_step)
    return q, obj_pos, tcp, depth


def classify(engine: ExecutorModel, positions0, qpos_end, obj: int, obj_pos, tcp, depth,
             phase_end, config: ExecutorConfig, scene) -> tuple[int, np.ndarray]:
    """(reason, final positions f64[n,3]) from one execution's records (both backends).

    obj_pos, tcp: f[T,3] moved object's bottom centre and the TCP per step; depth f[T]
    arm penetration per step; phase_end int[len(PHASES)].
    """
    ends = dict(zip(PHASES, phase_end))
    if not (np.isfinite(qpos_end).all() and np.isfinite(obj_pos).all()
            and np.isfinite(tcp).all()):
        return NAN, np.asarray(positions0, np.float64)
    final = object_positions(scene, qpos_end)
    i_grasp, i_lift = ends["close"] - 1, ends["lift"] - 1
    i_lower = ends["lower"] - 1
    offset0 = obj_pos[i_grasp] - tcp[i_grasp]
    rise = obj_pos[i_lift, 2] - obj_pos[i_grasp, 2]
    lift = tcp[i_lift, 2] - tcp[i_grasp, 2]
    slipped_lift = np.linalg.norm(obj_pos[i_lift] - tcp[i_lift] - offset0) > config.slip_tol
    if rise < config.lift_fraction * lift or slipped_lift:
        return GRASP_SLIPPED, final
    i_transfer = ends["transfer"] - 1
    carried = obj_pos[i_lift:i_lower + 1] - tcp[i_lift:i_lower + 1] - offset0
    sank = -carried[: i_transfer + 1 - i_lift, 2]  # the table stops it while lowering
    if (np.any(np.linalg.norm(carried[:, :2], axis=1) > config.slip_tol)
            or np.any(sank > config.drop_height)):
        return DROPPED_EARLY, final
    others = np.arange(len(final)) != obj
    pushed = np.linalg.norm(final[others] - np.asarray(positions0)[others], axis=1)
    if np.max(depth) > config.collision_depth or np.any(pushed > config.disturb_tol):
        return ARM_COLLIDED, final
    return OK, final
