"""NeRP planning (Algorithm 1 of the paper) as one jitted, batched function.

`plan` imagines `n_rollouts` stochastic rollouts of the scene to the horizon h. At each
imagined step of each rollout it encodes the aligned scene graph (f_Theta), samples an
object from the selector scores (h_Phi), draws B translations from pi_Omega with dropout
on, moves the object's cloud by each, rejects candidates that u_xi says collide with any
other object, scores the survivors with r_Psi, applies the best one to the graph vertex
and the cloud, and records the error e = sum_k ||V_now_k - V_target_k||. It returns the
first action of the rollout with the least error.

Shapes are static: the horizon is a `lax.scan` over the largest horizon the N slots allow
(2N or N+1) and steps beyond the problem's own horizon are masked (and skipped by a
`lax.cond` when no rollout is active); the rollouts are vmapped inside each scan step,
candidates and object pairs inside that.

Decisions where the paper is silent:
- `goal_snap_radius` (off by default): when the chosen first move lands within that
  distance of the object's target centroid, the returned delta is exactly the move to the
  target centroid (the placements are then ranked around it). It turns "close to the
  goal" proposals into goal placements precise enough for a 5 mm success test.
- Alignment happens inside `plan` (`align_objects=True`): the target is permuted so that
  its slot k is current slot k, and `PlanResult.object` indexes the caller's *current*
  observation. Pass `align_objects=False` for inputs that are aligned already.
- A rollout's error is the least error over its active steps (ties: the one reached
  first); a rollout whose first step has no collision-free candidate is never chosen.
- An imagined step with no collision-free candidate leaves the scene unchanged; once every
  object is within `goal_tolerance` of its target the rollout stops moving.
- Deltas are planar by default (z set to 0): objects rest on the table and keep their yaw.
- Placements X_B are the centroids of the moved cloud for the collision-free candidates
  of the chosen first step within `placement_radius` of p_best, sorted by cost (slot 0 is
  p_best with cost 0), padded to K with `placement_mask` False and cost inf.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Callable

import flax
import jax
import jax.numpy as jnp
from flax import struct

from nerp_jax import validate
from nerp_jax.alignment import align
from nerp_jax.graph import node_features
from nerp_jax.models import CollisionNet, ModelConfig, NeRPCore
from nerp_jax.types import Observation

HORIZON_MODES = ("2K", "K+1")
COLLISION_DTYPES = ("float32", "bfloat16")
COLLISION_PRECISIONS = ("default", "tensorfloat32", "float32")


@dataclass(frozen=True)
class PlanConfig:
    """Static planner settings (hashable: a jit static argument)."""

    model: ModelConfig = field(default_factory=ModelConfig)  # sizes the params were built with
    n_rollouts: int = 10  # stochastic rollouts imagined per plan call
    num_candidates: int = 64  # B, delta proposals per imagined step
    horizon_mode: str = "2K"  # horizon rule: "2K" (simulation) or "K+1" (real robot)
    collision_threshold: float = 0.5  # epsilon: sigmoid(u_xi) > epsilon means collision
    goal_tolerance: float = 0.01  # m, centroid distance at which an object is at its goal
    placement_radius: float = 0.05  # m, ball around p_best holding the returned placements
    num_placements: int | None = None  # K, placements returned (None: B)
    max_objects: int = 12  # largest number of object slots N accepted
    align_objects: bool = True  # match target objects to current ones inside plan
    planar_deltas: bool = True  # zero the z of every delta (objects rest on the table)
    use_dropout: bool = True  # ablation switch: stochastic pi_Omega at plan time
    use_selector: bool = True  # ablation switch: h_Phi (off: uniform over objects not at goal)
    use_goal_net: bool = True  # ablation switch: r_Psi (off: random collision-free candidate)
    pair_budget: int | None = None  # u_xi pairs per rollout step after sphere culling, best-valued candidates first (None: all)
    sphere_margin: float = 0.02  # m, slack added to bounding spheres before culling a pair
    collision_chunk: int | None = None  # pairs per u_xi batch, bounds memory (None: all at once)
    collision_dtype: str = "float32"  # u_xi layers' compute dtype: "float32" or "bfloat16" (geometry stays float32)
    collision_precision: str = "default"  # u_xi matmul precision: default/tensorfloat32/float32
    collision_points: int | None = None  # u_xi points per object at plan time (None: model's)
    goal_snap_radius: float = 0.0  # m; a best placement this close to the target centroid becomes it (0: off)

    def __post_init__(self):
        positive = ("n_rollouts", "num_candidates", "max_objects")
        for name in positive:
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"PlanConfig.{name} must be a positive integer")
        for name in ("num_placements", "pair_budget", "collision_chunk"):
            value = getattr(self, name)
            if value is not None and (int(value) != value or value < 1):
                raise ValueError(f"PlanConfig.{name} must be None or a positive integer")
        if self.horizon_mode not in HORIZON_MODES:
            raise ValueError(f"PlanConfig.horizon_mode must be one of {HORIZON_MODES}")
        if not 0.0 < self.collision_threshold < 1.0:
            raise ValueError("PlanConfig.collision_threshold must lie in (0, 1)")
        for name in ("goal_tolerance", "placement_radius", "sphere_margin"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"PlanConfig.{name} must be >= 0")
        if self.collision_dtype not in COLLISION_DTYPES:
            raise ValueError(f"PlanConfig.collision_dtype must be one of {COLLISION_DTYPES}")
        if self.collision_precision not in COLLISION_PRECISIONS:
            raise ValueError(
                f"PlanConfig.collision_precision must be one of {COLLISION_PRECISIONS}"
            )
        if not isinstance(self.model, ModelConfig):
            raise ValueError("PlanConfig.model must be a ModelConfig")
        if not self.goal_snap_radius >= 0.0:
            raise ValueError("PlanConfig.goal_snap_radius must be >= 0")
        if self.collision_points is not None and self.collision_points < 1:
            raise ValueError("PlanConfig.collision_points must be None or >= 1")

    @classmethod
    def paper(cls, **overrides) -> "PlanConfig":
        """The paper's setting (10 rollouts x 64 candidates); sized for a GPU."""
        return cls(**{"n_rollouts": 10, "num_candidates": 64, **overrides})

    @classmethod
    def gpu(cls, **overrides) -> "PlanConfig":
        """The paper's 10 rollouts x 64 candidates with the collision net trimmed: at most
        64 sphere-culled u_xi pairs per rollout step, bfloat16 layers, 64 points per
        object. On an H100 at 8 objects: 76 ms per plan (dense float32: 602 ms), the same
        decision as dense float32 for 6 of 6 keys (untrained params; measured when only
        u_xi's parameters and points were rounded to bfloat16). The bfloat16 layers agree
        with float32 on 99.7 % of the validation pairs (shipped u_xi)."""
        base = {"n_rollouts": 10, "num_candidates": 64, "pair_budget": 64,
                "collision_dtype": "bfloat16", "collision_points": 64}
        return cls(**{**base, **overrides})

    @classmethod
    def cpu(cls, **overrides) -> "PlanConfig":
        """A CPU-sized setting: fewer rollouts and candidates, culled collision pairs, and
        64 u_xi points per object (8 objects plan in about 1.5 s on 2 CPU cores)."""
        base = {"n_rollouts": 4, "num_candidates": 16, "pair_budget": 16, "collision_points": 64}
        return cls(**{**base, **overrides})


