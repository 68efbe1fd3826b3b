"""Panda forward and inverse kinematics in JAX (base frame, metres, radians).

Forward kinematics uses the modified (Craig) DH parameters of the Panda, then the flange,
the hand's -45 deg rotation about its z, and the tool centre point (TCP) 0.1034 m beyond
the hand along its z. Everything is a pure function of one configuration; batch with
jax.vmap.

`ik_top_down` solves for a gripper pointing straight down (hand z = -z of the base) with
a given yaw of the hand's x axis, by damped least squares with a fixed iteration count in
`lax.fori_loop`; the joints are clipped to their limits after every update, so the
result is always within limits, and `ok` says whether the pose was reached.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from envs.world.panda import ARM_JOINT_RANGES, HOME_QPOS, TCP_OFFSET
from envs.sim.precision import float32_matmuls

# Modified DH rows (a_{i-1}, d_i, alpha_{i-1}) for joints 1..7 (m, m, rad).
DH_PARAMS = np.array(
    [
        [0.0, 0.333, 0.0],
        [0.0, 0.0, -np.pi / 2],
        [0.0, 0.316, np.pi / 2],
        [0.0825, 0.0, np.pi / 2],
        [-0.0825, 0.384, -np.pi / 2],
        [0.0, 0.0, np.pi / 2],
        [0.088, 0.0, np.pi / 2],
    ]
)
FLANGE_D = 0.107  # flange offset along joint 7's z (m)
HAND_YAW = -np.pi / 4  # hand frame rotation about the flange z (rad)
HOME_ARM_Q = HOME_QPOS[:7]


@dataclass(frozen=True)
class IKConfig:
    iterations: int = 30  # damped least-squares iterations (fixed, jit friendly)
    damping: float = 1e-2  # Levenberg damping lambda^2 added to J J^T
    max_step: float = 0.4  # largest joint update per iteration (rad, inf-norm)
    rot_weight: float = 0.3  # metres per radian: weight of orientation error vs position
    pos_tol: float = 1e-3  # position error accepted as reached (m)
    rot_tol: float = 1e-2  # orientation error accepted as reached (rad)


def _dh_transform(a, d, alpha, theta):
    """4x4 modified DH transform RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    return jnp.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


@float32_matmuls
def fk_tcp(q: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """TCP pose of the Panda in its base frame.

    Args:
      q: f[7] arm joint angles (rad); extra trailing entries (fingers) are ignored.

    Returns:
      (pos f[3] metres, rot f[3,3]) whose columns are the hand's x, y, z axes.
    """
    q = jnp.asarray(q)
    if q.shape[-1] < 7:
        raise ValueError(f"fk_tcp needs 7 joint angles, got shape {q.shape}")
    q = q[..., :7]
    dh = jnp.asarray(DH_PARAMS, dtype=q.dtype)

    def chain(t, row_and_angle):
        row, angle = row_and_angle
        return t @ _dh_transform(row[0], row[1], row[2], angle), None

    t, _ = jax.lax.scan(chain, jnp.eye(4, dtype=q.dtype), (dh, q))
    c, s = np.cos(HAND_YAW), np.sin(HAND_YAW)
    flange_to_tcp = jnp.array(
        [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, FLANGE_D + TCP_OFFSET], [0, 0, 0, 1.0]],
        dtype=q.dtype,
    )
    t = t @ flange_to_tcp
    return t[:3, 3], t[:3, :3]


