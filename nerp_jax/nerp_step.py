"""NeRP's imagined step (Algorithm 1, lines 15-28) and the traced planning core.

One step of one rollout: encode the aligned scene graph (f_Theta), sample an object from
the selector scores (h_Phi), draw B - S translations from pi_Omega with dropout on and S
moves to free-space storage spots (`storage`; S = 0 is the paper), reject the candidates
u_xi says collide with any other object (and, with the hand check, those where the open
fingers would not fit: `rules.hand_check`; moves that take the cloud out of the
workspace; and moves shorter than `rules.min_move`, which a robot spends a step on for
nothing), and choose the survivor r_Psi values most. The hand check is a preference, at
each level: of the objects the selection would take, those the open fingers can reach
while any can (in a share `rules.hand_select_share` of the imagined steps, so the other
rollouts still try every object); of the moves u_xi leaves free, those the open hand
fits while any is. A
packed table of tall neighbours may leave the 19 cm hand box room nowhere; the step then
moves as u_xi allows rather than give up (giving up ends an episode; the executor still
judges the grasp it is asked for). With `rules.hand_fallback` off (an executor that pays
for a refused grasp), the check is a requirement: only objects the hand can take, while
any can, are selected, before the goal-first tiers, and only moves it fits are kept.

The step is a pipeline of named stages over one `Candidates` structure (the B proposals
and, as row B, the exact goal move): `select` (f_Theta, h_Phi), `propose` (pi_Omega and
the storage spots), `score` (r_Psi), `check` (the hand, the move rules, u_xi) and
`choose`. Scores come before the checks: under a pair budget u_xi checks the best-valued
candidates first.

With `rules.goal_first` (not the paper), the step places an object whenever it can: it
selects (by h_Phi) among the pending objects whose goal the clouds leave free
(`storage.free_goals`) while there are any (else, with `rules.park_blockers`, among the
pending ones that stand on another's pending goal, `storage.goal_blockers`, while any
does; else among the pending ones), and takes the
exact goal move whenever it passes u_xi and the hand check; a move that does not land
within the snap radius of the goal must park the object off the pending goals' clouds
(`storage.storage_deltas`' grid), while any candidate does. h_Phi's choice matters where
no goal is free (which blocker to park), r_Psi's where the goal move is not free. The exact
move to the object's target goes through the same checks (`StepOutcome.goal_free`), so
the goal snap (`search`) takes it only where it is free.

Packed tables spend the step budget on three kinds of wasted move, which six rules stop
(each at its off value in `PAPER_SETTINGS`):
- `rules.goal_keepout`: a candidate other than the exact goal move may not land within
  this distance of the object's target (a requirement, with no fallback), so an object
  goes to its goal exactly when the goal is free and not near it while it is not
  (pi_Omega's near-goal proposal, which r_Psi values, would land it 5 mm-2 cm off and
  need another move);
- the storage grid's spots, like pi_Omega's proposals, park off the pending goals while
  any free candidate does (`rules.storage_off_goals`), and the grid ranks spots off
  the pending goals first. This rule chooses among the candidates u_xi and the hand check
  left free, so it never leaves a step without a move that the checks allow;
- `rules.park_blockers`: where no pending goal is free, the step selects among the pending
  objects that stand on another's pending goal (`storage.goal_blockers`), first those
  alone on one, while any does: parking an object that blocks nothing frees no goal and
  costs it a second move, and one that shares the goal with another frees it not yet;
  with `rules.park_cycles`, only those on a cycle of "stands on the goal of" (a table with
  no free goal has one; a blocker off every cycle reaches its own goal once the cycles are
  broken, and parking it first costs it a second move), and of those the ones on the most
  cycles of 2-3 objects, so that few parks break every cycle, while any is;
- `rules.park_frees`: where no free candidate parks off the pending goals, the free ones
  that take the object off at least one pending goal it stands on (`storage.leaves_a_goal`),
  while any does: a park that frees none of them leaves the table as it was, and the same
  blocker is selected at the next step (on a packed table, 1-4 cm shuffles of one object
  spent whole budgets);
- `rules.goal_over_hand`: with the hand check's fallback, a u_xi-free exact goal move
  stays free where the open hand does not fit it; the hand's preference would trade it
  for a park it fits, and the object, back later, meets the same neighbours at its goal;
- `rules.blocked_goal_cost`: every imagined scene's score adds this much (m) per pending
  goal another object's cloud covers (`blocked_goals_penalty`), so rollouts that park a blocker
  on a goal still to be filled lose to those that do not.
`plan_core_batch` runs `search.rollout_search_batch` over that step.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from nerp_jax.collision_check import collides_with_others
from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.hand_check import (GraspFrames, grasp_frames, hand_fits, hand_pickable,
                                 pick_clear)
from nerp_jax.models import NeRPCore
from nerp_jax.search import (PlanProblem, SceneState, StepOutcome, away_from_goal, goal_delta,
                             prepare, rollout_search_batch, snap_to_goal,
                             uniform_object_logits)
from nerp_jax.storage import (free_goals, goal_blockers, goal_cover, leaves_a_goal,
                              storage_deltas)
from nerp_jax.types import Observation, PlanResult
from nerp_jax.workspace import moves_inside


HAND_PRIORITY = 1e4  # subtracted from the value of a move the open hand does not fit


@struct.dataclass
class Candidates:
    """The candidate moves of one imagined step: rows 0..B-1 the B proposals (pi_Omega's,
    then the S storage spots), row B the exact move to the object's target, which goes
    through the same checks (the goal snap and `rules.goal_first` may take it). `propose`
    fills the moves, `score` the values, `check` the verdicts."""

    deltas: jax.Array  # f32[B+1,3] planar moves of the selected object (row B: to its target)
    cleared: jax.Array  # bool[B+1] known clear of the other clouds (u_xi skips them)
    on_goal: jax.Array  # bool[B+1] a move (not the goal move) onto a pending goal
    value: jax.Array | None = None  # f32[B+1] r_Psi's value or Gumbel noise (row B: inf)
    allowed: jax.Array | None = None  # bool[B+1] passes the length and workspace checks
    preferred: jax.Array | None = None  # bool[B+1] passes the packed-table rules
    free: jax.Array | None = None  # bool[B+1] allowed, u_xi-free, hand-fit and preferred while any such is

    @property
    def is_goal(self) -> jax.Array:
        """bool[B+1]: the exact goal move's row."""
        rows = self.deltas.shape[0]
        return jnp.arange(rows) == rows - 1