def scan_length(horizon_mode: str, num_slots: int) -> int:
    """Static number of imagined steps: the horizon of a full scene of `num_slots` objects."""
    return 2 * num_slots if horizon_mode == "2K" else num_slots + 1


@struct.dataclass
class PlanResult:
    """One planned action. Batched results carry a leading problem axis on every field."""

    object: jax.Array  # int32[]: slot of `current` to move; -1 when done
    delta: jax.Array  # f32[3]: translation to apply to it (m); zeros if done/no candidate
    placement_points: jax.Array  # f32[K,3]: candidate placements (moved centroids, m)
    placement_mask: jax.Array  # bool[K]: which placement slots are real
    cost_map: jax.Array  # f32[K]: distance of each placement to p_best (m); inf on padding
    predicted_error: jax.Array  # f32[]: least imagined error of the chosen rollout (m)
    no_free_candidate: jax.Array  # bool[]: no rollout found a collision-free first move
    done: jax.Array  # bool[]: every object already within goal_tolerance of its target
    target_order: jax.Array  # int32[N]: perm with target.permute(perm) aligned to current
    rollout_errors: jax.Array  # f32[R]: score of each rollout (inf: invalid first step)


@struct.dataclass
class PlanProblem:
    """Constant arrays of one aligned problem (jit side)."""

    target_points: jax.Array  # f32[N,P,3] target clouds, aligned to current
    target_centroids: jax.Array  # f32[N,3]
    mask: jax.Array  # bool[N] valid objects
    radius: jax.Array  # f32[N] bounding-sphere radius of each object about its centroid
    pickable: jax.Array  # bool[N] objects the imagined step may select (see `prepare`)


