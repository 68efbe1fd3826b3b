"""The low-level agent: a simulated Panda picks the chosen object and places it.

`execute(scene, positions, obj, placement_points, placement_mask, cost_map)` turns one
planned action (the planner's placement points and cost map, nerp_jax.planner.PlanResult)
into a pick-and-place by the simulated Franka Panda of the scene and reports how it went.

1. Grasps (`grasp_candidates`): from the object's point cloud (world, m; by default the
   simulator's hull vertices): closing directions along hull edge normals, narrowest
   first (rotating calipers); the fingers close through the middle of the object's extent,
   at the height where it is widest across the fingers (horizontal contact normals, so a
   taper does not squeeze it out), finger tips above the table, the hand box above the
   object's top; raised variants follow for tight spots. Wider than the open gripper
   minus `finger_margin` each side: "too_wide".
2. Placement choice (`plan_execution`): placements are tried in cost order (masked slots
   and off-table spots skipped); for each, the grasps and the two equivalent hand yaws (a
   half turn apart) are tried; the first whose whole Cartesian path (pre-grasp, grasp,
   lift, transfer, lower, retreat) has top-down IK solutions (envs.kinematics.ik_top_down,
   the solver of kinematics.reachable_top_down) and passes a static collision check (arm
   and carried object against the table and the other objects, `path_clearance`) is
   executed. None: "unreachable", nothing moves.
3. Trajectory (`control_schedule`): the key TCP poses are interpolated in Cartesian space
   (vertical descents and lifts; the transfer, above the objects near it, along an arc
   about the base, linear in radius, azimuth and height), solved
   by warm-started IK (a lax.scan), and the arm's position targets are interpolated between
   them with a cosine time profile, plus a velocity feed-forward; the fingers open, close
   and open on the same clock. Phases: PHASES; the arm ends at home, out of the camera's
   way.
4. Simulation: one control schedule, two backends with the same model and outcome rules:
   "c"   C MuJoCo (`mujoco.mj_step`), one execution at a time; fast on a CPU (tests, CI).
   "mjx" MJX: `execute_batch` vmaps B executions of one scene (B start states or
         placements) in one jitted rollout, a jax.lax.scan over the control steps; for
         the GPU (compiling convex-mesh collisions takes minutes on a small CPU).
5. Outcome (`classify`, first that applies): "nan" (state not finite), "grasp_slipped"
   (after the lift the object did not rise with the hand), "dropped_early" (it left the
   hand before the release: moved `slip_tol` sideways or sank `drop_height` in it),
   "arm_collided" (an arm geom penetrated the table or another object deeper than
   `collision_depth`, or another object was pushed farther than `disturb_tol`), else "ok".
   Final positions are read after the release, the return home and a short settle.

Holding: pure finger contact, no weld and no attachment. The object is held by the
friction of the two finger pads, squeezed by the finger position actuators (70 N force
limit). The executor simulates a copy of the scene model with these changes (the scene's
own model, used by settle and the camera, is untouched):
  - finger pads: friction `finger_friction` (rubber), torsional friction (condim 4),
    stiffer contacts (`finger_solimp`, `finger_solref`), finger slide armature
    `finger_armature`; and `impratio` for the whole model. With the scene's light fingers
    and soft contacts the pads chattered (4-5 mm penetration) and objects crept out of
    the grip: 75 % of 200 expert moves ended within 1 cm, against about 90 % now.
  - arm: the joints' viscous damping moves into the torque-limited actuators (kv) and the
    targets get a velocity feed-forward (ctrl = q + lead * dq/dt). With the damping on the
    joints, outside the torque limits, joint 7 (60 N m s/rad, 12 N m) could not turn
    faster than 0.2 rad/s, and the arm lagged its targets by a radian.

Placement points are reference points of the moved object (the planner's are observed
centroids): the object's bottom centre goes to positions[obj] + (point - reference), on the
table top, keeping its yaw; `reference` defaults to the bottom centre itself.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # offscreen rendering (--video) needs EGL chosen before mujoco loads
    os.environ.setdefault("MUJOCO_GL", "egl")

import copy
import time
import weakref
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from envs import kinematics, panda
from envs.scene import object_positions, object_qpos

OK, UNREACHABLE, TOO_WIDE, GRASP_SLIPPED, DROPPED_EARLY, ARM_COLLIDED, NAN = range(7)
REASON_NAMES = ("ok", "unreachable", "too_wide", "grasp_slipped", "dropped_early",
                "arm_collided", "nan")
PHASES = ("approach", "descend", "close", "lift", "transfer", "lower", "release",
          "retreat", "home", "settle")
BACKENDS = ("c", "mjx")
# Cartesian segments (interpolated with IK), in path order: start key -> end key.
_CARTESIAN = ("descend", "lift", "transfer", "lower", "retreat")
# Inner face of a finger pad beyond its slide position (m): pad centre y - half width.
_PAD_INNER_OFFSET = panda._FINGER_BOX[1][1] - panda._FINGER_BOX[0][1]
# Finger pad tip below the TCP (m): finger frame z + pad centre z + half height - TCP offset.
PAD_TIP_BELOW_TCP = (panda._FINGER_POS[2] + panda._FINGER_BOX[1][2] + panda._FINGER_BOX[0][2]
                     - panda.TCP_OFFSET)
MAX_GRIPPER_GAP = 2 * (panda.FINGER_RANGE[1] + _PAD_INNER_OFFSET)  # fully open (m)


@dataclass(frozen=True)
class ExecutorConfig:
    """Executor settings (metres, seconds, radians unless noted)."""

    backend: str = "c"  # "c" (C MuJoCo, one execution at a time) or "mjx" (vmapped, GPU)
    contact_above_tcp: float = 0.006  # TCP this far below the object's widest height (m)
    width_band: float = 0.003  # points this close to the widest extent define its height (m)
    pad_table_clearance: float = 0.004  # finger tips stay this far above the table (m)
    hand_clearance_below_top: float = 0.036  # TCP no lower than this below the top (the
    # hand box bottom is 0.0434 m above the TCP)
    approach_height: float = 0.08  # pre-grasp / retreat TCP height above grasp / place (m)
    transfer_clearance: float = 0.03  # carried bottom above other objects near the path (m)
    lift_height: float = 0.05  # least lift above the grasp and the place (m)
    corridor: float = 0.1  # objects this close to the transfer (plus radii) are cleared (m)
    place_gap: float = 0.002  # object bottom above the table top when released (m)
    finger_margin: float = 0.003  # free gap each side of the object when open (m)
    # Seconds per phase, in PHASES order.
    phase_seconds: tuple = (1.2, 0.8, 0.6, 0.8, 1.6, 0.9, 0.5, 0.6, 1.2, 0.4)
    waypoints_per_segment: int = 8  # IK points per Cartesian segment
    path_clearance: float = 0.004  # the planned arm keeps this far from other objects (m)
    held_penetration_tol: float = 0.004  # the carried object may overlap others this much
    # in the plan (m; as envs.settle's penetration_tol)
    open_extra: float = 0.01  # open fingers this much wider than width/2 + finger_margin (m)
    max_grasp_axes: int = 4  # closing directions tried per object, narrowest first
    axis_separation: float = 40.0  # least angle between two tried closing directions (deg)
    raise_steps: tuple = (0.01, 0.02)  # fallback grasps this much higher (m): the hand box
    # then clears taller neighbours
    min_contact: float = 0.02  # vertical pad contact a raised grasp keeps (m)
    lift_fraction: float = 0.5  # the object must rise this fraction of the lift
    slip_tol: float = 0.015  # horizontal object-to-TCP offset change: object lost (m)
    drop_height: float = 0.03  # the object sinking this far in the hand: object lost (m)
    collision_depth: float = 0.003  # arm penetration into table/others counted a collision (m)
    disturb_tol: float = 0.01  # another object pushed farther than this: arm_collided (m)
    finger_friction: float = 1.5  # sliding friction of the (rubber) finger pads
    finger_torsion: float = 0.02  # torsional friction of the pads (condim 4)
    finger_solimp: tuple = (0.95, 0.99, 0.001)  # contact impedance of the pads (MuJoCo solimp)
    finger_solref: tuple = (0.008, 1.0)  # contact time constant, damping ratio of the pads
    finger_armature: float = 0.1  # rotor inertia of the finger slides (kg)
    impratio: float = 10.0  # friction-to-normal impedance ratio (less creep in the grip)
    elliptic_cones: bool = False  # elliptic friction cones in the executor model
    arm_joint_damping: float = 0.5  # passive arm joint damping left in the model (N m s/rad)
    ik: kinematics.IKConfig = field(default_factory=lambda: kinematics.IKConfig(iterations=40))
    # IK of each later path point, warm started from the previous one
    ik_track: kinematics.IKConfig = field(default_factory=lambda: kinematics.IKConfig(iterations=8))
    fast_compile: bool = False  # MJX: low XLA optimisation (faster compile, slower steps)


@dataclass(frozen=True)
class Grasp:
    """A top-down grasp of one object (world frame)."""

    centre: np.ndarray  # f64[3] TCP at the grasp (m)
    yaw: float  # hand x axis angle (rad); the fingers close along (sin yaw, -cos yaw)
    width: float  # object width across the fingers (m)
    top: float  # highest point of the object (m)


@dataclass(frozen=True)
class ExecResult:
    """Outcome of one pick-and-place.

    Attributes:
      positions: f64[n,3] bottom centres after the execution and settle (world, m); the
        input positions when nothing was executed (unreachable, too_wide).
      reason: index into REASON_NAMES (OK on success).
      placement: index of the executed placement point (-1 when none).
      target: f64[3] bottom-centre target of the moved object (NaN when none).
      error: distance of the moved object's final bottom centre to `target` (m, NaN if none).
      steps: physics steps simulated.
      seconds: wall time of the whole call (s).
    """

    positions: np.ndarray
    reason: int
    placement: int
    target: np.ndarray
    error: float
    steps: int
    seconds: float

    @property
    def reason_name(self) -> str:
        return REASON_NAMES[self.reason]

    @property
    def ok(self) -> bool:
        return self.reason == OK


@dataclass(frozen=True, eq=False)
class _Engine:
    """Per-scene state built once: executor model, ids, and the Panda base."""

    model: mujoco.MjModel  # copy of the scene model with grippy finger pads
    arm_geoms: np.ndarray  # bool[ngeom] Panda geoms
    obj_geoms: np.ndarray  # int[n] object geom ids
    obj_bodies: np.ndarray  # int[n] object body ids
    table_geom: int  # table-top geom id
    tcp_site: int  # TCP site id
    ctrl_index: np.ndarray  # int[9] actuator ids of panda joints 1..7, fingers 1, 2
    base_pos: np.ndarray  # f64[3] Panda base (world); its frame is world-aligned
    heights: np.ndarray  # f64[n] object heights (m)
    home_arm: np.ndarray  # f64[7] home joint angles (rad)
    steps_per_phase: tuple  # physics steps of each phase
    lead: np.ndarray  # f64[7] velocity feed-forward of the arm targets (s): ctrl = q + lead * v
    dt: float  # physics time step (s)
    check_model: mujoco.MjModel  # copy for static path checks: arm and object geoms have
    # a collision margin of `path_clearance`
    check_data: mujoco.MjData  # its scratch data
    panda_qpos_adr: np.ndarray  # int[9] qpos addresses of the 7 arm joints and 2 fingers
    obj_qpos_adr: np.ndarray  # int[n] object free-joint qpos starts


_ENGINES: dict = {}
_MJX_RUNNERS: dict = {}


def _build_engine(scene, config: ExecutorConfig) -> _Engine:
    model = copy.deepcopy(scene.mj_model)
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
    check.geom_margin[np.asarray(scene.obj_geom_ids)] = config.path_clearance
    dt = model.opt.timestep
    steps = tuple(max(1, int(round(s / dt))) for s in config.phase_seconds)
    return _Engine(
        model=model, arm_geoms=arm_geoms, obj_geoms=np.asarray(scene.obj_geom_ids),
        obj_bodies=np.asarray(scene.obj_body_ids),
        table_geom=int(scene.table_geom_id),
        tcp_site=name2id(mujoco.mjtObj.mjOBJ_SITE, panda.TCP_SITE), ctrl_index=ctrl_index,
        base_pos=data.xpos[base].copy(),
        heights=np.array([s.height for s in scene.problem.shapes]),
        home_arm=np.asarray(scene.home_qpos[scene.panda_qpos_adr[:7]], np.float64),
        steps_per_phase=steps, lead=lead, dt=float(dt), check_model=check,
        check_data=mujoco.MjData(check), panda_qpos_adr=np.asarray(scene.panda_qpos_adr),
        obj_qpos_adr=np.asarray(scene.obj_qpos_adr))


def _engine(scene, config: ExecutorConfig) -> _Engine:
    key = (id(scene), config.finger_friction, config.finger_torsion, config.phase_seconds,
           config.arm_joint_damping, config.impratio, config.elliptic_cones,
           config.finger_solimp, config.finger_solref, config.path_clearance,
           config.finger_armature)
    engine = _ENGINES.get(key)
    if engine is None:
        engine = _build_engine(scene, config)
        _ENGINES[key] = engine
        weakref.finalize(scene, _ENGINES.pop, key, None)
    return engine


# --------------------------------------------------------------------------- grasp


def object_points(scene, positions, obj: int) -> np.ndarray:
    """f64[V,3] the hull vertices of object `obj` at `positions[obj]` (world, m)."""
    shape = scene.problem.shapes[obj]
    yaw = float(scene.problem.yaw[obj])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return shape.vertices @ rot.T + np.asarray(positions, np.float64)[obj]


def grasp_candidates(points, table_height: float, config: ExecutorConfig = ExecutorConfig(),
                     max_axes: int = 3) -> list[Grasp]:
    """Top-down grasps of an object's point cloud, narrowest first.

    Args:
      points: f[P,3] points of the object (world, m; P >= 3, a partial cloud works).
      table_height: z of the surface it stands on (m).
      max_axes: at most this many closing directions (hull edge normals at least
        `axis_separation` apart, by increasing width).
    Returns:
      Grasps: the fingers close along the normal of a hull edge, centred on the object's
      extent along that normal and along the edge, at the height where the object is
      widest across the fingers (so contact normals are horizontal and nothing wedges it
      out), no lower than finger tips `pad_table_clearance` above the table and the hand
      box clear of the top, no higher than leaves `min_contact` of pad on the object.
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise ValueError(f"points must have shape (P >= 3, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points contain NaN or inf")
    xy = points[:, :2]
    try:
        hull = xy[ConvexHull(xy).vertices]
    except Exception as exc:  # qhull: collinear or repeated points
        raise ValueError("the object's points have a degenerate footprint") from exc
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    proj = hull @ normals.T  # [H, E]
    widths = proj.max(axis=0) - proj.min(axis=0)
    top = float(points[:, 2].max())
    # Lowest TCP: finger tips above the table and the hand box above the object's top.
    lowest = max(float(table_height) + PAD_TIP_BELOW_TCP + config.pad_table_clearance,
                 top - config.hand_clearance_below_top)
    highest = max(lowest, top + PAD_TIP_BELOW_TCP - config.min_contact)
    grasps, axes = [], []
    for e in np.argsort(widths, kind="stable"):
        across = normals[e]
        if any(abs(float(across @ a)) > np.cos(np.deg2rad(config.axis_separation)) for a in axes):
            continue
        axes.append(across)
        along = np.array([-across[1], across[0]])
        a, b = hull @ across, hull @ along
        centre = across * 0.5 * (a.max() + a.min()) + along * 0.5 * (b.max() + b.min())
        p = points[:, :2] @ across
        near = lambda x: np.abs(p - x) < config.width_band  # noqa: E731
        widest = 0.5 * (points[near(p.max()), 2].mean() + points[near(p.min()), 2].mean())
        tcp_z = float(np.clip(widest - config.contact_above_tcp, lowest, highest))
        # Fingers close along the hand y axis (sin yaw, -cos yaw): make it `across`.
        yaw = float(np.arctan2(across[0], -across[1]))
        grasps.append([Grasp(centre=np.array([centre[0], centre[1], z]), yaw=yaw,
                             width=float(widths[e]), top=top)
                       for z in _grasp_heights(tcp_z, top, config)])
        if len(grasps) == max_axes:
            break
    # Every axis at its preferred height first, then the raised fallbacks.
    return [g for level in range(len(config.raise_steps) + 1) for axis in grasps
            for g in axis[level:level + 1]]


