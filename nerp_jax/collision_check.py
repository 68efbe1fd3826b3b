"""The collision check of a planning step: which candidate moves u_xi says collide.

Each candidate translation of the moving object's cloud is paired with every other valid
object; bounding spheres cull far pairs (and candidates known to be clear of every other
cloud, such as the storage spots of `nerp_jax.storage`, skip u_xi), a budget of near pairs
goes through u_xi in priority order, and near pairs beyond the budget count as colliding.
"""

from __future__ import annotations

import contextlib
import dataclasses

import jax
import jax.numpy as jnp

from nerp_jax.models import CollisionNet
from nerp_jax.search import other_slots


def collision_logits(config, params, points_a: jax.Array, points_b: jax.Array) -> jax.Array:
    """u_xi logits f32[Q] for Q cloud pairs points_a, points_b f32[Q,P,3]."""
    model = config.model
    if config.collision.points is not None:
        model = dataclasses.replace(model, collision_points=config.collision.points)
    dtype = jnp.bfloat16 if config.collision.dtype == "bfloat16" else jnp.float32
    net = CollisionNet(model, dtype=dtype)  # bfloat16: the layers, not the geometry

    def one(a, b):
        return net.apply(params, a, b)

    precision = (
        contextlib.nullcontext()
        if config.collision.precision == "default"
        else jax.default_matmul_precision(config.collision.precision)
    )
    with precision:
        return jax.vmap(one)(points_a, points_b)


def candidate_collisions(
    config, collision_params, moving_points, moving_centroid, moving_radius, deltas,
    obstacle_points, obstacle_centroids, obstacle_radius, obstacle_valid, priority=None,
    cleared=None,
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
      cleared bool[B] or None: candidates known to clear every obstacle's cloud; with a
        pair budget their pairs skip u_xi (free, prob 0) and spend none of the budget.

    Returns:
      (collides bool[B,M], prob f32[B,M]): u_xi says sigmoid > epsilon. With
      `config.collision.pair_budget`, pairs whose bounding spheres (plus
      `collision.sphere_margin`) are apart are
      free without the network (prob 0), `pair_budget` near pairs go through u_xi (in
      `priority` order, else closest first), and near pairs beyond the budget count as
      colliding (prob 1, conservative).
    """
    num_cand, num_obs = deltas.shape[0], obstacle_points.shape[0]
    if num_obs == 0:
        return jnp.zeros((num_cand, 0), bool), jnp.zeros((num_cand, 0), jnp.float32)
    moved = moving_points[None] + deltas[:, None, :]  # [B,P,3]
    eps = config.collision.threshold
    valid = jnp.broadcast_to(obstacle_valid[None, :], (num_cand, num_obs))
    if config.collision.pair_budget is None:
        pa = jnp.repeat(moved, num_obs, axis=0)
        pb = jnp.tile(obstacle_points, (num_cand, 1, 1))
        prob = jax.nn.sigmoid(collision_logits(config, collision_params, pa, pb))
        prob = jnp.where(valid, prob.reshape(num_cand, num_obs), 0.0)
        return prob > eps, prob
    centre = moving_centroid[None, :] + deltas  # [B,3]
    gap = (jnp.linalg.norm(centre[:, None, :] - obstacle_centroids[None], axis=-1)
           - moving_radius - obstacle_radius[None] - config.collision.sphere_margin)  # [B,M]
    near = valid & (gap < 0.0)
    if cleared is not None:
        near = near & ~cleared[:, None]
    near = near.reshape(-1)
    budget = min(config.collision.pair_budget, num_cand * num_obs)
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
                         priority=None, cleared=None) -> jax.Array:
    """bool[B]: candidate translations `deltas` f32[B,3] of object `obj` hitting any other
    (`priority` f32[B], `cleared` bool[B]: see `candidate_collisions`)."""
    others = other_slots(obj, state.centroids.shape[0])
    hit, _ = candidate_collisions(
        config, collision_params, state.points[obj], state.centroids[obj], problem.radius[obj],
        deltas, state.points[others], state.centroids[others], problem.radius[others],
        problem.mask[others], priority, cleared,
    )
    return hit.any(-1)