@struct.dataclass
class SceneState:
    """One imagined scene: the clouds and graph-vertex positions of the N slots."""

    points: jax.Array  # f32[N,P,3]
    centroids: jax.Array  # f32[N,3]

    def move(self, obj: jax.Array, delta: jax.Array) -> "SceneState":
        """Translates object `obj` (int32[]) by `delta` (f32[3], m)."""
        shift = jnp.where((jnp.arange(self.centroids.shape[0]) == obj)[:, None], delta, 0.0)
        return SceneState(points=self.points + shift[:, None, :], centroids=self.centroids + shift)


@struct.dataclass
class StepOutcome:
    """What one imagined step decided."""

    object: jax.Array  # int32[] moved object
    deltas: jax.Array  # f32[B,3] candidate translations
    free: jax.Array  # bool[B] collision-free candidates
    choice: jax.Array  # int32[] index of the chosen candidate (meaningful if any free)


StepFn = Callable[[PlanProblem, SceneState, jax.Array], StepOutcome]


def prepare(current: Observation, target: Observation, config, avoid=None) -> tuple:
    """Aligns and packs one problem: returns (PlanProblem, SceneState, perm int32[N]).

    avoid: bool[N] (slots of current) objects the first action must not move, e.g. ones
    the robot just failed to pick; `pickable` excludes them unless that leaves no valid
    object. `rollout_search` applies it to the first imagined step only.
    """
    num_slots = current.num_slots
    if config.align_objects:
        perm = align(current, target).astype(jnp.int32)
        target = target.permute(perm)
    else:
        perm = jnp.arange(num_slots, dtype=jnp.int32)
    nodes = node_features(current, target)
    mask = current.mask & target.mask
    centroids = nodes[:, :3]
    spread = jnp.linalg.norm(current.points - centroids[:, None, :], axis=-1).max(-1)
    allowed = mask if avoid is None else mask & ~avoid
    problem = PlanProblem(
        target_points=jnp.where(mask[:, None, None], target.points, 0.0),
        target_centroids=nodes[:, 3:],
        mask=mask,
        radius=jnp.where(mask, spread, 0.0),
        pickable=jnp.where(allowed.any(), allowed, mask),
    )
    return problem, SceneState(points=current.points, centroids=centroids), perm


def goal_distances(state: SceneState, problem: PlanProblem) -> jax.Array:
    """f32[N] ||V_now_k - V_target_k|| (m); 0 for padding."""
    dist = jnp.linalg.norm(state.centroids - problem.target_centroids, axis=-1)
    return jnp.where(problem.mask, dist, 0.0)


def scene_error(state: SceneState, problem: PlanProblem) -> jax.Array:
    """f32[] e = sum_k ||V_now_k - V_target_k|| over valid objects (m)."""
    return goal_distances(state, problem).sum()


def away_from_goal(state: SceneState, problem: PlanProblem, tolerance: float) -> jax.Array:
    """bool[N] valid objects farther than `tolerance` (m) from their targets."""
    return problem.mask & (goal_distances(state, problem) > tolerance)