def _grasp_heights(tcp_z: float, top: float, config: ExecutorConfig) -> list[float]:
    """The preferred TCP height, then the raised ones that keep `min_contact` of pad."""
    cap = max(tcp_z, top + PAD_TIP_BELOW_TCP - config.min_contact)
    heights = [tcp_z]
    for dz in config.raise_steps:
        z = tcp_z + dz
        if z <= cap:
            heights.append(z)
    return heights


def plan_grasp(points, table_height: float, config: ExecutorConfig = ExecutorConfig()) -> Grasp:
    """The narrowest top-down grasp of an object's point cloud (see `grasp_candidates`)."""
    return grasp_candidates(points, table_height, config, max_axes=1)[0]


# --------------------------------------------------------------------------- waypoints


def _key_poses(grasp_tcp, place_tcp, transfer_z, approach):
    """f[6,3] key TCP positions: pre-grasp, grasp, lift, above place, place, retreat.

    transfer_z: TCP height of the transfer (m); approach: pre-grasp / retreat height (m).
    """
    up = jnp.array([0.0, 0.0, 1.0])
    lift = grasp_tcp.at[2].set(transfer_z)
    above = place_tcp.at[2].set(transfer_z)
    return jnp.stack([grasp_tcp + approach * up, grasp_tcp, lift, above, place_tcp,
                      place_tcp + approach * up])