class Picked(NamedTuple):
    """The object an imagined step moves, and what the later stages read of the scene."""

    problem: PlanProblem  # the problem the step plans
    embedding: jax.Array  # f32[N,H] f_Theta's object embeddings
    obj: jax.Array  # int32[] the selected object
    frames: GraspFrames | None  # every object's grasp axes (None: no hand check)
    clear: jax.Array | None  # bool[N,A] grasp axes clear at the pick (None: no hand check)
    covered: jax.Array | None  # bool[N] pending goals the object stands on (None: no goal_first)


def _while_any(narrow: jax.Array, wide: jax.Array, is_goal: jax.Array) -> jax.Array:
    """`narrow` (bool[B+1]) where some candidate other than the goal move passes it, else
    `wide`: a rule that never leaves a step without a move the checks allow."""
    return jnp.where((narrow & ~is_goal).any(), narrow, wide)


def _hand_narrowed(pickable: jax.Array, frames: GraspFrames, clear: jax.Array,
                   narrow: jax.Array | bool = True) -> jax.Array:
    """bool[N]: of `pickable`, the objects the open hand can reach (`hand_pickable`) where
    `narrow` holds and any of them can, else `pickable` unchanged."""
    reachable = pickable & hand_pickable(frames, clear)
    return jnp.where(reachable.any() & narrow, reachable, pickable)


def select(config, params, problem: PlanProblem, state: SceneState, key: jax.Array) -> Picked:
    """Stage 1: encode the aligned scene graph (f_Theta) and sample the object from h_Phi's
    scores (uniform without it) among the pickable objects: with `rules.goal_first` the
    pending ones whose goal is free (else, with `rules.park_blockers`, the pending ones
    standing on another's pending goal, else the pending ones), and of those, with the hand
    check, the ones the open hand can take (while any can; with its fallback, in a share
    `rules.hand_select_share` of the steps)."""
    core = NeRPCore(config.model)
    frames = clear = None
    strict = config.rules.hand_check and not config.rules.hand_fallback
    if config.rules.hand_check:
        frames = grasp_frames(config.hand, state.points)
        clear = pick_clear(config.hand, frames, state.points, problem.mask)
    if strict:  # only objects the open fingers can reach, while any can
        problem = problem.replace(pickable=_hand_narrowed(problem.pickable, frames, clear))
    graph = scene_graph_from_nodes(
        jnp.concatenate([state.centroids, problem.target_centroids], axis=-1), problem.mask)
    z = core.apply(params["core"], graph, method=NeRPCore.encode).nodes["embedding"]
    if config.ablations.use_selector:
        weights = jax.nn.log_sigmoid(core.apply(params["core"], z, method=NeRPCore.select_logits))
    else:
        weights = uniform_object_logits(state, problem, config.rules.goal_tolerance,
                                        config.rules.planar_goal)
    pickable, covered = problem.pickable, None
    if config.rules.goal_first:  # pending objects whose goal is free, else pending ones
        unfilled = problem.mask & away_from_goal(state, problem, config.rules.goal_tolerance,
                                                 config.rules.planar_goal)
        pending = pickable & unfilled
        cover = goal_cover(config, problem, state)
        ready = pending & free_goals(config, problem, state, cover)
        parkable = pending
        if config.rules.park_blockers:  # no goal free: park an object that frees one
            parkable = goal_blockers(config, problem, state, pending, cover)
            parkable = jnp.where(parkable.any(), parkable, pending)
        pickable = jnp.where(ready.any(), ready, jnp.where(parkable.any(), parkable, pickable))
    if config.rules.hand_check and not strict:  # of those, the ones the hand can reach, while
        # any can, in a share of the imagined steps (the others keep every object, so some
        # rollouts still find the moves u_xi allows where the hand's objects have none)
        pickable = _hand_narrowed(pickable, frames, clear, jax.random.bernoulli(
            jax.random.fold_in(key, 1), config.rules.hand_select_share))
    obj = jax.random.categorical(key, jnp.where(pickable, weights, -jnp.inf))
    if config.rules.goal_first:
        covered = cover[obj] & unfilled
    return Picked(problem, z, obj, frames, clear, covered)


