"""Batched settling and validity checks of candidate placements (MJX or C MuJoCo).

`settle_placements(scene, positions)` takes B candidate arrangements of one Scene (all n
objects at given bottom-centre positions, typically one of them moved), simulates each
with the Panda held at home by its actuators until every object is at rest or a step
limit, and says for each candidate whether it is valid and, if not, why.
`settle_scenes(scenes, positions)` does the same for candidates of S scenes at once.

Checks, in priority order (the first that applies is the reason):
  NAN               the state became non-finite (positions fall back to the placement).
  INTERPENETRATION  a contact involving an object penetrates deeper than
                    `penetration_tol` in the placed (unsimulated) state, or an object
                    that stayed on the table got pushed farther than `max_displacement`.
  FELL_OFF_TABLE    an object's bottom centre ended below the table top or outside it.
  TIPPED_OVER       an object on the table ended tilted more than `max_tilt_deg` from
                    upright (the caller's state, positions with fixed yaws, cannot hold it).
  STILL_MOVING      an object still moves faster than the rest thresholds at the end.
  UNREACHABLE       the Panda cannot reach top-down above the moved object at its
                    current position or at its placement (grasp and pre-grasp poses).

Time stepping (envs.physics.world, the one runner of both backends): the candidates of the
scenes of one layout (object count) are rows of one World; chunks of `check_every` steps
are run, and after each chunk (from `min_steps` on) a candidate ends once every object is
at rest (or fallen), else at `max_steps`; each candidate ends on its own, so its verdict
does not depend on its batch. MJX ("mjx"): one jitted program, rows vmapped in a
lax.while_loop, the scenes' canonical models (envs.sim.mjx_stack) stacked as an
argument, so every scene of a layout shares it. C MuJoCo ("c"): the same schedule row by
row with `mujoco.mj_step` (`threads` in parallel; far faster than MJX on a CPU for small
batches). "auto" (the default): MJX on a GPU or TPU, else C, resolved once per call. Both
use the same model and agree closely.

The settle is build, run, classify: the scene's settle model (envs.physics.settle_model:
the Panda held at home, arm geoms far from the culling box culled, the table top a plane,
so an object pushed past the table's edge stays at table height and is flagged by its
bottom centre being outside the table top), one world-runner call, then the checks.
Reachability is a verifier the caller passes (envs.physics.reach; `reach=None` is the
Panda's top-down check of `TopDownReach`), and the culling box is an argument
(`cull_box=None`: the largest table ProblemConfig draws, `problem_cull_box()`).

Cost on a 2-core CPU: the C backend settles a few dozen candidates per second; compiling
the MJX program for a mesh scene takes minutes there (convex-mesh collision code), so
MJX is the backend for the GPU machine and for large batches.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.physics import world as world_lib
from envs.physics.backend import DEFAULT_PHYSICS, check_physics, resolve_physics
from envs.physics.engine import world_of
from envs.physics.reach import ReachQuery, Reachability, TopDownReach
from envs.physics.settle_model import CullBox, SettleModel, problem_cull_box, settle_model
from envs.sim.runner import RunSpec
from envs.world.scene import object_qpos

OK, INTERPENETRATION, FELL_OFF_TABLE, STILL_MOVING, UNREACHABLE, NAN, TIPPED_OVER = range(7)
REASON_NAMES = ("ok", "interpenetration", "fell_off_table", "still_moving", "unreachable", "nan",
                "tipped_over")


@dataclass(frozen=True)
class SettleConfig:
    max_steps: int = 400  # physics step limit (steps of the model's timestep)
    min_steps: int = 50  # steps before the first rest check
    check_every: int = 25  # steps per chunk between rest checks
    rest_lin_vel: float = 0.01  # an object is at rest below this speed (m/s)
    rest_ang_vel: float = 0.2  # ... and below this angular speed (rad/s)
    penetration_tol: float = 0.004  # allowed initial contact penetration (m)
    max_displacement: float = 0.02  # larger xy push of an on-table object: interpenetration (m)
    fall_tol: float = 0.01  # bottom centre this far below the table top counts as fallen (m)
    max_tilt_deg: float = 20.0  # an object tilted farther from upright has tipped over (deg)
    check_reachability: bool = True  # run the reachability verifier (envs.physics.reach)
    grasp_depth: float = 0.02  # default verifier: TCP this far below the object's top, capped at half its height (m)
    approach_height: float = 0.10  # default verifier: pre-grasp TCP height above the grasp point (m)
    arm_cull_margin: float = 0.05  # arm geoms farther than this from the object volume never collide (m)
    backend: str = DEFAULT_PHYSICS  # "auto" (MJX on a GPU/TPU, else C), "mjx" (jitted, vmapped) or "c" (C MuJoCo per candidate)
    fast_compile: bool = False  # MJX: low XLA optimisation, ~4x faster compile, slower steps
    threads: int = 1  # C: candidates stepped in parallel threads
    max_geom_pairs: int = -1  # MJX: narrowphase for the closest this many pairs per type (-1: all)
    merge_mesh_pairs: bool = False  # MJX: one collision call per geom-type pair, not per mesh pair
    timestep: float = 0.0  # physics step of the settle model (s; 0: the scene's)

    def run_spec(self) -> RunSpec:
        """The world runner's schedule of this config."""
        return RunSpec(
            max_steps=self.max_steps, check_every=self.check_every, min_steps=self.min_steps,
            stop_at_rest=True, rest_lin_vel=self.rest_lin_vel, rest_ang_vel=self.rest_ang_vel,
            fast_compile=self.fast_compile)

    def reach(self) -> Reachability:
        """The default reachability verifier of this config (the Panda's, top-down)."""
        return TopDownReach(grasp_depth=self.grasp_depth, approach_height=self.approach_height)