def _path_points(keys, per_segment: int):
    """f[5*S+1, 3] path through the 6 keys (base frame; S points per segment after a key).

    Straight lines, except the transfer (keys 2 -> 3), which moves linearly in radius,
    azimuth and height about the base: a straight chord between two far points can pass
    closer to the base than the folded elbow allows.
    """
    t = jnp.arange(1, per_segment + 1, dtype=keys.dtype) / per_segment
    segs = keys[:-1, None, :] + t[None, :, None] * (keys[1:] - keys[:-1])[:, None, :]
    a, b = keys[2], keys[3]
    ra, rb = jnp.linalg.norm(a[:2]), jnp.linalg.norm(b[:2])
    ta, tb = jnp.arctan2(a[1], a[0]), jnp.arctan2(b[1], b[0])
    turn = jnp.arctan2(jnp.sin(tb - ta), jnp.cos(tb - ta))
    r, th = ra + t * (rb - ra), ta + t * turn
    arc = jnp.stack([r * jnp.cos(th), r * jnp.sin(th), a[2] + t * (b[2] - a[2])], axis=-1)
    segs = segs.at[2].set(arc)
    return jnp.concatenate([keys[:1], segs.reshape(-1, 3)])


def _solve_path(points, yaw, q_start, ik_config, track_config):
    """IK along `points` f[M,3] (base frame): (q f[M,7], ok bool[M]).

    The first point is solved from `q_start` with `ik_config`; each later one is warm
    started from its predecessor with the cheaper `track_config`.
    """
    q0, ok0 = kinematics.ik_top_down(points[0], yaw, q_start, ik_config)

    def step(q_prev, p):
        q, ok = kinematics.ik_top_down(p, yaw, q_prev, track_config)
        return q, (q, ok)

    _, (qs, oks) = jax.lax.scan(step, q0, points[1:])
    return jnp.concatenate([q0[None], qs]), jnp.concatenate([ok0[None], oks])