def uniform_object_logits(state: SceneState, problem: PlanProblem, tolerance: float):
    """f32[N] log-weights uniform over the pickable objects away from goal (all pickable
    ones if none is)."""
    away = away_from_goal(state, problem, tolerance) & problem.pickable
    pick = jnp.where(away.any(), away, problem.pickable)
    return jnp.where(pick, 0.0, -jnp.inf)


def other_slots(obj: jax.Array, num_slots: int) -> jax.Array:
    """int32[N-1] every slot index except `obj`, in increasing order."""
    idx = jnp.arange(num_slots - 1, dtype=jnp.int32)
    return idx + (idx >= obj)


def collision_logits(config, params, points_a: jax.Array, points_b: jax.Array) -> jax.Array:
    """u_xi logits f32[Q] for Q cloud pairs points_a, points_b f32[Q,P,3]."""
    model = config.model
    if config.collision_points is not None:
        model = dataclasses.replace(model, collision_points=config.collision_points)
    dtype = jnp.bfloat16 if config.collision_dtype == "bfloat16" else jnp.float32
    net = CollisionNet(model, dtype=dtype)  # bfloat16: the layers, not the geometry

    def one(a, b):
        return net.apply(params, a, b)

    precision = (
        contextlib.nullcontext()
        if config.collision_precision == "default"
        else jax.default_matmul_precision(config.collision_precision)
    )
    with precision:
        if config.collision_chunk is not None and config.collision_chunk < points_a.shape[0]:
            return jax.lax.map(lambda ab: one(*ab), (points_a, points_b),
                               batch_size=config.collision_chunk)
        return jax.vmap(one)(points_a, points_b)


