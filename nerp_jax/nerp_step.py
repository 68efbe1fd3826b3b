"""NeRP's imagined step (Algorithm 1, lines 15-28) and the traced planning core.

One step of one rollout: encode the aligned scene graph (f_Theta), sample an object from
the selector scores (h_Phi), draw B - S translations from pi_Omega with dropout on and S
moves to free-space storage spots (`storage`; S = 0 is the paper), reject the candidates
u_xi says collide with any other object (and, with the hand check, those where the open
fingers would not fit: `hand_check`), and choose the survivor r_Psi values most. The exact
move to the object's target goes through the same checks (`StepOutcome.goal_free`), so
the goal snap (`search`) takes it only where it is free.
`plan_core` runs `search.rollout_search` over that step.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from nerp_jax.collision_check import collides_with_others
from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.hand_check import grasp_frames, hand_fits, hand_pickable, pick_clear
from nerp_jax.models import NeRPCore
from nerp_jax.search import (PlanProblem, PlanResult, SceneState, StepOutcome, goal_delta,
                             prepare, rollout_search, rollout_search_batch,
                             uniform_object_logits)
from nerp_jax.storage import storage_deltas
from nerp_jax.types import Observation


def nerp_step(config, params, problem: PlanProblem, state: SceneState,
              key: jax.Array) -> StepOutcome:
    """One imagined NeRP step (Algorithm 1, lines 15-28) for one rollout."""
    core = NeRPCore(config.model)
    k_select, k_dropout, k_pick = jax.random.split(key, 3)
    fingers = config.hand_check == "fingers"
    if fingers:  # only objects the open fingers can reach, while any can
        frames = grasp_frames(config, state.points)
        clear = pick_clear(config, frames, state.points, problem.mask)
        reachable = problem.pickable & hand_pickable(frames, clear)
        problem = problem.replace(
            pickable=jnp.where(reachable.any(), reachable, problem.pickable))
    graph = scene_graph_from_nodes(
        jnp.concatenate([state.centroids, problem.target_centroids], axis=-1), problem.mask)
    z = core.apply(params["core"], graph, method=NeRPCore.encode).nodes["embedding"]
    if config.use_selector:
        weights = jax.nn.log_sigmoid(core.apply(params["core"], z, method=NeRPCore.select_logits))
    else:
        weights = uniform_object_logits(state, problem, config.goal_tolerance)
    obj = jax.random.categorical(k_select, jnp.where(problem.pickable, weights, -jnp.inf))
    num_proposed = config.num_candidates - config.num_storage
    z_obj = jnp.broadcast_to(z[obj], (num_proposed, z.shape[-1]))
    if config.use_dropout:
        deltas = core.apply(params["core"], z_obj, False, method=NeRPCore.propose,
                            rngs={"dropout": k_dropout})
    else:
        deltas = core.apply(params["core"], z_obj, True, method=NeRPCore.propose)
    if config.planar_deltas:
        deltas = deltas.at[:, 2].set(0.0)
    if config.num_storage:  # its own stream: with S = 0 the paper's draws are unchanged
        store = storage_deltas(config, problem, state, obj, jax.random.fold_in(key, 3))
        deltas = jnp.concatenate([deltas, store], axis=0)
    z_obj = jnp.broadcast_to(z[obj], (config.num_candidates, z.shape[-1]))
    if config.use_goal_net:
        value = core.apply(params["core"], z_obj, deltas, method=NeRPCore.goal_logits)
    else:
        value = jax.random.gumbel(k_pick, (config.num_candidates,))
    # the exact goal move is checked with the candidates: the goal snap may take it
    checked = jnp.concatenate([deltas, goal_delta(config, problem, state, obj)[None]])
    fits = True
    if fingers:
        fits = hand_fits(config, frames, clear, obj, checked, state.points, problem.mask)
    priority = jnp.concatenate([value, jnp.full((1,), jnp.inf)])  # the goal move first
    free = fits & ~collides_with_others(config, params["collision"], problem, state, obj,
                                        checked, priority=jnp.where(fits, priority, -jnp.inf))
    free, goal_free = free[:-1], free[-1]
    choice = jnp.argmax(jnp.where(free, value, -jnp.inf))
    return StepOutcome(object=obj.astype(jnp.int32), deltas=deltas, free=free,
                       choice=choice.astype(jnp.int32), goal_free=goal_free)


def plan_core(params, current: Observation, target: Observation, key: jax.Array,
              horizon: jax.Array, avoid: jax.Array, config, workspace=None) -> PlanResult:
    """NeRP's plan for one problem, traceable (no input checks: see `planner.plan`);
    workspace: None or f32[4] (m)."""
    problem, state0, perm = prepare(current, target, config, avoid, workspace)
    step = functools.partial(nerp_step, config, params)
    return rollout_search(step, config, problem, state0, key, horizon, perm)


def plan_core_batch(params, current: Observation, target: Observation, keys: jax.Array,
                    horizons: jax.Array, avoid: jax.Array, config, workspace=None
                    ) -> PlanResult:
    """`plan_core` for M problems (leading axis M, workspace None or f32[M,4]) in
    lockstep; row m equals `plan_core` on problem m with keys[m] (see
    `search.rollout_search_batch`)."""
    prep = functools.partial(prepare, config=config)
    problems, states0, perms = jax.vmap(prep)(current, target, avoid=avoid,
                                             workspace=workspace)
    step = functools.partial(nerp_step, config, params)
    return rollout_search_batch(step, config, problems, states0, keys, horizons, perms)