def _plan_candidates(grasp_tcp, place_tcp, transfer_z, yaws, q_home, approach, per_segment,
                     ik_config, track_config):
    """IK paths of K placements x 2 yaws: (q f[K,2,M,7], ok bool[K,2]).

    place_tcp f[K,3] and transfer_z f[K] per placement, yaws f[2] (base frame, m, rad).
    """

    def one(place, height, yaw):
        keys = _key_poses(grasp_tcp, place, height, approach)
        q, ok = _solve_path(_path_points(keys, per_segment), yaw, q_home, ik_config,
                            track_config)
        return q, jnp.all(ok)

    return jax.vmap(lambda p, h: jax.vmap(lambda y: one(p, h, y))(yaws))(place_tcp, transfer_z)


_plan_candidates_jit = jax.jit(_plan_candidates, static_argnums=(6, 7, 8))


def _smooth(n: int) -> np.ndarray:
    """f64[n] cosine ramp from just above 0 to 1 (n samples)."""
    tau = np.arange(1, n + 1) / n
    return 0.5 * (1.0 - np.cos(np.pi * tau))


def finger_opening(width: float, config: ExecutorConfig) -> float:
    """Finger slide position (m, each finger) leaving `finger_margin` plus `open_extra`
    beside an object `width` wide: no wider than needed, so the fingers meet fewer
    neighbours while opening at the release."""
    q = width / 2 + config.finger_margin + config.open_extra - _PAD_INNER_OFFSET
    return float(np.clip(q, panda.FINGER_RANGE[0], panda.FINGER_RANGE[1]))


def control_schedule(engine: _Engine, path_q: np.ndarray, per_segment: int,
                     opening: float = panda.FINGER_RANGE[1]) -> tuple:
    """Joint targets per physics step for one execution.

    Args:
      path_q: f[5*S+1, 7] IK solutions along the Cartesian path (pre-grasp first).
      opening: finger position (m) while open (`finger_opening`).
    Returns:
      (ctrl f64[T, 9] targets of panda joints 1..7 and the two fingers,
       phase_end int[len(PHASES)] the step index (exclusive) where each phase ends).
    """
    steps = dict(zip(PHASES, engine.steps_per_phase))
    open_, closed = opening, panda.FINGER_RANGE[0]
    rows, ends = [], []
    q = engine.home_arm
    finger = open_

    def hold(n, q, f0, f1):
        s = _smooth(n)[:, None]
        arm = np.repeat(q[None], n, axis=0)
        fing = f0 + (f1 - f0) * s
        return np.concatenate([arm, fing, fing], axis=1)

    def move(n, qs):
        """Through the configurations qs f[m+1,7] (first = current) in n steps."""
        u = _smooth(n) * (len(qs) - 1)
        i = np.minimum(np.floor(u).astype(int), len(qs) - 2)
        w = (u - i)[:, None]
        return qs[i] + w * (qs[i + 1] - qs[i])

    seg = {name: path_q[k * per_segment:(k + 1) * per_segment + 1]
           for k, name in enumerate(_CARTESIAN)}
    for phase in PHASES:
        n = steps[phase]
        if phase == "approach":
            arm = move(n, np.stack([q, path_q[0]]))
        elif phase == "home":
            arm = move(n, np.stack([q, engine.home_arm]))
        elif phase in seg:
            arm = move(n, seg[phase])
        else:
            arm = None
        if arm is None:
            target = {"close": closed, "release": open_}.get(phase, finger)
            block = hold(n, q, finger, target)
            finger = target
        else:
            fing = np.full((n, 1), finger)
            block = np.concatenate([arm, fing, fing], axis=1)
            q = arm[-1]
        rows.append(block)
        ends.append(sum(len(r) for r in rows))
    ctrl = np.concatenate(rows)
    # Velocity feed-forward: the actuators' damping acts on the tracking error's rate.
    vel = np.gradient(ctrl[:, :7], engine.dt, axis=0)
    ctrl[:, :7] += engine.lead * vel
    return ctrl, np.array(ends)