@struct.dataclass
class SettleResult:
    """Outcome of settling B candidates of one scene with n objects.

    Attributes:
      positions: f32[B, n, 3] settled bottom-centre positions (m, world).
      valid: bool[B] the candidate passed every check.
      reason: int32[B] index into REASON_NAMES (OK when valid).
      moved: int32[B] the moved object per candidate (-1 if none).
      steps: int32[] physics steps simulated.
      penetration: f32[B] deepest initial contact penetration (m, >= 0).
    """

    positions: jnp.ndarray
    valid: jnp.ndarray
    reason: jnp.ndarray
    moved: jnp.ndarray
    steps: jnp.ndarray
    penetration: jnp.ndarray

    def reason_names(self) -> list[str]:
        """Human-readable reason per candidate."""
        return [REASON_NAMES[int(r)] for r in np.asarray(self.reason)]


def _at_rest(qvel, dof_adr, config: SettleConfig) -> np.ndarray:
    """bool[B]: every object of each candidate's end velocities qvel f[B, nv] at rest."""
    lin = np.linalg.norm(qvel[:, dof_adr[:, None] + np.arange(3)], axis=-1)
    ang = np.linalg.norm(qvel[:, dof_adr[:, None] + 3 + np.arange(3)], axis=-1)
    return np.all((lin < config.rest_lin_vel) & (ang < config.rest_ang_vel), axis=1)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """f64[..., 3, 3] rotation matrices from unit quaternions f[..., 4] (w x y z)."""
    w, x, y, z = np.moveaxis(quat / np.linalg.norm(quat, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _validate(scene, positions, moved, current, config: SettleConfig):
    n = scene.num_objects
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (n, 3) or positions.shape[0] < 1:
        raise ValueError(f"positions must have shape (B >= 1, {n}, 3), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions contain NaN or inf")
    current = np.asarray(scene.problem.start_pos if current is None else current, np.float64)
    if current.shape != (n, 3) or not np.all(np.isfinite(current)):
        raise ValueError(f"current_positions must be finite with shape ({n}, 3), got {current.shape}")
    if moved is None:
        changed = np.abs(positions - current[None]).max(axis=-1) > 1e-6  # [B, n]
        if np.any(changed.sum(axis=1) > 1):
            raise ValueError(
                "several objects differ from current_positions in one candidate; pass moved="
            )
        moved = np.where(changed.any(axis=1), changed.argmax(axis=1), -1)
    moved = np.asarray(moved)
    if moved.shape != (len(positions),) or not np.issubdtype(moved.dtype, np.integer):
        raise ValueError(f"moved must be int[{len(positions)}], got {moved.dtype}{moved.shape}")
    if np.any((moved < -1) | (moved >= n)):
        raise ValueError(f"moved entries must lie in [-1, {n}), got {moved}")
    check_physics(config.backend, "SettleConfig.backend")
    if config.check_every < 1 or config.max_steps < 1 or config.min_steps < 0:
        raise ValueError("check_every and max_steps must be >= 1, min_steps >= 0")
    for name in ("rest_lin_vel", "rest_ang_vel", "penetration_tol", "max_displacement"):
        if not getattr(config, name) > 0:
            raise ValueError(f"SettleConfig.{name} must be > 0")
    if config.max_geom_pairs == 0 or config.max_geom_pairs < -1 or config.timestep < 0:
        raise ValueError("SettleConfig.max_geom_pairs must be -1 or >= 1 and timestep >= 0")
    if not 0.0 < config.max_tilt_deg <= 180.0:
        raise ValueError(f"SettleConfig.max_tilt_deg must lie in (0, 180], got "
                         f"{config.max_tilt_deg}")
    return positions, moved.astype(np.int32), current


@dataclass(frozen=True)
class _Batch:
    """One scene's candidates, ready to simulate and to classify afterwards."""

    engine: SettleModel
    positions: np.ndarray  # f64[B, n, 3] requested bottom centres
    moved: np.ndarray  # int32[B]
    current: np.ndarray  # f64[n, 3] arrangement before the move
    qpos: np.ndarray  # f64[B, nq] start states
    pos_index: np.ndarray  # int[n, 3] qpos indices of object positions
    quat_index: np.ndarray  # int[n, 4] ... and quaternions
    local_offset: np.ndarray  # f64[n, 3] bottom centre in each body frame


def model_of(scene, config: SettleConfig = SettleConfig(),
             cull_box: CullBox | None = None) -> SettleModel:
    """The settle model of `scene` under `config` (cached while the scene lives; cull_box
    None: `problem_cull_box()`)."""
    cull_box = problem_cull_box() if cull_box is None else cull_box
    return settle_model(scene, config.arm_cull_margin, cull_box, config.timestep)


def _prepare(scene, positions, config: SettleConfig, moved, current_positions,
             cull_box: CullBox) -> _Batch:
    """Validates one scene's candidates and builds their start states."""
    positions, moved, current = _validate(scene, positions, moved, current_positions, config)
    engine = model_of(scene, config, cull_box)
    # Candidate qpos: translate each object's free joint by its displacement from current.
    base_qpos = np.asarray(object_qpos(scene, current), np.float64)
    qpos = np.repeat(base_qpos[None], len(positions), axis=0)
    pos_index = engine.qpos_adr[:, None] + np.arange(3)
    qpos[:, pos_index] += positions - current[None]
    # Offset of each object frame from its body origin, in the body frame (fixed per object).
    quat_index = engine.qpos_adr[:, None] + 3 + np.arange(4)
    body_rot0 = _quat_to_mat(base_qpos[quat_index])  # [n, 3, 3]
    local_offset = np.einsum("nji,nj->ni", body_rot0, current - base_qpos[pos_index])
    return _Batch(engine, positions, moved, current, qpos, pos_index, quat_index, local_offset)


def _fallen_z(batch: _Batch, config: SettleConfig) -> np.ndarray:
    return np.full(len(batch.qpos), batch.engine.table_height - config.fall_tol)


def _classify(scene, batch: _Batch, q_end, v_end, depth, steps, config: SettleConfig,
              reach: Reachability | None) -> SettleResult:
    """Checks the simulated end states of one scene's candidates (module docstring)."""
    engine, problem, positions, moved = batch.engine, scene.problem, batch.positions, batch.moved
    finite = np.isfinite(q_end).all(axis=1) & np.isfinite(v_end).all(axis=1)
    q_end = np.where(finite[:, None], q_end, batch.qpos)
    v_end = np.where(finite[:, None], v_end, 0.0)
    rot_end = _quat_to_mat(q_end[:, batch.quat_index])  # [B, n, 3, 3]
    settled = q_end[:, batch.pos_index] + np.einsum("bnij,nj->bni", rot_end, batch.local_offset)

    centre, half = np.asarray(problem.table_center), np.asarray(problem.table_half_extents)
    outside = np.any(np.abs(settled[..., :2] - centre) > half, axis=-1)
    fell = outside | (settled[..., 2] < problem.table_height - config.fall_tol)  # [B, n]
    shift = np.linalg.norm(settled[..., :2] - positions[..., :2], axis=-1)
    pushed = shift > config.max_displacement
    interpenetrating = (depth > config.penetration_tol) | np.any(pushed & ~fell, axis=1)
    tilt = np.degrees(np.arccos(np.clip(rot_end[..., 2, 2], -1.0, 1.0)))  # [B, n]
    tipped = np.any((tilt > config.max_tilt_deg) & ~fell, axis=1)
    moving = ~_at_rest(v_end, engine.dof_adr, config)

    reachable = np.ones(len(positions), bool)
    if reach is not None:
        reachable = np.asarray(reach(ReachQuery(
            base_pos=engine.base_pos, base_rot=engine.base_rot, heights=engine.heights,
            yaw=np.asarray(problem.yaw, np.float64), current=batch.current,
            positions=positions, moved=moved)), bool)

    reason = np.full(len(positions), OK, np.int32)
    for code, flagged in (
        (UNREACHABLE, ~reachable),
        (STILL_MOVING, moving),
        (TIPPED_OVER, tipped),
        (FELL_OFF_TABLE, fell.any(axis=1)),
        (INTERPENETRATION, interpenetrating),
        (NAN, ~finite),
    ):  # lowest priority first, so the highest-priority reason wins
        reason = np.where(flagged, code, reason)
    return SettleResult(
        positions=jnp.asarray(np.where(finite[:, None, None], settled, positions), jnp.float32),
        valid=jnp.asarray(reason == OK),
        reason=jnp.asarray(reason),
        moved=jnp.asarray(moved),
        steps=jnp.asarray(int(steps), jnp.int32),
        penetration=jnp.asarray(depth, jnp.float32),
    )


def settle_placements(
    scene,
    positions,
    config: SettleConfig = SettleConfig(),
    moved=None,
    current_positions=None,
    reach: Reachability | None = None,
    cull_box: CullBox | None = None,
) -> SettleResult:
    """Settles B candidate arrangements of `scene` and checks each one.

    Args:
      scene: an envs.world.scene.Scene (n objects, the Panda, the table).
      positions: f[B, n, 3] bottom-centre world positions (m) of all n objects per
        candidate; every object keeps its yaw (pure translations).
      config: step limits, thresholds and the backend ("mjx" or "c").
      moved: int[B] the object moved in each candidate (-1: none), used for reachability;
        inferred as the one object whose position differs from `current_positions`
        when None (a ValueError if several do).
      current_positions: f[n, 3] arrangement before the move (defaults to the problem's
        start); the moved object must be reachable there and at its placement.
      reach: the reachability verifier (envs.physics.reach), run when
        config.check_reachability; None: `config.reach()`, the Panda's top-down check.
      cull_box: ((x, y, z), (x, y, z)) corners of the box the held arm's culling keeps
        clear of (envs.physics.settle_model); None: `problem_cull_box()`, the largest
        table of generated problems.

    Returns:
      SettleResult with settled positions, validity and a reason per candidate.
    """
    return settle_scenes([scene], [positions], config, [moved], [current_positions], reach,
                         cull_box)[0]


def settle_scenes(scenes, positions, config: SettleConfig = SettleConfig(), moved=None,
                  current_positions=None, reach: Reachability | None = None,
                  cull_box: CullBox | None = None) -> list[SettleResult]:
    """Settles the candidates of S scenes in one world-runner call per object count.

    The scenes of one layout (object count) are one World (envs.physics.world), their
    candidates its rows (scene x candidate): one MJX program, or C MuJoCo row by row.
    Each candidate ends at its own rest, so its result does not depend on the batch.

    Args:
      scenes: S scenes.
      positions: S arrays f[B_s, n_s, 3], as `settle_placements` takes them per scene.
      config: as for `settle_placements`.
      moved, current_positions: None, or S entries each, as for `settle_placements`.
      reach, cull_box: as for `settle_placements`.
    Returns:
      S SettleResults, in order.
    Raises:
      ValueError: argument lengths differ, or a candidate is malformed.
    """
    scenes = list(scenes)
    count = len(scenes)
    moved = [None] * count if moved is None else list(moved)
    current = [None] * count if current_positions is None else list(current_positions)
    if not count or len(positions) != count or len(moved) != count or len(current) != count:
        raise ValueError(f"settle_scenes needs S >= 1 scenes and S entries of positions, moved "
                         f"and current_positions; got {count}, {len(positions)}, {len(moved)}, "
                         f"{len(current)}")
    cull_box = problem_cull_box() if cull_box is None else cull_box
    reach = (config.reach() if reach is None else reach) if config.check_reachability else None
    batches = [_prepare(s, p, config, m, c, cull_box)
               for s, p, m, c in zip(scenes, positions, moved, current)]
    backend = resolve_physics(config.backend, "settle")
    results: list = [None] * count
    for n in sorted({_layout(s) for s in scenes}):
        group = [k for k in range(count) if _layout(scenes[k]) == n]
        outs = _simulate([batches[k] for k in group], config, backend)
        for k, out in zip(group, outs):
            results[k] = _classify(scenes[k], batches[k], *out, config, reach)
    return results


def _layout(scene) -> tuple[int, int, int]:
    """(objects, geoms, meshes) of a scene: scenes of one layout share a World (objects of
    several convex parts give scenes of one object count different layouts)."""
    return scene.num_objects, scene.mj_model.ngeom, scene.mj_model.nmesh


def _simulate(batches, config: SettleConfig, backend: str) -> list[tuple]:
    """Runs the candidates of scenes of one layout as one World's rows; per scene,
    (qpos f64[B,nq], qvel f64[B,nv], start depth f64[B], steps)."""
    engines = [b.engine for b in batches]
    world = world_of(engines, backend, cached=True, max_geom_pairs=config.max_geom_pairs,
                     merge_mesh_pairs=config.merge_mesh_pairs)
    rows = world_lib.make_rows(
        scene=np.concatenate([np.full(len(b.qpos), s) for s, b in enumerate(batches)]),
        qpos=np.concatenate([b.qpos for b in batches]),
        ctrl=np.concatenate([np.repeat(b.engine.ctrl[None], len(b.qpos), 0) for b in batches]),
        depth_a=np.concatenate([np.repeat(b.engine.obj_geom_mask[None], len(b.qpos), 0)
                                for b in batches]),
        fallen_z=np.concatenate([_fallen_z(b, config) for b in batches]))
    out = world_lib.run(world, rows, config.run_spec(), backend, threads=config.threads)
    splits = np.cumsum([len(b.qpos) for b in batches])[:-1]
    parts = zip(*(np.split(x, splits) for x in (out.qpos, out.qvel, out.start_depth,
                                                   out.steps)))
    return [(q, v, d, int(steps.max())) for q, v, d, steps in parts]