def propose(config, params, picked: Picked, state: SceneState, key_dropout: jax.Array,
            key_storage: jax.Array) -> Candidates:
    """Stage 2: B - S planar moves from pi_Omega (dropout on unless ablated), S moves to
    storage spots (`storage.storage_deltas`), and the exact goal move."""
    core = NeRPCore(config.model)
    problem, z, obj = picked.problem, picked.embedding, picked.obj
    num_proposed = config.sizes.num_candidates - config.num_storage
    z_obj = jnp.broadcast_to(z[obj], (num_proposed, z.shape[-1]))
    if config.ablations.use_dropout:
        deltas = core.apply(params["core"], z_obj, False, method=NeRPCore.propose,
                            rngs={"dropout": key_dropout})
    else:
        deltas = core.apply(params["core"], z_obj, True, method=NeRPCore.propose)
    deltas = deltas.at[:, 2].set(0.0)  # objects rest on the table: planar moves
    cleared = jnp.zeros(num_proposed, bool)
    on_goal = jnp.zeros(num_proposed, bool)
    if config.num_storage:  # its own stream: with S = 0 the paper's draws are unchanged
        covered = picked.covered if config.rules.park_frees else None
        store, store_clear, on_goal = storage_deltas(config, problem, state, obj, key_storage,
                                                     deltas, covered)
        if config.rules.storage_off_goals and covered is None:  # grid spots park (they
            # rank those off the pending goals first)
            on_goal = on_goal.at[num_proposed:].set(False)
        deltas = jnp.concatenate([deltas, store], axis=0)
        cleared = jnp.concatenate([cleared, store_clear])
    no = jnp.zeros(1, bool)
    return Candidates(
        deltas=jnp.concatenate([deltas, goal_delta(config, problem, state, obj)[None]]),
        cleared=jnp.concatenate([cleared, no]), on_goal=jnp.concatenate([on_goal, no]))


def score(config, params, picked: Picked, cands: Candidates, key: jax.Array) -> Candidates:
    """Stage 3: r_Psi's value of each proposal (Gumbel noise when ablated); the goal move
    ranks first (its u_xi pairs are checked first under a pair budget)."""
    core = NeRPCore(config.model)
    z, proposals = picked.embedding, cands.deltas[:-1]
    z_obj = jnp.broadcast_to(z[picked.obj], (proposals.shape[0], z.shape[-1]))
    if config.ablations.use_goal_net:
        value = core.apply(params["core"], z_obj, proposals, method=NeRPCore.goal_logits)
    else:
        value = jax.random.gumbel(key, (proposals.shape[0],))
    return cands.replace(value=jnp.concatenate([value, jnp.full((1,), jnp.inf)]))