# --------------------------------------------------------------------------- simulation


def _arm_penetration_c(engine: _Engine, data, other_geoms: np.ndarray) -> float:
    """Deepest penetration (m, >= 0) of an arm geom into the table or another object."""
    if data.ncon == 0:
        return 0.0
    g = data.contact.geom[: data.ncon]
    hit = (engine.arm_geoms[g[:, 0]] & other_geoms[g[:, 1]]) | (
        engine.arm_geoms[g[:, 1]] & other_geoms[g[:, 0]])
    if not hit.any():
        return 0.0
    return max(0.0, float(-data.contact.dist[: data.ncon][hit].min()))


def _run_c(engine: _Engine, scene, qpos0: np.ndarray, ctrl: np.ndarray, obj: int,
           on_step=None):
    """Replays `ctrl` f[T,9] from `qpos0` f[nq] in C MuJoCo.

    `on_step(t, model, data)`, if given, is called after every step (e.g. to render).
    Returns (qpos f64[nq] at the end, obj_pos f64[T,3], tcp f64[T,3], depth f64[T]).
    """
    model = engine.model
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    full_ctrl = np.zeros(model.nu)
    other = _other_geoms(engine, obj)
    body = engine.obj_bodies[obj]
    steps = len(ctrl)
    obj_pos, tcp, depth = np.empty((steps, 3)), np.empty((steps, 3)), np.zeros(steps)
    mujoco.mj_forward(model, data)
    for t in range(steps):
        full_ctrl[engine.ctrl_index] = ctrl[t]
        data.ctrl[:] = full_ctrl
        mujoco.mj_step(model, data)
        obj_pos[t] = data.xpos[body]
        tcp[t] = data.site_xpos[engine.tcp_site]
        depth[t] = _arm_penetration_c(engine, data, other)
        if on_step is not None:
            on_step(t, model, data)
        if not np.isfinite(data.qpos).all():
            obj_pos[t:], tcp[t:], depth[t:] = np.nan, np.nan, np.nan
            break
    return data.qpos.copy(), obj_pos, tcp, depth