def candidate_collisions(
    config, collision_params, moving_points, moving_centroid, moving_radius, deltas,
    obstacle_points, obstacle_centroids, obstacle_radius, obstacle_valid, priority=None,
) -> tuple[jax.Array, jax.Array]:
    """Which of B translated copies of one cloud collide with which of M obstacles.

    Args:
      moving_points f32[P,3], moving_centroid f32[3], moving_radius f32[] (m): the cloud.
      deltas f32[B,3]: candidate translations (m).
      obstacle_points f32[M,P,3], obstacle_centroids f32[M,3], obstacle_radius f32[M],
      obstacle_valid bool[M]: the other objects (invalid ones never collide).
      priority f32[B] or None: with a pair budget, the near pairs of higher-priority
        candidates go through u_xi first (the planner passes r_Psi's value, so the
        candidates it would choose are the ones checked); None: closest pairs first.

    Returns:
      (collides bool[B,M], prob f32[B,M]): u_xi says sigmoid > epsilon. With
      `config.pair_budget`, pairs whose bounding spheres (plus sphere_margin) are apart are
      free without the network (prob 0), `pair_budget` near pairs go through u_xi (in
      `priority` order, else closest first), and near pairs beyond the budget count as
      colliding (prob 1, conservative).
    """
    num_cand, num_obs = deltas.shape[0], obstacle_points.shape[0]
    if num_obs == 0:
        return jnp.zeros((num_cand, 0), bool), jnp.zeros((num_cand, 0), jnp.float32)
    moved = moving_points[None] + deltas[:, None, :]  # [B,P,3]
    eps = config.collision_threshold
    valid = jnp.broadcast_to(obstacle_valid[None, :], (num_cand, num_obs))
    if config.pair_budget is None:
        pa = jnp.repeat(moved, num_obs, axis=0)
        pb = jnp.tile(obstacle_points, (num_cand, 1, 1))
        prob = jax.nn.sigmoid(collision_logits(config, collision_params, pa, pb))
        prob = jnp.where(valid, prob.reshape(num_cand, num_obs), 0.0)
        return prob > eps, prob
    centre = moving_centroid[None, :] + deltas  # [B,3]
    gap = (jnp.linalg.norm(centre[:, None, :] - obstacle_centroids[None], axis=-1)
           - moving_radius - obstacle_radius[None] - config.sphere_margin)  # [B,M]
    near = (valid & (gap < 0.0)).reshape(-1)
    budget = min(config.pair_budget, num_cand * num_obs)
    if priority is None:
        order = -gap
    else:  # whole candidates in priority order: the rank of each pair's candidate
        cand_rank = jnp.argsort(jnp.argsort(-priority)).astype(jnp.float32)
        order = jnp.broadcast_to(-cand_rank[:, None], (num_cand, num_obs))
    rank, idx = jax.lax.top_k(jnp.where(near, order.reshape(-1), -jnp.inf), budget)
    checked = jnp.isfinite(rank)  # [budget] really near pairs among the chosen
    logits = collision_logits(config, collision_params, moved[idx // num_obs],
                              obstacle_points[idx % num_obs])
    prob_checked = jnp.where(checked, jax.nn.sigmoid(logits), 0.0)
    was_checked = jnp.zeros(near.shape, bool).at[idx].max(checked)
    prob = jnp.where(near & ~was_checked, 1.0, 0.0).at[idx].max(prob_checked)
    prob = prob.reshape(num_cand, num_obs)
    return prob > eps, prob


def collides_with_others(config, collision_params, problem, state, obj, deltas,
                         priority=None) -> jax.Array:
    """bool[B]: candidate translations `deltas` f32[B,3] of object `obj` hitting any other
    (`priority` f32[B]: see `candidate_collisions`)."""
    others = other_slots(obj, state.centroids.shape[0])
    hit, _ = candidate_collisions(
        config, collision_params, state.points[obj], state.centroids[obj], problem.radius[obj],
        deltas, state.points[others], state.centroids[others], problem.radius[others],
        problem.mask[others], priority,
    )
    return hit.any(-1)


def _no_outcome(num_rollouts: int, num_cand: int) -> StepOutcome:
    return StepOutcome(
        object=jnp.zeros((num_rollouts,), jnp.int32),
        deltas=jnp.zeros((num_rollouts, num_cand, 3), jnp.float32),
        free=jnp.zeros((num_rollouts, num_cand), bool),
        choice=jnp.zeros((num_rollouts,), jnp.int32),
    )


def rollout_search(step_fn: StepFn, config, problem: PlanProblem, state0: SceneState,
                   key: jax.Array, horizon: jax.Array, perm: jax.Array) -> PlanResult:
    """Runs n_rollouts imagined rollouts of `step_fn` and returns the best first action.

    `horizon` int32[] is the number of imagined steps (0: the config's rule).
    """
    num_slots, num_rollouts = problem.mask.shape[0], config.n_rollouts
    num_cand = config.num_candidates
    steps = scan_length(config.horizon_mode, num_slots)
    count = problem.mask.sum().astype(jnp.int32)
    rule = 2 * count if config.horizon_mode == "2K" else count + 1
    horizon = jnp.where(horizon > 0, horizon, rule)
    tol = config.goal_tolerance
    keys = jax.random.split(key, num_rollouts)
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_rollouts,) + x.shape),
                                    state0)

    def body(states, t):
        finished = ~jax.vmap(lambda s: away_from_goal(s, problem, tol).any())(states)
        active = (t < horizon) & ~finished
        # `problem.pickable` restricts the first step only; later steps may pick any object.
        step_problem = problem.replace(pickable=jnp.where(t == 0, problem.pickable, problem.mask))
        run = lambda s: jax.vmap(  # noqa: E731
            lambda si, ki: step_fn(step_problem, si, jax.random.fold_in(ki, t)))(s, keys)
        outs = jax.lax.cond(active.any(), run, lambda s: _no_outcome(num_rollouts, num_cand),
                            states)
        moves = active & outs.free.any(-1)
        chosen = jnp.take_along_axis(outs.deltas, outs.choice[:, None, None], axis=1)[:, 0]
        new = jax.vmap(SceneState.move)(states, outs.object,
                                        jnp.where(moves[:, None], chosen, 0.0))
        errors = jax.vmap(scene_error, in_axes=(0, None))(new, problem)
        return new, (outs, errors, active)

    _, (outs, errors, active) = jax.lax.scan(body, states, jnp.arange(steps))
    first = jax.tree_util.tree_map(lambda x: x[0], outs)  # [R, ...] step 0 of every rollout
    step_errors = jnp.where(active, errors, jnp.inf).T  # [R, T]
    first_free = first.free.any(-1)
    score = jnp.where(first_free, step_errors.min(-1), jnp.inf)
    first_best = jnp.argmin(step_errors, axis=-1)
    best = jnp.argmin(jnp.where(score == score.min(), first_best, steps + 1))

    error0 = scene_error(state0, problem)
    done = ~away_from_goal(state0, problem, tol).any()
    no_free = ~first_free.any() & ~done
    obj = first.object[best]
    deltas = first.deltas[best]
    free = first.free[best] & ~no_free & ~done
    delta = jnp.where(free.any(), deltas[first.choice[best]], 0.0)
    if config.goal_snap_radius > 0.0:
        to_goal = problem.target_centroids[obj] - state0.centroids[obj]
        if config.planar_deltas:
            to_goal = to_goal.at[2].set(0.0)
        near = jnp.linalg.norm(delta - to_goal) <= config.goal_snap_radius
        delta = jnp.where(free.any() & near, to_goal, delta)
    centres = state0.centroids[obj] + deltas
    dist = jnp.linalg.norm(centres - (state0.centroids[obj] + delta), axis=-1)
    in_ball = free & (dist <= config.placement_radius)
    cost = jnp.where(in_ball, dist, jnp.inf)
    order = jnp.argsort(cost)[: config.num_placements or num_cand]
    keep = in_ball[order]
    return PlanResult(
        object=jnp.where(done, -1, obj).astype(jnp.int32),
        delta=delta,
        placement_points=jnp.where(keep[:, None], centres[order], 0.0),
        placement_mask=keep,
        cost_map=cost[order],
        predicted_error=jnp.where(done | no_free, error0, score[best]),
        no_free_candidate=no_free,
        done=done,
        target_order=perm,
        rollout_errors=score,
    )


