"""Straightforward reference of NeRP's Algorithm 1: Python loops over rollouts and steps.

This is how an unbatched implementation works: every imagined step of every rollout calls
the jitted networks once (f_Theta, h_Phi, pi_Omega on the B replicas, u_xi on the
B x (N-1) pairs of that step, r_Psi) and keeps the bookkeeping in numpy. It consumes the
PRNG key exactly as `nerp_jax.plan` does, so with dense collision checking
(`collision.pair_budget` None) both return the same plan; tests use it as an oracle and
`eval.bench.bench_plan` as the speed baseline.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from nerp_jax.alignment import align
from nerp_jax.graph import node_features, scene_graph_from_nodes
from nerp_jax.models import CollisionNet, NeRPCore
from nerp_jax.horizon import horizon_steps
from nerp_jax.config import PlanConfig
from nerp_jax.types import PlanResult
from nerp_jax.types import Observation


@functools.lru_cache(maxsize=None)
def _networks(model_config):
    """Jitted single-call networks for one ModelConfig (compiled once per shape)."""
    core, collision = NeRPCore(model_config), CollisionNet(model_config)

    def propose(params, z, key, stochastic):
        if stochastic:
            return core.apply(params, z, False, method=NeRPCore.propose, rngs={"dropout": key})
        return core.apply(params, z, True, method=NeRPCore.propose)

    def pair_logits(params, a, b):
        return jax.vmap(lambda x, y: collision.apply(params, x, y))(a, b)

    return {
        "encode": jax.jit(lambda p, n, m: core.apply(
            p, scene_graph_from_nodes(n, m), method=NeRPCore.encode).nodes["embedding"]),
        "select": jax.jit(lambda p, z: core.apply(p, z, method=NeRPCore.select_logits)),
        "propose": jax.jit(propose, static_argnames=("stochastic",)),
        "goal": jax.jit(lambda p, z, d: core.apply(p, z, d, method=NeRPCore.goal_logits)),
        "collide": jax.jit(pair_logits),
        "align": jax.jit(lambda c, t: align(c, t)),
        "nodes": jax.jit(node_features),
    }


def _step(nets, params, config: PlanConfig, centroids, points, target_c, mask, pickable, key):
    """One imagined step (objects chosen from `pickable`); returns (object, deltas [B,3],
    free [B], choice)."""
    num_cand = config.sizes.num_candidates
    k_select, k_dropout, k_pick = jax.random.split(key, 3)
    nodes = np.concatenate([centroids, target_c], axis=-1).astype(np.float32)
    z = nets["encode"](params["core"], nodes, mask)
    if config.ablations.use_selector:
        weights = np.asarray(jax.nn.log_sigmoid(nets["select"](params["core"], z)))
    else:
        dist = np.where(mask, np.linalg.norm(centroids - target_c, axis=-1), 0.0)
        away = pickable & (dist > config.rules.goal_tolerance)
        weights = np.where(away if away.any() else pickable, 0.0, -np.inf)
    obj = int(jax.random.categorical(k_select,
                                     jnp.asarray(np.where(pickable, weights, -np.inf))))
    z_obj = jnp.broadcast_to(z[obj], (num_cand, z.shape[-1]))
    deltas = np.array(nets["propose"](params["core"], z_obj, k_dropout,
                                      stochastic=config.ablations.use_dropout))
    deltas[:, 2] = 0.0
    others = [j for j in range(mask.shape[0]) if j != obj and mask[j]]
    free = np.ones(num_cand, bool)
    if others:
        moved = points[obj][None] + deltas[:, None, :]
        pa = np.repeat(moved, len(others), axis=0)
        pb = np.tile(points[others], (num_cand, 1, 1))
        logits = np.asarray(nets["collide"](params["collision"], pa, pb))
        prob = 1.0 / (1.0 + np.exp(-logits.reshape(num_cand, len(others))))
        free = ~(prob > config.collision.threshold).any(-1)
    if config.ablations.use_goal_net:
        value = np.asarray(nets["goal"](params["core"], z_obj, jnp.asarray(deltas)))
    else:
        value = np.asarray(jax.random.gumbel(k_pick, (num_cand,)))
    choice = int(np.argmax(np.where(free, value, -np.inf)))
    return obj, deltas, free, choice


def reference_plan(params, current: Observation, target: Observation, key,
                   config: PlanConfig = PlanConfig(), horizon: int | None = None,
                   avoid=None) -> PlanResult:
    """Algorithm 1 with Python loops (dense collision checks); same contract as `plan`.

    Inputs must be valid already (no host checks here). Returns a PlanResult of numpy
    arrays.
    """
    nets = _networks(config.model)
    num_slots = current.num_slots
    if config.rules.align_objects:
        perm = np.asarray(nets["align"](current, target), np.int32)
        target = target.permute(jnp.asarray(perm))
    else:
        perm = np.arange(num_slots, dtype=np.int32)
    nodes = np.asarray(nets["nodes"](current, target))
    mask = np.asarray(current.mask & target.mask)
    allowed = mask if avoid is None else mask & ~np.asarray(avoid)
    first_pickable = allowed if allowed.any() else mask
    points0 = np.asarray(current.points, np.float32)
    cent0, target_c = nodes[:, :3].copy(), nodes[:, 3:]
    count = int(mask.sum())
    horizon = horizon or horizon_steps(config.sizes.horizon_mode, count)
    steps = horizon_steps(config.sizes.horizon_mode, num_slots)
    tol = config.rules.goal_tolerance

    def distances(cent):
        return np.where(mask, np.linalg.norm(cent - target_c, axis=-1), 0.0)

    keys = jax.random.split(key, config.sizes.n_rollouts)
    scores, firsts, reached = [], [], []
    for r in range(config.sizes.n_rollouts):
        cent, points = cent0.copy(), points0.copy()
        errors, first = [], None
        for t in range(min(steps, horizon)):
            if not (distances(cent) > tol)[mask].any():
                break
            obj, deltas, free, choice = _step(nets, params, config, cent, points, target_c,
                                              mask, first_pickable if t == 0 else mask,
                                              jax.random.fold_in(keys[r], t))
            if t == 0:
                first = (obj, deltas, free, choice)
            if free.any():
                cent[obj] += deltas[choice]
                points[obj] += deltas[choice]
            errors.append(float(distances(cent).sum()))
        valid_first = first is not None and first[2].any()
        scores.append(min(errors) if valid_first else np.inf)
        reached.append(int(np.argmin(errors)) if errors else steps)
        firsts.append(first)
    scores = np.asarray(scores, np.float32)
    error0 = np.float32(distances(cent0).sum())
    done = not (distances(cent0) > tol)[mask].any()
    ties = [r for r in range(len(scores)) if scores[r] == scores.min()]
    best = min(ties, key=lambda r: reached[r])
    no_free = (not done) and not np.isfinite(scores).any()
    num_keep = config.sizes.num_candidates
    points_out = np.zeros((num_keep, 3), np.float32)
    cost_out = np.full((num_keep,), np.inf, np.float32)
    mask_out = np.zeros((num_keep,), bool)
    obj, delta = -1, np.zeros(3, np.float32)
    if not done:
        obj, deltas, free, choice = firsts[best]
        if not no_free:
            delta = deltas[choice]
            centres = cent0[obj] + deltas
            dist = np.linalg.norm(centres - (cent0[obj] + delta), axis=-1)
            radius = config.rules.placement_radius
            ball = [b for b in range(len(dist)) if free[b] and dist[b] <= radius]
            ball = sorted(ball, key=lambda b: dist[b])[:num_keep]
            points_out[: len(ball)] = centres[ball]
            cost_out[: len(ball)] = dist[ball]
            mask_out[: len(ball)] = True
    return PlanResult(
        object=np.int32(obj), delta=np.asarray(delta, np.float32),
        placement_points=points_out, placement_mask=mask_out, cost_map=cost_out,
        predicted_error=np.float32(error0 if (done or no_free) else scores[best]),
        no_free_candidate=np.bool_(no_free), done=np.bool_(done), target_order=perm,
        rollout_errors=scores, outside_workspace=np.bool_(False),
    )
