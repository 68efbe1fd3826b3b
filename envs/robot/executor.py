"""The low-level agent: a simulated Panda picks the chosen object and places it.

`execute(scene, positions, obj, placement_points, placement_mask, cost_map)` turns one
planned action (the planner's placement points and cost map, nerp_jax.planner.PlanResult)
into a pick-and-place by the simulated Franka Panda of the scene and reports how it went
(ExecResult); `execute_batch` runs B of them in one scene, `execute_many` B of them in B
scenes (for a batch of problems). The steps, and where they live:

1. Grasps (envs.robot.grasp): top-down grasps from the object's camera cloud (the loop's
   observation; `grasp_source` "hull": the simulator's hull, an oracle), on the planner's
   grasp axes (nerp_jax.hand), at several heights; none narrow enough for the open
   gripper: "too_wide"; a cloud too thin: "no_grasp_from_cloud".
2. Placement choice (`plan_execution`, here): every grasp is scored by the clearance of
   its open hand to the other objects' clouds at the pick and at each placement, in one
   vectorised call; none clear: "hand_blocked", before any IK. Placements are tried in
   cost order (masked slots and off-table spots skipped); for each, the grasps clear
   there, clearest first, and the two equivalent hand yaws (a half turn apart); the first
   whose whole Cartesian path (pre-grasp, grasp, lift, transfer, lower, retreat) has
   top-down IK solutions and passes a static collision check (envs.robot.path) is
   executed. None: "unreachable" (no IK path) or "path_blocked" (IK paths exist, each
   collides), nothing moves.
3. Trajectory (envs.robot.path.control_schedule): joint targets per physics step along
   that path, through the phases PHASES (envs.robot.config, with ExecutorConfig).
4. Simulation, one control schedule, on the world runner (envs.physics.world) with the
   executor's MuJoCo model and outcome rules (envs.robot.sim: `run_executions`, `classify`):
   "c"   C MuJoCo, one execution at a time; fast on a CPU (tests, CI).
   "mjx" MJX: `execute_many` / `execute_batch` vmap B executions (of B scenes of one
         layout, or of one scene) in one jitted rollout; for the GPU.
   "auto" MJX on a GPU or TPU, else C (envs.physics.backend).
5. Outcome: REASON_NAMES, "ok" or the first failure that applies (`classify`).

Placement points are reference points of the moved object (the planner's are observed
centroids): the object's bottom centre goes to positions[obj] + (point - reference), on the
table top, keeping its yaw; `reference` defaults to the bottom centre itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

# The executor's public names (outcome codes, config, grasp helpers) are importable from here.
from envs.sim.batching import bucket_size
from envs.robot.config import (  # noqa: F401
    ARM_COLLIDED, DROPPED_EARLY, GRASP_SLIPPED, HAND_BLOCKED, NAN, NO_GRASP_FROM_CLOUD, OK,
    PATH_BLOCKED, PHASES, REASON_NAMES, TOO_WIDE, UNREACHABLE, ExecutorConfig)
from envs.robot.path import (
    StaticCheck, key_poses, path_points, plan_candidates, transfer_heights,
    control_schedule)
from envs.physics.backend import check_physics, resolve_physics
from envs.robot.sim import classify, executor_model, run_executions
from envs.robot.grasp import (  # noqa: F401
    MAX_GRIPPER_GAP, PAD_TIP_BELOW_TCP, Grasp, NoGraspFromCloud, finger_opening,
    grasp_candidates, grasp_clearance, grasp_clouds, grasp_order, object_points, plan_grasp)
from envs.world.scene import object_qpos
from nerp_jax import hand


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


@dataclass(frozen=True)
class Plan:
    """One execution ready to simulate (or the reason it cannot be)."""

    reason: int  # OK, UNREACHABLE, PATH_BLOCKED or TOO_WIDE
    placement: int  # chosen placement slot (-1 if none)
    target: np.ndarray  # f64[3] bottom-centre target of the object (NaN if none)
    grasp: Grasp  # the grasp
    yaw: float  # executed hand yaw (world, rad): the grasp's or a half turn from it
    path_q: np.ndarray | None  # f64[5*S+1, 7] IK along the Cartesian path
    ctrl: np.ndarray | None  # f64[T, 9] actuator targets per physics step
    phase_end: np.ndarray | None  # int[len(PHASES)] end step of each phase
    keys: np.ndarray | None  # f64[6,3] key TCP positions (world)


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
    check_physics(config.backend, "ExecutorConfig.backend")
    if len(config.phase_seconds) != len(PHASES) or min(config.phase_seconds) <= 0:
        raise ValueError(f"phase_seconds must be {len(PHASES)} positive durations")
    if config.waypoints_per_segment < 1:
        raise ValueError("waypoints_per_segment must be >= 1")
    if not (isinstance(config.min_rows, int) and config.min_rows >= 1):
        raise ValueError(f"min_rows must be an integer >= 1, got {config.min_rows!r}")
    return positions, int(obj), points, mask, cost, ref


def _no_plan(reason: int, grasp: Grasp | None = None) -> Plan:
    """A Plan that executes nothing (UNREACHABLE, PATH_BLOCKED, HAND_BLOCKED, TOO_WIDE or
    NO_GRASP_FROM_CLOUD), with `grasp` (None: no grasp was found)."""
    if grasp is None:
        grasp = Grasp(centre=np.full(3, np.nan), yaw=float("nan"), width=float("nan"),
                      top=float("nan"))
    return Plan(reason, -1, np.full(3, np.nan), grasp, grasp.yaw, None, None, None, None)


def plan_execution(scene, positions, obj, placement_points, placement_mask=None,
                   cost_map=None, config: ExecutorConfig = ExecutorConfig(), reference=None,
                   points=None, clouds=None, cloud_mask=None) -> Plan:
    """Grasp, placement choice and control schedule for one action (no simulation).

    Grasps come from the object's cloud (`grasp_clouds`); every grasp is scored at the
    pick and at each placement by the clearance of its open hand to the other objects'
    points (`grasp_clearance`), in one call, before any IK. Placements are taken in cost
    order; for each, the grasps still clear there, clearest first, with the two hand yaws;
    the first whose whole path has IK solutions and passes the static collision check
    (`StaticCheck`) is planned; placements off the table top are skipped. None: UNREACHABLE
    (no path with IK solutions to an on-table placement), PATH_BLOCKED (some, but each
    collides) or HAND_BLOCKED (no grasp clear at the pick and at any placement); every axis
    wider than the open gripper: TOO_WIDE; a cloud too thin: NO_GRASP_FROM_CLOUD.

    Args: as `execute`.
    """
    positions, obj, pts, mask, cost, ref = _validate(
        scene, positions, obj, placement_points, placement_mask, cost_map, reference, config)
    engine = executor_model(scene, config)
    table = float(scene.problem.table_height)
    cloud, obstacles = grasp_clouds(scene, positions, obj, config, clouds, cloud_mask, points)
    try:
        grasps = grasp_candidates(cloud, table, config, config.max_grasp_axes)
    except NoGraspFromCloud:
        return _no_plan(NO_GRASP_FROM_CLOUD)
    order = [int(i) for i in np.argsort(np.where(mask, cost, np.inf), kind="stable") if mask[i]]
    targets = positions[obj] + pts[order] - ref
    targets[:, 2] = table
    # A placement whose bottom centre is off the table top is never feasible.
    on_table = np.all(np.abs(targets[:, :2] - scene.problem.table_center)
                      <= scene.problem.table_half_extents, axis=1)
    fits = [g for g in grasps if g.width <= config.hand.max_grasp_width]
    if not fits:
        return _no_plan(TOO_WIDE, grasps[0])
    if not on_table.any():
        return _no_plan(UNREACHABLE, fits[0])
    gap = grasp_clearance(fits, obstacles, np.concatenate(
        [np.zeros((1, 3)), targets - positions[obj]]), config)  # [1+K, G]
    free = ~hand.hand_blocked(config.hand, gap)
    clear = free[:1] & free[1:] & on_table[:, None]  # [K, G]
    if not clear.any():
        return _no_plan(HAND_BLOCKED, fits[0])
    ranked = grasp_order(gap, config)
    others = np.flatnonzero(np.arange(scene.num_objects) != obj)
    radius = np.array([sh.footprint_radius for sh in scene.problem.shapes])
    base = engine.base_pos
    base_qpos = object_qpos(scene, positions)
    per = int(config.waypoints_per_segment)
    k_pad = bucket_size(len(targets))
    solved: dict = {}

    def solve(axis):
        """IK paths of every placement with grasp `axis` (computed once, on demand)."""
        if axis in solved:
            return solved[axis]
        grasp = fits[axis]
        # TCP relative to the bottom centre is kept; the carried object is lifted by place_gap.
        offset = grasp.centre - positions[obj]
        place_tcp = targets + offset + np.array([0.0, 0.0, config.place_gap])
        transfer_z = transfer_heights(grasp, place_tcp, positions, others, radius, obj,
                                       engine.heights, config)
        yaws = np.array([grasp.yaw, grasp.yaw + np.pi])
        yaws = np.arctan2(np.sin(yaws), np.cos(yaws))
        pad = np.minimum(np.arange(k_pad), len(targets) - 1)
        q, ok = plan_candidates(
            jnp.asarray(grasp.centre - base, jnp.float32),
            jnp.asarray(place_tcp[pad] - base, jnp.float32),
            jnp.asarray(transfer_z[pad] - base[2], jnp.float32), jnp.asarray(yaws, jnp.float32),
            jnp.asarray(engine.home_arm, jnp.float32), float(config.approach_height), per,
            config.ik, config.ik_track)
        solved[axis] = (grasp, place_tcp, transfer_z, yaws, np.asarray(q, np.float64),
                        np.asarray(ok))
        return solved[axis]

    # Placements in cost order; per placement, the grasps clear there, clearest first.
    # Grasps are solved lazily (one vmapped IK call each), the next only when no earlier
    # one gave a path.
    blocked = False  # an IK path existed but collided
    check = StaticCheck(engine, base_qpos, obj, config)
    for k in np.flatnonzero(clear.any(axis=1)):
        for axis in ranked[k][clear[k, ranked[k]]]:
            grasp, place_tcp, transfer_z, yaws, q, ok = solve(int(axis))
            # Of the two yaws, the one turning joint 7 least from home first.
            for y in np.argsort(np.abs(q[k, :, 0, 6] - engine.home_arm[6])):
                if not ok[k, y]:
                    continue
                if check.pick_blocked((int(axis), y)):
                    blocked = True
                    continue
                keys = np.asarray(key_poses(jnp.asarray(grasp.centre), jnp.asarray(place_tcp[k]),
                                             transfer_z[k], config.approach_height), np.float64)
                path_tcp = np.asarray(path_points(jnp.asarray(keys - base), per),
                                      np.float64) + base
                opening = finger_opening(grasp.width, config)
                if check.path_collides((int(axis), y), q[k, y], path_tcp, grasp, per, opening):
                    blocked = True
                    continue
                ctrl, phase_end = control_schedule(engine, q[k, y], per, opening)
                return Plan(OK, order[k], targets[k], grasp, float(yaws[y]), q[k, y], ctrl,
                            phase_end, keys)
    return _no_plan(PATH_BLOCKED if blocked else UNREACHABLE, fits[0])


def _result(plan: Plan, reason, positions, obj, steps, start) -> ExecResult:
    err = (float(np.linalg.norm(positions[obj] - plan.target))
           if np.all(np.isfinite(plan.target)) else float("nan"))
    return ExecResult(positions=np.asarray(positions, np.float64), reason=int(reason),
                      placement=plan.placement, target=plan.target, error=err,
                      steps=int(steps), seconds=time.perf_counter() - start)


def execute(scene, positions, obj, placement_points, placement_mask=None, cost_map=None,
            config: ExecutorConfig = ExecutorConfig(), reference=None, points=None,
            clouds=None, cloud_mask=None) -> ExecResult:
    """Picks object `obj` and places it at its lowest-cost reachable placement.

    Args:
      scene: envs.world.scene.Scene; the Panda starts at home.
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
      points: f[P,3] the object's cloud for the grasp (default: as `grasp_clouds`).
      clouds: f[N>=n,P,3] every object's cloud now (the loop's current observation,
        world m) with cloud_mask bool[N] its valid slots; default the camera's view.
    Returns:
      ExecResult (positions after execution, reason, executed placement, error).
    Raises:
      ValueError naming the problem for wrong shapes, an object index out of range, NaN
      placements, an empty mask or unknown settings.
    """
    start = time.perf_counter()
    plan = plan_execution(scene, positions, obj, placement_points, placement_mask, cost_map,
                          config, reference, points, clouds, cloud_mask)
    positions = np.asarray(positions, np.float64)
    if plan.reason != OK:
        return _result(plan, plan.reason, positions, int(obj), 0, start)
    return simulate([plan], [scene], positions[None], [int(obj)], config, start)[0]


def simulate(plans, scenes, positions, objs, config: ExecutorConfig, start=None
             ) -> list[ExecResult]:
    """Runs B planned executions (OK plans, row b in scenes[b]) on the configured backend.

    positions f[B,n,3] start arrangements, objs int[B] moved objects. The MJX backend
    runs them in one vmapped scan (all schedules have the same length, all scenes one
    layout); the C backend one after another.
    """
    start = time.perf_counter() if start is None else start
    engines = [executor_model(s, config) for s in scenes]
    qpos0 = np.stack([object_qpos(s, p) for s, p in zip(scenes, positions)])
    outs = run_executions(engines, qpos0, [p.ctrl for p in plans], objs, config,
                          resolve_physics(config.backend))
    results = []
    for plan, engine, scene, pos0, o, (q_end, obj_pos, tcp, depth) in zip(
            plans, engines, scenes, positions, objs, outs):
        reason, final = classify(engine, pos0, q_end, o, obj_pos, tcp, depth, plan.phase_end,
                                 config, scene)
        results.append(_result(plan, reason, final, o, len(plan.ctrl), start))
    return results


def execute_many(scenes, positions, objs, placement_points, placement_mask=None,
                 cost_map=None, config: ExecutorConfig = ExecutorConfig(), references=None,
                 clouds=None, cloud_masks=None) -> list[ExecResult]:
    """B independent executions, row b in scenes[b] (MJX: one vmapped rollout).

    Scenes may repeat; with the MJX backend they must share a layout (object count).
    positions: B arrays f[n_b,3]; objs int[B]; placement_points B arrays f[K,3];
    placement_mask, cost_map, references, clouds, cloud_masks: None or B entries (as
    `execute` takes them).
    Returns one ExecResult per row.
    """
    start = time.perf_counter()
    batch = len(scenes)
    if not (len(positions) == len(objs) == len(placement_points) == batch):
        raise ValueError(f"execute_many needs one entry per row: {batch} scenes, "
                         f"{len(positions)} positions, {len(objs)} objs, "
                         f"{len(placement_points)} placement_points")
    row = lambda a, b: None if a is None else a[b]  # noqa: E731
    plans = [plan_execution(scenes[b], positions[b], objs[b], placement_points[b],
                            row(placement_mask, b), row(cost_map, b), config,
                            row(references, b), clouds=row(clouds, b),
                            cloud_mask=row(cloud_masks, b)) for b in range(batch)]
    results = [None] * batch
    for b in range(batch):
        if plans[b].reason != OK:
            results[b] = _result(plans[b], plans[b].reason, np.asarray(positions[b], np.float64),
                                 int(objs[b]), 0, start)
    good = [b for b in range(batch) if plans[b].reason == OK]
    if good:
        sims = simulate([plans[b] for b in good], [scenes[b] for b in good],
                        [np.asarray(positions[b], np.float64) for b in good],
                        [int(objs[b]) for b in good], config, start)
        for b, r in zip(good, sims):
            results[b] = r
    return results


def execute_batch(scene, positions, objs, placement_points, placement_mask=None,
                  cost_map=None, config: ExecutorConfig = ExecutorConfig(), references=None
                  ) -> list[ExecResult]:
    """B independent executions in one scene (MJX: one vmapped rollout).

    positions f[B,n,3], objs int[B], placement_points f[B,K,3], placement_mask bool[B,K],
    cost_map f[B,K], references f[B,3] or None. Returns one ExecResult per row.
    """
    return execute_many([scene] * len(positions), np.asarray(positions, np.float64), objs,
                        placement_points, placement_mask, cost_map, config, references)