def _nerp_step(config: PlanConfig, params, problem: PlanProblem, state: SceneState,
               key: jax.Array) -> StepOutcome:
    """One imagined NeRP step (Algorithm 1, lines 15-28) for one rollout."""
    core = NeRPCore(config.model)
    k_select, k_dropout, k_pick = jax.random.split(key, 3)
    nodes = jnp.concatenate([state.centroids, problem.target_centroids], axis=-1)
    z = core.apply(params["core"], nodes, problem.mask, method=NeRPCore.encode)
    if config.use_selector:
        weights = jax.nn.log_sigmoid(core.apply(params["core"], z, method=NeRPCore.select_logits))
    else:
        weights = uniform_object_logits(state, problem, config.goal_tolerance)
    obj = jax.random.categorical(k_select, jnp.where(problem.pickable, weights, -jnp.inf))
    z_obj = jnp.broadcast_to(z[obj], (config.num_candidates, z.shape[-1]))
    if config.use_dropout:
        deltas = core.apply(params["core"], z_obj, False, method=NeRPCore.propose,
                            rngs={"dropout": k_dropout})
    else:
        deltas = core.apply(params["core"], z_obj, True, method=NeRPCore.propose)
    if config.planar_deltas:
        deltas = deltas.at[:, 2].set(0.0)
    if config.use_goal_net:
        value = core.apply(params["core"], z_obj, deltas, method=NeRPCore.goal_logits)
    else:
        value = jax.random.gumbel(k_pick, (config.num_candidates,))
    free = ~collides_with_others(config, params["collision"], problem, state, obj, deltas,
                                 priority=value)
    choice = jnp.argmax(jnp.where(free, value, -jnp.inf))
    return StepOutcome(object=obj.astype(jnp.int32), deltas=deltas, free=free,
                       choice=choice.astype(jnp.int32))


