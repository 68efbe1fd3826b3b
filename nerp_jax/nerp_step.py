"""NeRP's imagined step (Algorithm 1, lines 15-28) and the traced planning core.

One step of one rollout: encode the aligned scene graph (f_Theta), sample an object from
the selector scores (h_Phi), draw B - S translations from pi_Omega with dropout on and S
moves to free-space storage spots (`storage`; S = 0 is the paper), reject the candidates
u_xi says collide with any other object (and, with the hand check, those where the open
fingers would not fit: `rules.hand_check`; moves that take the cloud out of the workspace; and
moves shorter than `rules.min_move`, which a robot spends a step on for nothing), and choose
the survivor r_Psi values most.

With `rules.goal_first` (not the paper), the step places an object whenever it can: it selects
(by h_Phi) among the pending objects whose goal the clouds leave free
(`storage.free_goals`) while there are any (else among the pending ones), and takes the
exact goal move whenever it passes u_xi and the hand check; a move that does not land
within the snap radius of the goal must park the object off the pending goals' clouds
(`storage.storage_deltas`' grid), while any candidate does. h_Phi's choice matters where
no goal is free (which blocker to park), r_Psi's where the goal move is not free. The exact
move to the object's target goes through the same checks (`StepOutcome.goal_free`), so
the goal snap (`search`) takes it only where it is free.

Packed tables spend the step budget on two kinds of wasted move, which three rules stop
(each at its off value in `PAPER_SETTINGS`):
- `rules.goal_keepout`: a candidate other than the exact goal move may not land within this
  distance of the object's target while another free candidate does not, so an object
  goes to its goal exactly when the goal is free and not near it while it is not
  (pi_Omega's near-goal proposal, which r_Psi values, would land it 5 mm-2 cm off and
  need another move);
- the storage grid's spots, like pi_Omega's proposals, park off the pending goals while
  any free candidate does (`rules.storage_off_goals`), and the grid ranks spots off
  the pending goals first. Both rules choose among the candidates u_xi and the hand check
  left free, so they never leave a step without a move that the checks allow;
- `rules.blocked_goal_cost`: every imagined scene's score adds this much (m) per pending goal
  another object's cloud covers (`blocked_goals_penalty`), so rollouts that park a blocker
  on a goal still to be filled lose to those that do not.
`plan_core_batch` runs `search.rollout_search_batch` over that step.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from nerp_jax.collision_check import collides_with_others
from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.hand_check import grasp_frames, hand_fits, hand_pickable, pick_clear
from nerp_jax.models import NeRPCore
from nerp_jax.search import (PlanProblem, SceneState, StepOutcome, away_from_goal, goal_delta,
                             prepare, rollout_search_batch, snap_to_goal,
                             uniform_object_logits)
from nerp_jax.storage import free_goals, storage_deltas
from nerp_jax.types import Observation, PlanResult
from nerp_jax.workspace import moves_inside


def nerp_step(config, params, problem: PlanProblem, state: SceneState,
              key: jax.Array) -> StepOutcome:
    """One imagined NeRP step (Algorithm 1, lines 15-28) for one rollout."""
    core = NeRPCore(config.model)
    k_select, k_dropout, k_pick = jax.random.split(key, 3)
    fingers = config.rules.hand_check
    if fingers:  # only objects the open fingers can reach, while any can
        frames = grasp_frames(config, state.points)
        clear = pick_clear(config, frames, state.points, problem.mask)
        reachable = problem.pickable & hand_pickable(frames, clear)
        problem = problem.replace(
            pickable=jnp.where(reachable.any(), reachable, problem.pickable))
    graph = scene_graph_from_nodes(
        jnp.concatenate([state.centroids, problem.target_centroids], axis=-1), problem.mask)
    z = core.apply(params["core"], graph, method=NeRPCore.encode).nodes["embedding"]
    if config.ablations.use_selector:
        weights = jax.nn.log_sigmoid(core.apply(params["core"], z, method=NeRPCore.select_logits))
    else:
        weights = uniform_object_logits(state, problem, config.rules.goal_tolerance)
    pickable = problem.pickable
    if config.rules.goal_first:  # pending objects whose goal the clouds leave free, else pending ones
        pending = pickable & away_from_goal(state, problem, config.rules.goal_tolerance)
        ready = pending & free_goals(config, problem, state)
        pickable = jnp.where(ready.any(), ready, jnp.where(pending.any(), pending, pickable))
    obj = jax.random.categorical(k_select, jnp.where(pickable, weights, -jnp.inf))
    num_proposed = config.sizes.num_candidates - config.num_storage
    z_obj = jnp.broadcast_to(z[obj], (num_proposed, z.shape[-1]))
    if config.ablations.use_dropout:
        deltas = core.apply(params["core"], z_obj, False, method=NeRPCore.propose,
                            rngs={"dropout": k_dropout})
    else:
        deltas = core.apply(params["core"], z_obj, True, method=NeRPCore.propose)
    deltas = deltas.at[:, 2].set(0.0)  # objects rest on the table: planar moves
    cleared = jnp.zeros(num_proposed + 1, bool)  # candidates known clear (and the goal move)
    on_goal = jnp.zeros(config.sizes.num_candidates + 1, bool)  # non-goal moves onto pending goals
    if config.num_storage:  # its own stream: with S = 0 the paper's draws are unchanged
        store, store_clear, candidate_on_goal = storage_deltas(
            config, problem, state, obj, jax.random.fold_in(key, 3), deltas)
        deltas = jnp.concatenate([deltas, store], axis=0)
        cleared = jnp.concatenate([cleared[:-1], store_clear, cleared[-1:]])
        if config.rules.storage_off_goals:  # grid spots too must park off pending goals
            candidate_on_goal = candidate_on_goal.at[num_proposed:].set(False)
        on_goal = on_goal.at[:-1].set(candidate_on_goal)
    z_obj = jnp.broadcast_to(z[obj], (config.sizes.num_candidates, z.shape[-1]))
    if config.ablations.use_goal_net:
        value = core.apply(params["core"], z_obj, deltas, method=NeRPCore.goal_logits)
    else:
        value = jax.random.gumbel(k_pick, (config.sizes.num_candidates,))
    # the exact goal move is checked with the candidates: the goal snap may take it
    checked = jnp.concatenate([deltas, goal_delta(config, problem, state, obj)[None]])
    fits = True
    if fingers:
        fits = hand_fits(config, frames, clear, obj, checked, state.points, problem.mask)
    priority = jnp.concatenate([value, jnp.full((1,), jnp.inf)])  # the goal move first
    long_enough = jnp.linalg.norm(checked[:, :2], axis=-1) >= config.rules.min_move
    on_table = True
    if config.rules.stay_in_workspace:
        on_table = moves_inside(problem.workspace, state.points[obj], checked)
    moves = fits & (long_enough & on_table).at[-1].set(True)  # the goal move: any, anywhere
    preferred = jnp.ones_like(moves)  # the packed-table rules: free candidates preferred
    if config.rules.goal_first:  # a move that does not reach the goal parks off the pending goals
        lands = jax.vmap(lambda d: snap_to_goal(config, problem, state, obj, d, True))(checked)
        parks = ~on_goal | (jnp.abs(lands - checked[-1]).max(-1) == 0.0)
        if not config.rules.storage_off_goals:  # before the packed-table rules: judged before u_xi
            moves = jnp.where((moves & parks)[:-1].any(), moves & parks, moves)
        else:
            preferred = preferred & parks
    if config.rules.goal_keepout > 0.0:  # to the goal exactly, or not near it at all
        preferred = preferred & (jnp.linalg.norm(checked[:, :2] - checked[-1, :2], axis=-1)
                                 > config.rules.goal_keepout)
    free = moves & ~collides_with_others(config, params["collision"], problem, state, obj,
                                         checked, priority=jnp.where(moves, priority, -jnp.inf),
                                         cleared=cleared)
    # the rules choose among the free candidates while any passes them, else any free one
    kept = free & preferred.at[-1].set(True)
    free = jnp.where(kept[:-1].any(), kept, free)
    free, goal_free = free[:-1], free[-1]
    choice = jnp.argmax(jnp.where(free, value, -jnp.inf))
    if config.rules.goal_first:  # a free exact goal move replaces the chosen candidate
        deltas = deltas.at[choice].set(jnp.where(goal_free, checked[-1], deltas[choice]))
        free = free.at[choice].set(free[choice] | goal_free)
    return StepOutcome(object=obj.astype(jnp.int32), deltas=deltas, free=free,
                       choice=choice.astype(jnp.int32), goal_free=goal_free)


def blocked_goals_penalty(config, state: SceneState, problem: PlanProblem) -> jax.Array:
    """f32[] `rules.blocked_goal_cost` (m) per pending object whose goal another object's cloud
    covers (`storage.free_goals`): the rollout score's price of a parked blocker."""
    pending = away_from_goal(state, problem, config.rules.goal_tolerance)
    blocked = pending & ~free_goals(config, problem, state)
    return config.rules.blocked_goal_cost * blocked.sum().astype(jnp.float32)


def plan_core_batch(params, current: Observation, target: Observation, keys: jax.Array,
                    horizons: jax.Array, avoid: jax.Array, config, workspace=None
                    ) -> PlanResult:
    """NeRP's plan for M problems (leading axis M, workspace None or f32[M,4]) in
    lockstep, traceable (no input checks: see `planner.plan_batch`); row m is problem m
    planned alone with keys[m] (see `search.rollout_search_batch`)."""
    prep = functools.partial(prepare, config=config)
    problems, states0, perms = jax.vmap(prep)(current, target, avoid=avoid,
                                             workspace=workspace)
    step = functools.partial(nerp_step, config, params)
    penalty = (functools.partial(blocked_goals_penalty, config)
               if config.rules.blocked_goal_cost > 0.0 else None)
    return rollout_search_batch(step, config, problems, states0, keys, horizons, perms,
                                penalty)
