"""Franka Emika Panda written into a `mujoco.MjSpec` from its public kinematics.

Body frames, joint axes and ranges follow the Panda's published kinematics (the modified
DH table in `envs.world.kinematics` describes the same chain). Collision geometry is made of
capsules and boxes only (MJX has no box-cylinder collision). The arm is gravity
compensated and held by joint position actuators, so with `ctrl = HOME_QPOS` it stays at
home while objects settle around it.

Collision filtering: every Panda geom has contype=2, conaffinity=1. World geoms with the
MuJoCo default (contype=1, conaffinity=1) collide with the arm, while Panda-Panda pairs
never do (2 & 1 == 0). This excludes all self-collision, adjacent links included; the arm
only follows top-down IK motions in this project, and dropping the 55 self pairs keeps MJX
fast.
"""

from __future__ import annotations

import mujoco
import numpy as np

# Arm joint ranges (rad), joints 1..7.
ARM_JOINT_RANGES = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
    ]
)
# Finger slide range (m), each finger.
FINGER_RANGE = (0.0, 0.04)
# Torque limits (N m) and velocity limits (rad/s), joints 1..7.
ARM_TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
ARM_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
# Home pose: 7 arm joints (rad) then 2 fingers (m, open). Its TCP is at (0.5545, 0, 0.5211)
# in the base frame, the gripper pointing straight down.
HOME_QPOS = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853, 0.04, 0.04])
# Tool centre point offset beyond the hand frame along its z (m).
TCP_OFFSET = 0.1034

JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8)) + (
    "panda_finger_joint1",
    "panda_finger_joint2",
)
ACTUATOR_NAMES = tuple(f"panda_actuator{i}" for i in range(1, 8)) + (
    "panda_finger_actuator1",
    "panda_finger_actuator2",
)
BODY_NAMES = tuple(f"panda_link{i}" for i in range(8)) + (
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
)
TCP_SITE = "panda_tcp"
MATERIAL_NAME = "panda_white"

