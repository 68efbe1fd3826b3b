"""Settings and shared definitions of the Panda executor (envs.robot.executor).

Outcome codes (REASON_NAMES), execution phases (PHASES) and ExecutorConfig, the settings
every part of the executor reads (its physics names are envs.physics.backend's PHYSICS).
The hand's geometry is the planner's (`ExecutorConfig.hand`, nerp_jax.hand.HandGeometry).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from envs.physics.backend import DEFAULT_PHYSICS
from envs.world import kinematics
from nerp_jax.hand import HandGeometry

(OK, UNREACHABLE, TOO_WIDE, GRASP_SLIPPED, DROPPED_EARLY, ARM_COLLIDED, NAN,
 PATH_BLOCKED, HAND_BLOCKED, NO_GRASP_FROM_CLOUD) = range(10)
# unreachable: no placement has IK solutions along its path; path_blocked: some do, but
# each such path fails the static collision check (the arm or the carried object would hit
# the table or another object); hand_blocked: before any IK, every grasp's open hand meets
# another object's cloud at the pick or at every placement; no_grasp_from_cloud: the
# object's cloud has too few points (occluded) or a degenerate footprint.
REASON_NAMES = ("ok", "unreachable", "too_wide", "grasp_slipped", "dropped_early",
                "arm_collided", "nan", "path_blocked", "hand_blocked", "no_grasp_from_cloud")
GRASP_SOURCES = ("cloud", "hull")
PHASES = ("approach", "descend", "close", "lift", "transfer", "lower", "release",
          "retreat", "home", "settle")


@dataclass(frozen=True)
class ExecutorConfig:
    """Executor settings (metres, seconds, radians unless noted)."""

    backend: str = DEFAULT_PHYSICS  # "auto" (MJX on a GPU/TPU, else C), "c" (C MuJoCo, one execution at a time) or "mjx" (vmapped)
    grasp_source: str = "cloud"  # grasps from "cloud" (the object's camera cloud, as a robot) or "hull" (the simulator's hull vertices: an oracle)
    hand: HandGeometry = field(default_factory=HandGeometry)  # the hand, as the planner sees it
    min_cloud_points: int = 8  # fewer distinct cloud points: no_grasp_from_cloud
    contact_above_tcp: float = 0.006  # TCP this far below the object's widest height (m)
    comfort_clearance: float = 0.01  # grasps clearer than this (m) rank by preference alone
    approach_height: float = 0.08  # pre-grasp / retreat TCP height above grasp / place (m)
    transfer_clearance: float = 0.03  # carried bottom above other objects near the path (m)
    lift_height: float = 0.05  # least lift above the grasp and the place (m)
    corridor: float = 0.1  # objects this close to the transfer (plus radii) are cleared (m)
    place_gap: float = 0.002  # object bottom above the table top when released (m)
    # Seconds per phase, in PHASES order.
    phase_seconds: tuple = (1.2, 0.8, 0.6, 0.8, 1.6, 0.9, 0.5, 0.6, 1.2, 0.4)
    waypoints_per_segment: int = 8  # IK points per Cartesian segment
    path_clearance: float = 0.004  # the planned arm keeps this far from other objects (m)
    held_penetration_tol: float = 0.004  # the carried object may overlap others this much
    # in the plan (m; as envs.physics.settle's penetration_tol)
    max_grasp_axes: int = 6  # closing directions tried per object, narrowest first (each
    # at up to 4 heights and 2 hand yaws)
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
    impratio: float = 30.0  # friction-to-normal impedance ratio: tapered objects creep out of a softer grip
    elliptic_cones: bool = False  # elliptic friction cones in the executor model
    arm_joint_damping: float = 0.5  # passive arm joint damping left in the model (N m s/rad)
    ik: kinematics.IKConfig = field(default_factory=lambda: kinematics.IKConfig(iterations=40))
    # IK of each later path point, warm started from the previous one
    ik_track: kinematics.IKConfig = field(default_factory=lambda: kinematics.IKConfig(iterations=8))
    fast_compile: bool = False  # MJX: low XLA optimisation (faster compile, slower steps)
    min_rows: int = 1  # MJX: pad every rollout to at least this many rows (one compiled shape)

    def __post_init__(self):
        if self.grasp_source not in GRASP_SOURCES:
            raise ValueError(f"ExecutorConfig.grasp_source must be one of {GRASP_SOURCES}, "
                             f"got {self.grasp_source!r}")