def plan_core(params, current: Observation, target: Observation, key: jax.Array,
              horizon: jax.Array, avoid: jax.Array, config: PlanConfig) -> PlanResult:
    """The jit side of `plan` for one validated problem (no host checks)."""
    problem, state0, perm = prepare(current, target, config, avoid)
    step = functools.partial(_nerp_step, config, params)
    return rollout_search(step, config, problem, state0, key, horizon, perm)


_plan_jit = jax.jit(plan_core, static_argnames=("config",))


@functools.partial(jax.jit, static_argnames=("config",))
def _plan_batch_jit(params, current, target, keys, horizons, avoid, config):
    core = functools.partial(plan_core, config=config)
    return jax.vmap(core, in_axes=(None, 0, 0, 0, 0, 0))(params, current, target, keys,
                                                        horizons, avoid)


def call_checked(fn, *args, **kwargs):
    """Runs a jitted core, turning a params/config shape mismatch into a ValueError."""
    try:
        return fn(*args, **kwargs)
    except flax.errors.ScopeParamShapeError as err:
        raise ValueError(f"params do not match config.model: {err}") from err


def plan(params, current: Observation, target: Observation, key: jax.Array,
         config: PlanConfig = PlanConfig(), horizon: int | None = None, avoid=None
         ) -> PlanResult:
    """Plans the next pick-and-place action for one scene (NeRP, Algorithm 1).

    Args:
      params: {"core": ..., "collision": ...} from `models.init_params` or a checkpoint.
      current, target: Observations with N <= config.max_objects slots (points f32[N,P,3]
        in metres, world frame); target is aligned inside unless config.align_objects is off.
      key: PRNG key; the same key gives the same plan.
      config: static PlanConfig (each distinct config compiles once).
      horizon: remaining planning budget in steps (None: 2K or K+1 per config).
      avoid: None or bool[N], slots of `current` the returned action must not move (e.g.
        objects the robot just failed to pick); ignored if it covers every valid object.
        Later imagined steps may still move them.

    Returns:
      PlanResult; `object` indexes `current`. Raises ValueError on bad input.
    """
    if not isinstance(config, PlanConfig):
        raise ValueError(f"config must be a PlanConfig, got {type(config).__name__}")
    validate.check_params(params)
    current, target = validate.check_observation_pair(
        current, target, config.max_objects, aligned=not config.align_objects)
    key = validate.check_key(key)
    steps = scan_length(config.horizon_mode, current.num_slots)
    horizon = jnp.int32(validate.check_horizon(horizon, steps))
    avoid = jnp.asarray(validate.check_avoid(avoid, current.num_slots))
    return call_checked(_plan_jit, params, current, target, key, horizon, avoid, config=config)


def plan_batch(params, current: Observation, target: Observation, keys: jax.Array,
               config: PlanConfig = PlanConfig(), horizon=None, avoid=None) -> PlanResult:
    """`plan` for M problems at once (jax.vmap of the jitted core).

    Args:
      current, target: Observations with a leading problem axis (points f32[M,N,P,3]).
      keys: M PRNG keys (problem m uses keys[m], so results equal M `plan` calls).
      horizon: None, one int for all problems, or M ints.
      avoid: None or bool[M, N], per problem as `plan` takes it.

    Returns:
      PlanResult with a leading axis M on every field.
    """
    if not isinstance(config, PlanConfig):
        raise ValueError(f"config must be a PlanConfig, got {type(config).__name__}")
    validate.check_params(params)
    current, target = validate.check_observation_pair(
        current, target, config.max_objects, aligned=not config.align_objects, batched=True)
    num = current.points.shape[0]
    keys = validate.check_key(keys, batch_size=num)
    horizons = validate.check_horizons(horizon, num,
                                       scan_length(config.horizon_mode, current.num_slots))
    avoid = jnp.asarray(validate.check_avoid(avoid, current.num_slots, batch_size=num))
    return call_checked(_plan_batch_jit, params, current, target, keys,
                        jnp.asarray(horizons, jnp.int32), avoid, config=config)