_S2 = np.sqrt(0.5)
# Child body frames relative to their parent: (pos, quat wxyz), links 1..7 then the hand.
_LINK_FRAMES = (
    ((0.0, 0.0, 0.333), (1.0, 0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (_S2, -_S2, 0.0, 0.0)),
    ((0.0, -0.316, 0.0), (_S2, _S2, 0.0, 0.0)),
    ((0.0825, 0.0, 0.0), (_S2, _S2, 0.0, 0.0)),
    ((-0.0825, 0.384, 0.0), (_S2, -_S2, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (_S2, _S2, 0.0, 0.0)),
    ((0.088, 0.0, 0.0), (_S2, _S2, 0.0, 0.0)),
)
_HAND_FRAME = ((0.0, 0.0, 0.107), (0.9238795, 0.0, 0.0, -0.3826834))
FINGER_POS = (0.0, 0.0, 0.0584)

# Approximate link masses (kg), links 0..7, hand, each finger.
_MASSES = (3.06, 2.34, 2.36, 2.38, 2.43, 3.5, 1.47, 0.45, 0.73, 0.015)
# Collision capsules per link (fromto in the link frame, radius), links 0..7.
_LINK_CAPSULES = (
    (((-0.04, 0.0, 0.06), (0.0, 0.0, 0.14)), 0.065),
    (((0.0, 0.0, -0.19), (0.0, 0.0, -0.05)), 0.06),
    (((0.0, 0.0, 0.0), (0.0, -0.2, 0.0)), 0.06),
    (((0.0, 0.0, -0.12), (0.0825, 0.0, 0.0)), 0.055),
    (((0.0, 0.0, 0.0), (-0.0825, 0.08, 0.0)), 0.055),
    (((0.0, 0.0, -0.31), (0.0, 0.0, -0.06)), 0.05),
    (((0.0, 0.0, -0.02), (0.088, 0.0, 0.0)), 0.05),
    (((0.0, 0.0, -0.03), (0.0, 0.0, 0.07)), 0.045),
)
# Hand box (half sizes, centre) and finger pad box (half sizes, centre for the +y finger).
_HAND_BOX = ((0.025, 0.095, 0.03), (0.0, 0.0, 0.03))
FINGER_BOX = ((0.01, 0.006, 0.025), (0.0, 0.008, 0.028))

# Position actuator gains per joint (N m/rad, N/m). Damping sits on the joints, not in the
# actuators: MuJoCo's Euler integrator treats joint damping implicitly, so the hold is
# stable at dt = 2 ms whatever integrator the scene picks.
_ARM_KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
_ARM_DAMPING = (150.0, 150.0, 120.0, 120.0, 60.0, 60.0, 60.0)
_FINGER_KP, _FINGER_DAMPING, _FINGER_FORCE = 300.0, 20.0, 70.0
_ARM_ARMATURE = 0.1
_PANDA_CONTYPE, _PANDA_CONAFFINITY = 2, 1


def _capsule_inertia(mass: float, p0, p1, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal inertia (kg m^2) of a solid rod along the capsule, expressed at its centre.

    Uses the principal axes of the link frame (good enough for a held arm); returns
    (ipos, diaginertia).
    """
    p0, p1 = np.asarray(p0), np.asarray(p1)
    centre = 0.5 * (p0 + p1)
    axis = p1 - p0
    length = float(np.linalg.norm(axis)) + 2 * radius
    direction = np.abs(axis) / max(np.linalg.norm(axis), 1e-9)
    i_axial = 0.5 * mass * radius**2
    i_trans = mass * (3 * radius**2 + length**2) / 12.0
    diag = i_trans + (i_axial - i_trans) * direction**2
    return centre, np.maximum(diag, 1e-5)


def _add_collision_geom(body, material: str, **kwargs) -> None:
    body.add_geom(
        contype=_PANDA_CONTYPE,
        conaffinity=_PANDA_CONAFFINITY,
        condim=3,
        material=material,
        **kwargs,
    )


def add_panda(spec: mujoco.MjSpec, base_pos=(0.0, 0.0, 0.0)) -> dict:
    """Adds the Panda (links, hand, fingers, actuators, TCP site) to `spec`.

    Args:
      spec: the spec to extend; its worldbody receives body "panda_link0" (fixed base).
      base_pos: (3,) world position of the base (m), identity orientation (facing +x).

    Returns:
      dict of names: "base_body", "bodies", "joints", "actuators", "tcp_site",
      "material", and "home_qpos" / "home_ctrl" (f64[9], HOME_QPOS) for keyframes.
    """
    base_pos = np.asarray(base_pos, dtype=np.float64)
    if base_pos.shape != (3,) or not np.all(np.isfinite(base_pos)):
        raise ValueError(f"base_pos must be 3 finite numbers, got {base_pos!r}")
    if not isinstance(spec, mujoco.MjSpec):
        raise ValueError(f"spec must be a mujoco.MjSpec, got {type(spec).__name__}")
    if any(b.name == BODY_NAMES[0] for b in spec.bodies):
        raise ValueError("spec already contains a Panda (body 'panda_link0')")

    spec.add_material(name=MATERIAL_NAME, rgba=[0.93, 0.93, 0.93, 1.0])
    hinge, slide = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
    capsule, box = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX

    # Hinge ranges are written in the unit the spec's compiler expects (MJCF default: deg).
    angle_scale = 180.0 / np.pi if spec.compiler.degree else 1.0
    body = spec.worldbody.add_body(name=BODY_NAMES[0], pos=base_pos.tolist())
    for link in range(8):
        if link > 0:
            pos, quat = _LINK_FRAMES[link - 1]
            body = body.add_body(name=BODY_NAMES[link], pos=list(pos), quat=list(quat))
            body.gravcomp = 1.0
            body.add_joint(
                name=JOINT_NAMES[link - 1],
                type=hinge,
                axis=[0.0, 0.0, 1.0],
                range=(ARM_JOINT_RANGES[link - 1] * angle_scale).tolist(),
                armature=_ARM_ARMATURE,
                damping=_ARM_DAMPING[link - 1],
            )
        (p0, p1), radius = _LINK_CAPSULES[link]
        body.mass = _MASSES[link]
        ipos, diag = _capsule_inertia(_MASSES[link], p0, p1, radius)
        body.ipos, body.inertia, body.explicitinertial = ipos.tolist(), diag.tolist(), True
        _add_collision_geom(
            body, MATERIAL_NAME, type=capsule, fromto=list(p0) + list(p1), size=[radius, 0, 0]
        )

    hand = body.add_body(name="panda_hand", pos=list(_HAND_FRAME[0]), quat=list(_HAND_FRAME[1]))
    hand.gravcomp = 1.0
    half, centre = _HAND_BOX
    hand.mass, hand.ipos, hand.explicitinertial = _MASSES[8], list(centre), True
    hand.inertia = [
        _MASSES[8] * (half[1] ** 2 + half[2] ** 2) / 3,
        _MASSES[8] * (half[0] ** 2 + half[2] ** 2) / 3,
        _MASSES[8] * (half[0] ** 2 + half[1] ** 2) / 3,
    ]
    _add_collision_geom(hand, MATERIAL_NAME, type=box, size=list(half), pos=list(centre))
    hand.add_site(name=TCP_SITE, pos=[0.0, 0.0, TCP_OFFSET], size=[0.005, 0, 0])

    fhalf, fcentre = FINGER_BOX
    for side, name, joint in ((1.0, BODY_NAMES[9], JOINT_NAMES[7]), (-1.0, BODY_NAMES[10], JOINT_NAMES[8])):
        finger = hand.add_body(name=name, pos=list(FINGER_POS))
        finger.gravcomp = 1.0
        centre = [fcentre[0], side * fcentre[1], fcentre[2]]
        finger.mass, finger.ipos, finger.explicitinertial = _MASSES[9], centre, True
        finger.inertia = [2e-6, 2e-6, 1e-6]
        finger.add_joint(
            name=joint,
            type=slide,
            axis=[0.0, side, 0.0],
            range=list(FINGER_RANGE),
            armature=0.01,
            damping=_FINGER_DAMPING,
        )
        _add_collision_geom(finger, MATERIAL_NAME, type=box, size=list(fhalf), pos=centre)

    for i in range(7):
        act = spec.add_actuator(
            name=ACTUATOR_NAMES[i], target=JOINT_NAMES[i], trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_position(kp=_ARM_KP[i])
        act.ctrlrange = ARM_JOINT_RANGES[i].tolist()
        act.ctrllimited = True
        act.forcerange = [-ARM_TORQUE_LIMITS[i], ARM_TORQUE_LIMITS[i]]
        act.forcelimited = True
    for i in (7, 8):
        act = spec.add_actuator(
            name=ACTUATOR_NAMES[i], target=JOINT_NAMES[i], trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_position(kp=_FINGER_KP)
        act.ctrlrange, act.ctrllimited = list(FINGER_RANGE), True
        act.forcerange, act.forcelimited = [-_FINGER_FORCE, _FINGER_FORCE], True

    return {
        "base_body": BODY_NAMES[0],
        "bodies": BODY_NAMES,
        "joints": JOINT_NAMES,
        "actuators": ACTUATOR_NAMES,
        "tcp_site": TCP_SITE,
        "material": MATERIAL_NAME,
        "home_qpos": HOME_QPOS.copy(),
        "home_ctrl": HOME_QPOS.copy(),
    }


def panda_only_model(base_pos=(0.0, 0.0, 0.0)) -> mujoco.MjModel:
    """Compiles a model holding only the Panda (and a home keyframe "home"); for tests."""
    spec = mujoco.MjSpec()
    add_panda(spec, base_pos)
    spec.add_key(name="home", qpos=HOME_QPOS.tolist(), ctrl=HOME_QPOS.tolist())
    return spec.compile()
