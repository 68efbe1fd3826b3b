"""The arm's motion for one pick-and-place: Cartesian path, IK along it, joint targets.

The key TCP poses (pre-grasp, grasp, lift, above the place, place, retreat) are joined by
vertical descents and lifts and a transfer above the objects near it (`transfer_heights`)
along an arc about the base, linear in radius, azimuth and height; the path is solved by
warm-started top-down IK (envs.world.kinematics.ik_top_down, a lax.scan), vmapped over the
placements and the two hand yaws (`plan_candidates`), and checked statically against
the table and the other objects (`StaticCheck`). `control_schedule` interpolates the
arm's position targets between the IK solutions with a cosine time profile, plus a
velocity feed-forward; the fingers open, close and open on the same clock. Phases: PHASES;
the arm ends at home, out of the camera's way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.world import kinematics
from envs.world import panda
from envs.robot.config import PHASES, ExecutorConfig
from envs.robot.sim import arm_hits, ExecutorModel, other_geoms
from envs.robot.grasp import PAD_INNER_OFFSET, Grasp

# Cartesian segments (interpolated with IK), in path order: start key -> end key.
_CARTESIAN = ("descend", "lift", "transfer", "lower", "retreat")


def key_poses(grasp_tcp, place_tcp, transfer_z, approach):
    """f[6,3] key TCP positions: pre-grasp, grasp, lift, above place, place, retreat.

    transfer_z: TCP height of the transfer (m); approach: pre-grasp / retreat height (m).
    """
    up = jnp.array([0.0, 0.0, 1.0])
    lift = grasp_tcp.at[2].set(transfer_z)
    above = place_tcp.at[2].set(transfer_z)
    return jnp.stack([grasp_tcp + approach * up, grasp_tcp, lift, above, place_tcp,
                      place_tcp + approach * up])


def path_points(keys, per_segment: int):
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
        keys = key_poses(grasp_tcp, place, height, approach)
        q, ok = _solve_path(path_points(keys, per_segment), yaw, q_home, ik_config,
                            track_config)
        return q, jnp.all(ok)

    return jax.vmap(lambda p, h: jax.vmap(lambda y: one(p, h, y))(yaws))(place_tcp, transfer_z)


plan_candidates = jax.jit(_plan_candidates, static_argnums=(6, 7, 8))


def transfer_heights(grasp: Grasp, place_tcp, positions, others, radius, obj, heights,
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


class StaticCheck:
    """Static collision check of one object's candidate paths in one scene state.

    Poses: a few joint-space points from home to the pre-grasp and back, and every IK
    point of the Cartesian path (fingers open before the grasp and after the place,
    closed to the object's width while carrying it, which moves with the TCP). A contact
    counts when an arm geom comes within `path_clearance` of another object or touches the
    table, or the carried object penetrates another deeper than `held_penetration_tol`
    (the settle check's tolerance: planned placements may touch their neighbours) or than
    it already does at rest, whichever is deeper (lifting moves it out of that overlap).

    The poses up to the grasp (the pick) depend on the grasp and the hand yaw only, not on
    the placement: their verdict is computed once per `pick_key` and reused.
    """

    def __init__(self, engine: ExecutorModel, base_qpos: np.ndarray, obj: int,
                 config: ExecutorConfig):
        """base_qpos f[nq]: the scene state (arm at home); obj: the object to move."""
        self.engine, self.base_qpos, self.obj = engine, base_qpos, obj
        self.clearance = float(config.path_clearance)
        self.others = other_geoms(engine, obj)
        self.held = engine.geom_object == obj  # bool[ngeom] its colliding geoms (parts)
        self.obj_adr = engine.qpos_adr[obj] + np.arange(3)
        self.held_limit = np.maximum(config.held_penetration_tol, self._rest_overlap())
        self._pick: dict = {}

    def _contacts(self, qpos: np.ndarray):
        """(geom int[C,2], dist f[C]) of the check model at `qpos`."""
        m, d = self.engine.check_model, self.engine.check_data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        return d.contact.geom[: d.ncon].copy(), d.contact.dist[: d.ncon].copy()

    def _rest_overlap(self) -> np.ndarray:
        """f64[ngeom] penetration (m, >= 0) of the object into each geom at rest."""
        depth = np.zeros(self.engine.check_model.ngeom)
        g, dist = self._contacts(self.base_qpos)
        held, other = self._held_contacts(g)
        np.maximum.at(depth, other[held], -dist[held])
        return depth

    def _held_contacts(self, g: np.ndarray):
        """(bool[C] contacts of the object (any of its parts), int[C] the other geom of
        each contact)."""
        first = self.held[g[:, 0]]
        return first | self.held[g[:, 1]], np.where(first, g[:, 1], g[:, 0])

    def _poses(self, path_q, path_tcp, grasp: Grasp, per_segment: int, opening: float):
        """(qpos f64[J,nq], carrying bool[J], pick int): the poses checked, in path order;
        the first `pick` of them (home to the grasp) do not depend on the placement."""
        e = self.engine
        lin = np.linspace(0.0, 1.0, 5)[1:-1, None]
        approach = e.home_arm + lin * (path_q[0] - e.home_arm)
        back = path_q[-1] + lin * (e.home_arm - path_q[-1])
        configs = np.concatenate([approach, path_q, back])
        grasp_i, place_i = len(approach) + per_segment, len(approach) + 4 * per_segment
        tcp = np.concatenate([np.repeat(path_tcp[:1], len(approach), 0), path_tcp,
                              np.repeat(path_tcp[-1:], len(back), 0)])
        carrying = (np.arange(len(configs)) >= grasp_i) & (np.arange(len(configs)) <= place_i)
        closed = max(0.0, grasp.width / 2 - PAD_INNER_OFFSET)
        qpos = np.repeat(self.base_qpos[None], len(configs), axis=0)
        qpos[:, e.panda_qpos_adr[:7]] = configs
        qpos[:, e.panda_qpos_adr[7:]] = np.where(carrying, closed, opening)[:, None]
        obj0 = self.base_qpos[self.obj_adr]
        qpos[np.ix_(carrying, self.obj_adr)] = obj0 + tcp[carrying] - grasp.centre
        return qpos, carrying, grasp_i + 1

    def _any_collides(self, qpos: np.ndarray, carrying: np.ndarray) -> bool:
        """Whether any of the poses qpos f[J,nq] collides (see the class docstring)."""
        e, table = self.engine, self.engine.table_geom
        for q, carried in zip(qpos, carrying):
            g, dist = self._contacts(q)
            if len(g) == 0:
                continue
            arm_other = arm_hits(e.arm_geoms, self.others, g)
            at_table = (g[:, 0] == table) | (g[:, 1] == table)
            # (MuJoCo reports pairs within the sum of the two margins: compare dist here.)
            if np.any(arm_other & (dist < np.where(at_table, 0.0, self.clearance))):
                return True
            if carried:
                held, other = self._held_contacts(g)
                held_other = held & ~at_table & self.others[other]
                if np.any(held_other & (dist < -self.held_limit[other])):
                    return True
        return False

    def pick_blocked(self, pick_key) -> bool:
        """Whether an earlier path with this `pick_key` already collided on its pick (then
        every path with it does, and it need not be built)."""
        return self._pick.get(pick_key, False)

    def path_collides(self, pick_key, path_q, path_tcp, grasp: Grasp, per_segment: int,
                      opening: float) -> bool:
        """Whether the path collides anywhere.

        Args:
          pick_key: hashable id of (grasp, hand yaw): paths with the same key share the pick.
          path_q: f[5*S+1, 7] IK solutions along the Cartesian path; path_tcp f[5*S+1, 3]
            the TCP positions (world, m); opening: open finger position (m).
        """
        if self.pick_blocked(pick_key):
            return True
        qpos, carrying, pick = self._poses(path_q, path_tcp, grasp, per_segment, opening)
        if pick_key not in self._pick:
            self._pick[pick_key] = self._any_collides(qpos[:pick], carrying[:pick])
        return self._pick[pick_key] or self._any_collides(qpos[pick:], carrying[pick:])


def _smooth(n: int) -> np.ndarray:
    """f64[n] cosine ramp from just above 0 to 1 (n samples)."""
    tau = np.arange(1, n + 1) / n
    return 0.5 * (1.0 - np.cos(np.pi * tau))


def control_schedule(engine: ExecutorModel, path_q: np.ndarray, per_segment: int,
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