def top_down_rotation(yaw) -> jnp.ndarray:
    """f[3,3] hand rotation pointing straight down with its x axis at `yaw` (rad) in xy."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero = jnp.zeros_like(c)
    x_axis = jnp.stack([c, s, zero])
    y_axis = jnp.stack([s, -c, zero])
    z_axis = jnp.stack([zero, zero, zero - 1.0])
    return jnp.stack([x_axis, y_axis, z_axis], axis=-1)


def _pose_error(q, target_pos, target_rot, rot_weight):
    """6-vector [position error (m), weighted rotation error]; zero at the target."""
    pos, rot = fk_tcp(q)
    # Small-angle rotation error: 0.5 * sum_i cross(r_i, r_target_i), exact direction.
    rot_err = 0.5 * jnp.sum(jnp.cross(rot.T, target_rot.T), axis=0)
    return jnp.concatenate([target_pos - pos, rot_weight * rot_err])


def _rotation_angle(rot_a, rot_b):
    """Angle (rad) of the relative rotation between two rotation matrices."""
    cos = 0.5 * (jnp.trace(rot_a.T @ rot_b) - 1.0)
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def _initial_guess(target_pos, yaw, q_init):
    """Seeds joint 1 towards the target's azimuth and joint 7 to the wanted yaw.

    With joints 3 and 5 at zero and the hand pointing down, the hand's yaw is
    q1 - q7 + pi/4; joint 7 is set from that (wrapped into its range), so the solver
    never starts near a half-turn orientation error, where the error gradient vanishes.
    """
    lo, hi = ARM_JOINT_RANGES[:, 0], ARM_JOINT_RANGES[:, 1]
    q1 = jnp.clip(jnp.arctan2(target_pos[1], target_pos[0]), lo[0], hi[0])
    q7 = q1 + np.pi / 4 - yaw
    q7 = jnp.arctan2(jnp.sin(q7), jnp.cos(q7))  # (-pi, pi]
    q7 = jnp.clip(q7, lo[6], hi[6])
    return q_init.at[0].set(q1).at[6].set(q7)


@float32_matmuls
def ik_top_down(
    target_pos: jnp.ndarray,
    yaw=0.0,
    q_init: jnp.ndarray | None = None,
    config: IKConfig = IKConfig(),
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Joint angles putting the TCP at `target_pos` with the gripper pointing down.

    Args:
      target_pos: f[3] TCP target in the base frame (m).
      yaw: angle (rad) of the hand's x axis in the base xy plane; the fingers close along
        the hand's y axis, (sin yaw, -cos yaw, 0).
      q_init: f[7] start configuration (defaults to the home pose); joint 1 is reseeded
        towards the target's azimuth.
      config: solver settings (static).

    Returns:
      (q f[7] within joint limits, ok bool[]: position and orientation within tolerance,
      and finite).
    """
    target_pos = jnp.asarray(target_pos, dtype=jnp.float32)
    if target_pos.shape != (3,):
        raise ValueError(f"target_pos must have shape (3,), got {target_pos.shape}")
    q0 = jnp.asarray(HOME_ARM_Q if q_init is None else q_init, dtype=target_pos.dtype)
    if q0.shape != (7,):
        raise ValueError(f"q_init must have shape (7,), got {q0.shape}")
    yaw = jnp.asarray(yaw, dtype=target_pos.dtype)
    if yaw.shape != ():
        raise ValueError(f"yaw must be a scalar, got shape {yaw.shape}")
    lower = jnp.asarray(ARM_JOINT_RANGES[:, 0], dtype=target_pos.dtype)
    upper = jnp.asarray(ARM_JOINT_RANGES[:, 1], dtype=target_pos.dtype)
    target_rot = top_down_rotation(yaw)
    error_fn = lambda q: _pose_error(q, target_pos, target_rot, config.rot_weight)
    jac_fn = jax.jacfwd(error_fn)

    def step(_, q):
        err = error_fn(q)
        jac = -jac_fn(q)  # d(pose)/dq = -d(err)/dq
        jjt = jac @ jac.T + config.damping * jnp.eye(6, dtype=q.dtype)
        dq = jac.T @ jnp.linalg.solve(jjt, err)
        dq = dq * jnp.minimum(1.0, config.max_step / (jnp.max(jnp.abs(dq)) + 1e-12))
        return jnp.clip(q + dq, lower, upper)

    q = jax.lax.fori_loop(0, config.iterations, step, _initial_guess(target_pos, yaw, q0))
    pos, rot = fk_tcp(q)
    ok = (
        (jnp.linalg.norm(pos - target_pos) < config.pos_tol)
        & (_rotation_angle(rot, target_rot) < config.rot_tol)
        & jnp.all(jnp.isfinite(q))
    )
    q = jnp.where(jnp.isfinite(q), q, q0)
    return q, ok


def _gripper_yaw(target_pos, yaw):
    """yaw or yaw + pi, whichever seeds joint 7 farther from its limits.

    A parallel gripper is symmetric under a half turn, and joint 7's range (5.79 rad)
    leaves a gap shorter than pi, so one of the two always seeds inside the range.
    """
    lo, hi = ARM_JOINT_RANGES[6]
    q1 = jnp.arctan2(target_pos[1], target_pos[0])
    candidates = jnp.stack([yaw, yaw + np.pi])
    q7 = q1 + np.pi / 4 - candidates
    q7 = jnp.arctan2(jnp.sin(q7), jnp.cos(q7))
    slack = jnp.minimum(q7 - lo, hi - q7)
    best = candidates[jnp.argmax(slack)]
    return jnp.arctan2(jnp.sin(best), jnp.cos(best))


@float32_matmuls
def reachable_top_down(pos: jnp.ndarray, yaw=0.0, config: IKConfig = IKConfig()) -> jnp.ndarray:
    """bool[]: a top-down TCP pose at `pos` (base frame, m) is reachable within limits.

    `yaw` (rad) is the wanted hand x axis; as the gripper is symmetric under a half turn,
    one IK solve is run at whichever of `yaw`, `yaw + pi` suits joint 7 better.
    """
    pos = jnp.asarray(pos, dtype=jnp.float32)
    if pos.shape != (3,):
        raise ValueError(f"pos must have shape (3,), got {pos.shape}")
    yaw = jnp.asarray(yaw, dtype=jnp.float32)
    _, ok = ik_top_down(pos, _gripper_yaw(pos, yaw), config=config)
    return ok