def _other_geoms(engine: _Engine, obj: int) -> np.ndarray:
    """bool[ngeom]: the table and every object geom but `obj`'s."""
    mask = np.zeros(engine.model.ngeom, bool)
    mask[engine.table_geom] = True
    mask[engine.obj_geoms] = True
    mask[engine.obj_geoms[obj]] = False
    return mask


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

    def contact_of(d):
        return d.contact if hasattr(d, "contact") else d._impl.contact

    def one(qpos, ctrl, body, other):
        d0 = mjx.make_data(mjx_model).replace(qpos=qpos)
        d0 = mjx.forward(mjx_model, d0)

        def step(d, u):
            d = mjx.step(mjx_model, d.replace(ctrl=u))
            c = contact_of(d)
            g0, g1 = c.geom[:, 0], c.geom[:, 1]
            hit = (arm[g0] & other[g1]) | (arm[g1] & other[g0])
            depth = jnp.maximum(jnp.max(jnp.where(hit, -c.dist, 0.0), initial=0.0), 0.0)
            return d, (d.xpos[body], d.site_xpos[site], depth)

        d, rec = jax.lax.scan(step, d0, ctrl)
        return (d.qpos,) + rec

    run = jax.jit(jax.vmap(one))
    options = ({"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
               if config.fast_compile else None)
    specs = (jax.ShapeDtypeStruct((batch, engine.model.nq), jnp.float32),
             jax.ShapeDtypeStruct((batch, steps, engine.model.nu), jnp.float32),
             jax.ShapeDtypeStruct((batch,), jnp.int32),
             jax.ShapeDtypeStruct((batch, engine.model.ngeom), jnp.bool_))
    lowered = run.lower(*specs)
    if lower_only:
        return lowered
    compiled = lowered.compile(options)
    _MJX_RUNNERS[key] = compiled
    weakref.finalize(engine, _MJX_RUNNERS.pop, key, None)
    return compiled


def classify(engine: _Engine, positions0, qpos_end, obj: int, obj_pos, tcp, depth,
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


# --------------------------------------------------------------------------- public API


def _validate(scene, positions, obj, placement_points, placement_mask, cost_map, reference,
              config):
    n = scene.num_objects
    positions = np.asarray(positions, np.float64)
    if positions.shape != (n, 3) or not np.all(np.isfinite(positions)):
        raise ValueError(f"positions must be finite with shape ({n}, 3), got {positions.shape}")
    if isinstance(obj, (bool, np.bool_)) or not isinstance(obj, (int, np.integer)):
        raise ValueError(f"obj must be an integer object index, got {obj!r}")
    if not 0 <= int(obj) < n:
        raise ValueError(f"obj must be an object index in [0, {n}), got {obj}")
    points = np.asarray(placement_points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 1:
        raise ValueError(f"placement_points must have shape (K >= 1, 3), got {points.shape}")
    k = len(points)
    mask = np.ones(k, bool) if placement_mask is None else np.asarray(placement_mask)
    if mask.shape != (k,) or mask.dtype != np.bool_:
        raise ValueError(f"placement_mask must be bool[{k}], got {mask.dtype}{mask.shape}")
    cost = np.arange(k, dtype=np.float64) if cost_map is None else np.asarray(cost_map, np.float64)
    if cost.shape != (k,):
        raise ValueError(f"cost_map must have shape ({k},), got {cost.shape}")
    if not mask.any():
        raise ValueError("placement_mask marks no placement as valid")
    if not np.all(np.isfinite(points[mask])):
        raise ValueError("placement_points contain NaN or inf in valid slots")
    if np.any(np.isnan(cost[mask])):
        raise ValueError("cost_map contains NaN in valid slots")
    ref = positions[int(obj)] if reference is None else np.asarray(reference, np.float64)
    if ref.shape != (3,) or not np.all(np.isfinite(ref)):
        raise ValueError(f"reference must be 3 finite numbers, got {ref!r}")
    if config.backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {config.backend!r}")
    if len(config.phase_seconds) != len(PHASES) or min(config.phase_seconds) <= 0:
        raise ValueError(f"phase_seconds must be {len(PHASES)} positive durations")
    if config.waypoints_per_segment < 1:
        raise ValueError("waypoints_per_segment must be >= 1")
    return positions, int(obj), points, mask, cost, ref


@dataclass(frozen=True)
class Plan:
    """One execution ready to simulate (or the reason it cannot be)."""

    reason: int  # OK, UNREACHABLE or TOO_WIDE
    placement: int  # chosen placement slot (-1 if none)
    target: np.ndarray  # f64[3] bottom-centre target of the object (NaN if none)
    grasp: Grasp  # the grasp
    yaw: float  # executed hand yaw (world, rad): the grasp's or a half turn from it
    path_q: np.ndarray | None  # f64[5*S+1, 7] IK along the Cartesian path
    ctrl: np.ndarray | None  # f64[T, 9] actuator targets per physics step
    phase_end: np.ndarray | None  # int[len(PHASES)] end step of each phase
    keys: np.ndarray | None  # f64[6,3] key TCP positions (world)


def _path_collides(engine: _Engine, base_qpos, obj, path_q, path_tcp, grasp: Grasp,
                   per_segment: int, clearance: float, held_tol: float, opening: float) -> bool:
    """Static check of a planned path: arm or carried object too close to the others.

    Poses: a few joint-space points from home to the pre-grasp and back, and every IK
    point of the Cartesian path (fingers open before the grasp and after the place,
    closed to the object's width while carrying it, which moves with the TCP). A contact
    counts when an arm geom comes within `clearance` of another object or touches the
    table, or the carried object penetrates another deeper than `held_tol` (the settle
    check's tolerance: planned placements may touch their neighbours).
    """
    m, d = engine.check_model, engine.check_data
    arm_adr, finger_adr = engine.panda_qpos_adr[:7], engine.panda_qpos_adr[7:]
    obj_adr = engine.obj_qpos_adr[obj] + np.arange(3)
    obj0 = base_qpos[obj_adr].copy()
    held_geom = engine.obj_geoms[obj]
    others = _other_geoms(engine, obj)
    table = engine.table_geom
    lin = np.linspace(0.0, 1.0, 5)[1:-1, None]
    approach = engine.home_arm + lin * (path_q[0] - engine.home_arm)
    back = path_q[-1] + lin * (engine.home_arm - path_q[-1])
    configs = np.concatenate([approach, path_q, back])
    grasp_i, place_i = len(approach) + per_segment, len(approach) + 4 * per_segment
    tcp = np.concatenate([np.repeat(path_tcp[:1], len(approach), 0), path_tcp,
                          np.repeat(path_tcp[-1:], len(back), 0)])
    open_ = opening
    closed = max(0.0, grasp.width / 2 - _PAD_INNER_OFFSET)
    for j, q in enumerate(configs):
        carrying = grasp_i <= j <= place_i
        d.qpos[:] = base_qpos
        d.qpos[arm_adr] = q
        d.qpos[finger_adr] = closed if carrying else open_
        if carrying:
            d.qpos[obj_adr] = obj0 + tcp[j] - grasp.centre
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon == 0:
            continue
        g = d.contact.geom[: d.ncon]
        dist = d.contact.dist[: d.ncon]
        arm0, arm1 = engine.arm_geoms[g[:, 0]], engine.arm_geoms[g[:, 1]]
        arm_other = (arm0 & others[g[:, 1]]) | (arm1 & others[g[:, 0]])
        at_table = (g[:, 0] == table) | (g[:, 1] == table)
        held = (g[:, 0] == held_geom) | (g[:, 1] == held_geom)
        held_other = held & ~at_table & (others[g[:, 0]] | others[g[:, 1]])
        # (MuJoCo reports pairs within the sum of the two margins: compare dist here.)
        limit = np.where(at_table, 0.0, clearance)
        if np.any(arm_other & (dist < limit)) or (carrying and np.any(held_other
                                                                      & (dist < -held_tol))):
            return True
    return False


def _transfer_heights(grasp: Grasp, place_tcp, positions, others, radius, obj, heights,
                      config: ExecutorConfig) -> np.ndarray:
    """f64[K] transfer TCP height per placement (world, m).

    At least `lift_height` above the grasp and the place; the carried object's bottom
    `transfer_clearance` above every other object near the straight transfer (within the
    hand's reach, `corridor` plus the two footprint radii, of the segment in xy). Lower is
    better: top-down reach near the base shrinks with height.
    """
    a = grasp.centre[:2]
    seg = place_tcp[:, :2] - a  # [K, 2]
    rel = positions[others, :2] - a  # [J, 2]
    t = np.clip(np.einsum("kd,jd->kj", seg, rel) / np.maximum(
        np.einsum("kd,kd->k", seg, seg), 1e-12)[:, None], 0.0, 1.0)
    closest = a + t[..., None] * seg[:, None, :]  # [K, J, 2]
    dist = np.linalg.norm(closest - positions[others, None, :2].transpose(1, 0, 2), axis=-1)
    near = dist < config.corridor + radius[others][None] + radius[obj]
    tops = positions[others, 2] + heights[others]  # [J]
    tallest = np.max(np.where(near, tops[None], -np.inf), axis=1, initial=-np.inf)
    bottom_below_tcp = grasp.centre[2] - positions[obj, 2]
    floor = np.maximum(grasp.centre[2], place_tcp[:, 2]) + config.lift_height
    return np.maximum(floor, tallest + config.transfer_clearance + bottom_below_tcp)


def _bucket(k: int) -> int:
    """Padded placement count (powers of two >= 4), so the IK jit sees few shapes."""
    return max(4, 1 << (k - 1).bit_length())


def plan_execution(scene, positions, obj, placement_points, placement_mask=None,
                   cost_map=None, config: ExecutorConfig = ExecutorConfig(), reference=None,
                   points=None) -> Plan:
    """Grasp, placement choice and control schedule for one action (no simulation).

    Placements are taken in cost order; for each, the grasp axes (narrowest first) and the
    two hand yaws are tried; the first whose whole path has IK solutions and passes the
    static collision check (`_path_collides`) is planned; placements off the table top are
    skipped. None: UNREACHABLE (no reachable, collision-free path to an on-table
    placement); every axis wider than the open gripper: TOO_WIDE.

    Args: as `execute`; `points` f[P,3] the object's cloud (world, m), by default its
    hull vertices at `positions[obj]` (the simulator's ground truth).
    """
    positions, obj, pts, mask, cost, ref = _validate(
        scene, positions, obj, placement_points, placement_mask, cost_map, reference, config)
    engine = _engine(scene, config)
    table = float(scene.problem.table_height)
    cloud = object_points(scene, positions, obj) if points is None else points
    grasps = grasp_candidates(cloud, table, config, config.max_grasp_axes)
    order = [int(i) for i in np.argsort(np.where(mask, cost, np.inf), kind="stable") if mask[i]]
    targets = positions[obj] + pts[order] - ref
    targets[:, 2] = table
    # A placement whose bottom centre is off the table top is never feasible.
    on_table = np.all(np.abs(targets[:, :2] - scene.problem.table_center)
                      <= scene.problem.table_half_extents, axis=1)
    nan3 = np.full(3, np.nan)
    fits = [g for g in grasps if g.width <= MAX_GRIPPER_GAP - 2 * config.finger_margin]
    if not fits:
        return Plan(TOO_WIDE, -1, nan3, grasps[0], grasps[0].yaw, None, None, None, None)
    others = np.flatnonzero(np.arange(scene.num_objects) != obj)
    radius = np.array([sh.footprint_radius for sh in scene.problem.shapes])
    base = engine.base_pos
    base_qpos = object_qpos(scene, positions)
    per = int(config.waypoints_per_segment)
    k_pad = _bucket(len(targets))
    solved: dict = {}

    def solve(axis):
        """IK paths of every placement with grasp axis `axis` (computed once, on demand)."""
        if axis in solved:
            return solved[axis]
        grasp = fits[axis]
        # TCP relative to the bottom centre is kept; the carried object is lifted by place_gap.
        offset = grasp.centre - positions[obj]
        place_tcp = targets + offset + np.array([0.0, 0.0, config.place_gap])
        transfer_z = _transfer_heights(grasp, place_tcp, positions, others, radius, obj,
                                       engine.heights, config)
        yaws = np.array([grasp.yaw, grasp.yaw + np.pi])
        yaws = np.arctan2(np.sin(yaws), np.cos(yaws))
        pad = np.minimum(np.arange(k_pad), len(targets) - 1)
        q, ok = _plan_candidates_jit(
            jnp.asarray(grasp.centre - base, jnp.float32),
            jnp.asarray(place_tcp[pad] - base, jnp.float32),
            jnp.asarray(transfer_z[pad] - base[2], jnp.float32), jnp.asarray(yaws, jnp.float32),
            jnp.asarray(engine.home_arm, jnp.float32), float(config.approach_height), per,
            config.ik, config.ik_track)
        solved[axis] = (grasp, place_tcp, transfer_z, yaws, np.asarray(q, np.float64),
                        np.asarray(ok))
        return solved[axis]

    # Placements in cost order; per placement, every grasp axis. Axes are solved lazily
    # (one vmapped IK call each), the next only when no earlier axis gave a path.
    for k in np.flatnonzero(on_table):
        for axis in range(len(fits)):
            grasp, place_tcp, transfer_z, yaws, q, ok = solve(axis)
            # Of the two yaws, the one turning joint 7 least from home first.
            for y in np.argsort(np.abs(q[k, :, 0, 6] - engine.home_arm[6])):
                if not ok[k, y]:
                    continue
                keys = np.asarray(_key_poses(jnp.asarray(grasp.centre), jnp.asarray(place_tcp[k]),
                                             transfer_z[k], config.approach_height), np.float64)
                path_tcp = np.asarray(_path_points(jnp.asarray(keys - base), per),
                                      np.float64) + base
                opening = finger_opening(grasp.width, config)
                if _path_collides(engine, base_qpos, obj, q[k, y], path_tcp, grasp, per,
                                  config.path_clearance, config.held_penetration_tol, opening):
                    continue
                ctrl, phase_end = control_schedule(engine, q[k, y], per, opening)
                return Plan(OK, order[k], targets[k], grasp, float(yaws[y]), q[k, y], ctrl,
                            phase_end, keys)
    return Plan(UNREACHABLE, -1, nan3, fits[0], fits[0].yaw, None, None, None, None)


def _result(plan: Plan, reason, positions, obj, steps, start) -> ExecResult:
    err = (float(np.linalg.norm(positions[obj] - plan.target))
           if np.all(np.isfinite(plan.target)) else float("nan"))
    return ExecResult(positions=np.asarray(positions, np.float64), reason=int(reason),
                      placement=plan.placement, target=plan.target, error=err,
                      steps=int(steps), seconds=time.perf_counter() - start)


def execute(scene, positions, obj, placement_points, placement_mask=None, cost_map=None,
            config: ExecutorConfig = ExecutorConfig(), reference=None, points=None
            ) -> ExecResult:
    """Picks object `obj` and places it at its lowest-cost reachable placement.

    Args:
      scene: envs.scene.Scene; the Panda starts at home.
      positions: f[n,3] bottom centres of all objects now (world, m; yaws are the
        problem's).
      obj: index of the object to move.
      placement_points: f[K,3] candidate placements of the object's reference point (m).
      placement_mask: bool[K] valid slots (default all).
      cost_map: f[K] cost of each placement, lowest tried first (default slot order).
      config: executor settings and backend.
      reference: f[3] the object's reference point now (the planner's observed centroid);
        default positions[obj] (placement points are then bottom centres; z is ignored,
        the object always goes onto the table top).
      points: f[P,3] the object's cloud for the grasp (default its hull vertices).
    Returns:
      ExecResult (positions after execution, reason, executed placement, error).
    Raises:
      ValueError naming the problem for wrong shapes, an object index out of range, NaN
      placements, an empty mask or unknown settings.
    """
    start = time.perf_counter()
    plan = plan_execution(scene, positions, obj, placement_points, placement_mask, cost_map,
                          config, reference, points)
    positions = np.asarray(positions, np.float64)
    if plan.reason != OK:
        return _result(plan, plan.reason, positions, int(obj), 0, start)
    return simulate([plan], scene, positions[None], [int(obj)], config, start)[0]


def simulate(plans, scene, positions, objs, config: ExecutorConfig, start=None
             ) -> list[ExecResult]:
    """Runs B planned executions (all OK plans of one scene) on the configured backend.

    positions f[B,n,3] start arrangements, objs int[B] moved objects. The MJX backend
    runs them in one vmapped scan (all schedules have the same length); the C backend
    one after another.
    """
    start = time.perf_counter() if start is None else start
    engine = _engine(scene, config)
    qpos0 = np.stack([object_qpos(scene, p) for p in positions])
    if config.backend == "c":
        outs = [_run_c(engine, scene, q, p.ctrl, o) for q, p, o in zip(qpos0, plans, objs)]
    else:
        steps = len(plans[0].ctrl)
        # Pad the batch to a power of two (repeating the last row) to limit recompiles.
        rows = np.minimum(np.arange(_bucket(len(plans))), len(plans) - 1)
        full = np.zeros((len(rows), steps, engine.model.nu))
        full[:, :, engine.ctrl_index] = np.stack([plans[r].ctrl for r in rows])
        other = np.stack([_other_geoms(engine, objs[r]) for r in rows])
        run = _mjx_runner(engine, len(rows), steps, config)
        res = run(jnp.asarray(qpos0[rows], jnp.float32), jnp.asarray(full, jnp.float32),
                  jnp.asarray(engine.obj_bodies[np.asarray(objs)[rows]], jnp.int32),
                  jnp.asarray(other))
        res = [np.asarray(r, np.float64) for r in res]
        outs = [tuple(r[b] for r in res) for b in range(len(plans))]
    results = []
    for plan, pos0, o, (q_end, obj_pos, tcp, depth) in zip(plans, positions, objs, outs):
        reason, final = classify(engine, pos0, q_end, o, obj_pos, tcp, depth, plan.phase_end,
                                 config, scene)
        results.append(_result(plan, reason, final, o, len(plan.ctrl), start))
    return results


def execute_batch(scene, positions, objs, placement_points, placement_mask=None,
                  cost_map=None, config: ExecutorConfig = ExecutorConfig(), references=None
                  ) -> list[ExecResult]:
    """B independent executions in one scene (MJX: one vmapped rollout).

    positions f[B,n,3], objs int[B], placement_points f[B,K,3], placement_mask bool[B,K],
    cost_map f[B,K], references f[B,3] or None. Returns one ExecResult per row.
    """
    start = time.perf_counter()
    positions = np.asarray(positions, np.float64)
    batch = len(positions)
    row = lambda a, b: None if a is None else a[b]  # noqa: E731
    plans = [plan_execution(scene, positions[b], objs[b], placement_points[b],
                            row(placement_mask, b), row(cost_map, b), config,
                            row(references, b)) for b in range(batch)]
    good = [b for b in range(batch) if plans[b].reason == OK]
    results = [None] * batch
    for b in range(batch):
        if plans[b].reason != OK:
            results[b] = _result(plans[b], plans[b].reason, positions[b], int(objs[b]), 0, start)
    if good:
        sims = simulate([plans[b] for b in good], scene, positions[good],
                        [int(objs[b]) for b in good], config, start)
        for b, r in zip(good, sims):
            results[b] = r
    return results


if __name__ == "__main__":
    from envs.executor_video import main

    main()