def check(config, params, picked: Picked, state: SceneState, cands: Candidates) -> Candidates:
    """Stage 4: the verdicts. `allowed`: the move is at least `rules.min_move` long and
    keeps the cloud in the workspace and within reach, and does not land within
    `rules.goal_keepout` of the goal (the goal move: always);
    `preferred`: parking off the pending goals;
    `free`: allowed and clear of the other clouds by u_xi, of those the ones the open hand
    fits at pick and placement while any is (and, with `rules.goal_over_hand`, the exact
    goal move), and of those the preferred while any such proposal is."""
    problem, obj, deltas, is_goal = picked.problem, picked.obj, cands.deltas, cands.is_goal
    goal_move = deltas[-1]
    fits = jnp.ones(deltas.shape[0], bool)
    if picked.frames is not None:
        fits = hand_fits(config.hand, picked.frames, picked.clear, obj, deltas, state.points,
                         problem.mask)
    long_enough = jnp.linalg.norm(deltas[:, :2], axis=-1) >= config.rules.min_move
    on_table = True
    if config.rules.stay_in_workspace:
        on_table = moves_inside(problem.workspace, state.points[obj], deltas)
    near_goal = jnp.zeros(deltas.shape[0], bool)  # to the goal exactly or not near it
    if config.rules.goal_keepout > 0.0:
        near_goal = (jnp.linalg.norm(deltas[:, :2] - goal_move[:2], axis=-1)
                     <= config.rules.goal_keepout)
    allowed = (long_enough & on_table & ~near_goal) | is_goal  # the goal move: any, anywhere
    if not config.rules.hand_fallback:  # only moves the open hand fits
        allowed = fits & allowed
    preferred = jnp.ones_like(allowed)
    if config.rules.goal_first:  # a move not reaching the goal parks off the pending goals
        lands = jax.vmap(lambda d: snap_to_goal(config, problem, state, obj, d, True))(deltas)
        parks = ~cands.on_goal | (jnp.abs(lands - goal_move).max(-1) == 0.0)
        if not config.rules.storage_off_goals:  # before the packed-table rules: before u_xi
            allowed = _while_any(allowed & parks, allowed, is_goal)
        else:
            preferred = preferred & parks
    # u_xi's pairs go to the goal move first, then to the moves the open hand fits
    priority = cands.value - jnp.where(fits, 0.0, HAND_PRIORITY)
    free = allowed & ~collides_with_others(
        config, params["collision"], problem, state, obj, deltas,
        priority=jnp.where(allowed, priority, -jnp.inf), cleared=cands.cleared)
    # the hand check keeps the free moves the open hand fits while there are any (else every
    # free move: a packed table may leave the hand room nowhere, and the step still moves);
    # the rules choose among those while any passes them, else any of them
    if config.rules.hand_fallback:
        fit_free = free & fits
        if config.rules.goal_over_hand:  # a park frees nothing for the hand at the goal
            fit_free = fit_free | (free & is_goal)
        free = jnp.where(fit_free.any(), fit_free, free)
    fallback = free
    if config.rules.goal_first and config.rules.park_frees:  # a park that frees no goal
        # it stands on is a step spent for nothing: the object is selected again next step
        frees = leaves_a_goal(config, problem, state, obj, deltas, picked.covered)
        fallback = _while_any(free & (frees | is_goal), free, is_goal)
    free = _while_any(free & (preferred | is_goal), fallback, is_goal)
    return cands.replace(allowed=allowed, preferred=preferred, free=free)


def choose(config, picked: Picked, cands: Candidates) -> StepOutcome:
    """Stage 5: the free proposal r_Psi values most; with `rules.goal_first` a free exact
    goal move replaces it."""
    deltas, free, goal_free = cands.deltas[:-1], cands.free[:-1], cands.free[-1]
    choice = jnp.argmax(jnp.where(free, cands.value[:-1], -jnp.inf))
    if config.rules.goal_first:  # a free exact goal move replaces the chosen candidate
        deltas = deltas.at[choice].set(jnp.where(goal_free, cands.deltas[-1], deltas[choice]))
        free = free.at[choice].set(free[choice] | goal_free)
    return StepOutcome(object=picked.obj.astype(jnp.int32), deltas=deltas, free=free,
                       choice=choice.astype(jnp.int32), goal_free=goal_free)


def nerp_step(config, params, problem: PlanProblem, state: SceneState,
              key: jax.Array) -> StepOutcome:
    """One imagined NeRP step (Algorithm 1, lines 15-28) for one rollout: select, propose,
    score, check, choose."""
    k_select, k_dropout, k_pick = jax.random.split(key, 3)
    picked = select(config, params, problem, state, k_select)
    cands = propose(config, params, picked, state, k_dropout, jax.random.fold_in(key, 3))
    cands = score(config, params, picked, cands, k_pick)
    cands = check(config, params, picked, state, cands)
    return choose(config, picked, cands)


def blocked_goals_penalty(config, state: SceneState, problem: PlanProblem) -> jax.Array:
    """f32[] `rules.blocked_goal_cost` (m) per pending object whose goal another object's cloud
    covers (`storage.free_goals`): the rollout score's price of a parked blocker."""
    pending = away_from_goal(state, problem, config.rules.goal_tolerance,
                             config.rules.planar_goal)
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
