"""Training objectives and validation metrics of NeRP (paper, "NeRP Training").

Core objective, over a batch of expert steps (all terms pooled over the batch):
  * selection: BCE of h_Phi(z_n) against "n is the moved object", over valid nodes only;
  * proposal: L2 norm of pi_Omega(z_i) - delta for the moved object i (dropout on);
  * goal satisfaction: BCE of r_Psi(z_i, delta) against goal_reached. So that r_Psi can
    rank the many deltas pi_Omega proposes at plan time, every goal move also yields
    `num_perturbed` negatives: its true delta shifted horizontally (objects rest on the
    table) by a uniformly random direction and a distance in [perturb_min, perturb_max],
    beyond the goal tolerance, labelled 0. Storage moves are negatives as recorded.
u_xi is trained separately with BCE on labelled object pairs.

Batches are dicts of arrays. Demonstrations: nodes f32[B,N,6], mask bool[B,N],
selected int32[B], delta f32[B,3] (m), goal_reached bool[B]. Collision pairs:
points_a f32[B,P,3], points_b f32[B,P,3], collides bool[B].
"""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.stats import rankdata

from nerp_jax.graph import scene_graph_from_nodes
from train.config import LossConfig

DEMO_KEYS = ("nodes", "mask", "selected", "select_options", "delta", "goal_reached")
COLLISION_KEYS = ("points_a", "points_b", "collides")


def safe_norm(x: jnp.ndarray) -> jnp.ndarray:
    """Euclidean norm over the last axis with a finite (zero) gradient at x = 0."""
    squared = jnp.sum(x * x, axis=-1)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def perturbed_deltas(key: jax.Array, delta: jnp.ndarray, config: LossConfig) -> jnp.ndarray:
    """f32[B,K,3] copies of delta f32[B,3] shifted horizontally by [perturb_min, perturb_max] m."""
    batch, count = delta.shape[0], config.num_perturbed
    angle_key, radius_key = jax.random.split(key)
    angle = jax.random.uniform(angle_key, (batch, count), maxval=2 * jnp.pi)
    radius = jax.random.uniform(
        radius_key, (batch, count), minval=config.perturb_min, maxval=config.perturb_max
    )
    offset = jnp.stack([radius * jnp.cos(angle), radius * jnp.sin(angle),
                        jnp.zeros_like(radius)], axis=-1)
    return delta[:, None, :] + offset


def core_terms(model, params, batch: Mapping[str, jnp.ndarray], key: jax.Array,
               config: LossConfig, deterministic: bool) -> dict[str, jnp.ndarray]:
    """Per-sample quantities of the core objective for a batch of B expert steps.

    Returns select_bce_sum f32[B] and num_valid f32[B] (selection BCE summed over valid
    nodes, and their count; targets are `select_options` or the moved object, per
    `config.select_target`), select_correct bool[B] (argmax over valid nodes is one of the
    objects the expert could equally have moved), select_moved bool[B] (argmax is the
    object it did move), delta_error f32[B] (m), goal_logits f32[B,1+K] (true delta first, then K
    perturbed), goal_labels f32[B,1+K] and goal_weights f32[B,1+K] (perturbed negatives
    count only for goal moves).
    """
    nodes, mask = batch["nodes"], batch["mask"]
    selected, delta = batch["selected"], batch["delta"]
    options = batch["select_options"] & mask
    goal_reached = batch["goal_reached"].astype(jnp.float32)
    num_slots = mask.shape[-1]
    dropout_key, perturb_key = jax.random.split(key)

    if getattr(model, "aggregation", "faces") == "faces":  # f_Theta on the whole batch
        z = model.apply(params, jax.vmap(scene_graph_from_nodes)(nodes, mask),
                        method="encode").nodes["embedding"]
    else:  # one scene at a time
        z = jax.vmap(lambda n, m: model.apply(params, scene_graph_from_nodes(n, m),
                                              method="encode").nodes["embedding"])(nodes, mask)
    maskf = mask.astype(jnp.float32)
    select_logits = model.apply(params, z, method="select_logits")  # [B,N]
    is_moved = jax.nn.one_hot(selected, num_slots)
    select_target = options.astype(jnp.float32) if config.select_target == "options" else is_moved
    select_bce = optax.sigmoid_binary_cross_entropy(select_logits, select_target)
    masked_logits = jnp.where(mask, select_logits, -jnp.inf)
    choice = jnp.argmax(masked_logits, axis=-1)

    z_moved = jnp.take_along_axis(z, selected[:, None, None], axis=1)[:, 0]  # [B,H]
    rngs = None if deterministic else {"dropout": dropout_key}
    proposal = model.apply(params, z_moved, deterministic=deterministic, rngs=rngs,
                           method="propose")

    negatives = perturbed_deltas(perturb_key, delta, config)  # [B,K,3]
    goal_deltas = jnp.concatenate([delta[:, None], negatives], axis=1)  # [B,1+K,3]
    z_repeated = jnp.broadcast_to(z_moved[:, None], goal_deltas.shape[:2] + z_moved.shape[-1:])
    goal_logits = model.apply(params, z_repeated, goal_deltas, method="goal_logits")
    zeros = jnp.zeros(negatives.shape[:2])
    goal_labels = jnp.concatenate([goal_reached[:, None], zeros], axis=1)
    goal_weights = jnp.concatenate(
        [jnp.ones_like(goal_reached)[:, None], zeros + goal_reached[:, None]], axis=1)
    return {
        "select_bce_sum": jnp.sum(select_bce * maskf, axis=-1),
        "num_valid": jnp.sum(maskf, axis=-1),
        "select_correct": jnp.take_along_axis(options, choice[:, None], axis=1)[:, 0],
        "select_moved": choice == selected,
        "delta_error": safe_norm(proposal - delta),
        "goal_logits": goal_logits,
        "goal_labels": goal_labels,
        "goal_weights": goal_weights,
    }


def core_objective(terms: Mapping[str, jnp.ndarray], config: LossConfig,
                   weight: jnp.ndarray | None = None) -> dict[str, jnp.ndarray]:
    """Scalar losses (select, delta, goal, total) from `core_terms`, pooled over the batch.

    `weight` f32[B] (default ones) drops padded samples with 0.
    """
    weight = jnp.ones_like(terms["delta_error"]) if weight is None else weight
    select = jnp.sum(weight * terms["select_bce_sum"]) / jnp.maximum(
        jnp.sum(weight * terms["num_valid"]), 1.0)
    delta = jnp.sum(weight * terms["delta_error"]) / jnp.maximum(jnp.sum(weight), 1.0)
    goal_bce = optax.sigmoid_binary_cross_entropy(terms["goal_logits"], terms["goal_labels"])
    goal_weights = terms["goal_weights"] * weight[:, None]
    goal = jnp.sum(goal_weights * goal_bce) / jnp.maximum(jnp.sum(goal_weights), 1.0)
    total = (config.select_weight * select + config.delta_weight * delta
             + config.goal_weight * goal)
    return {"loss": total, "select_loss": select, "delta_loss": delta, "goal_loss": goal}


def core_loss(model, params, batch, key, config: LossConfig):
    """Training loss of the core nets: (total f32[], dict of the three terms).

    An optional batch["weight"] f32[B] weights the samples (0: a filler, see
    `train.buckets`)."""
    losses = core_objective(core_terms(model, params, batch, key, config, False), config,
                            batch.get("weight"))
    return losses["loss"], losses


def collision_logits(model, params, batch, key: jax.Array | None) -> jnp.ndarray:
    """f32[B] u_xi logits of B pairs; per-pair keys from `key`, or None (deterministic)."""
    if key is None:
        return jax.vmap(lambda a, b: model.apply(params, a, b))(
            batch["points_a"], batch["points_b"])
    keys = jax.random.split(key, batch["points_a"].shape[0])
    return jax.vmap(lambda a, b, k: model.apply(params, a, b, k))(
        batch["points_a"], batch["points_b"], keys)


def collision_loss(model, params, batch, key, config: LossConfig):
    """Training loss of u_xi: (mean BCE f32[], {"loss": mean BCE})."""
    del config
    logits = collision_logits(model, params, batch, key)
    bce = jnp.mean(optax.sigmoid_binary_cross_entropy(logits, batch["collides"]))
    return bce, {"loss": bce}


# ----------------------------------------------------------------------------- metrics


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float | None:
    """Area under the ROC curve: P(score_pos > score_neg) + P(tie)/2 (Mann-Whitney U).

    Returns None when either class is empty (undefined).
    """
    positive = np.asarray(positive, np.float64).ravel()
    negative = np.asarray(negative, np.float64).ravel()
    if positive.size == 0 or negative.size == 0:
        return None
    if not (np.all(np.isfinite(positive)) and np.all(np.isfinite(negative))):
        raise ValueError("roc_auc got non-finite scores")
    ranks = rankdata(np.concatenate([positive, negative]))
    rank_sum = ranks[: positive.size].sum() - positive.size * (positive.size + 1) / 2
    return float(rank_sum / (positive.size * negative.size))


def core_metrics(terms: Mapping[str, np.ndarray], goal_reached: np.ndarray,
                 config: LossConfig) -> dict[str, float | None]:
    """Validation metrics from host copies of `core_terms` (deterministic) over a split.

    selection_accuracy (argmax among the expert's equal choices), selection_accuracy_moved
    (argmax is the object the expert moved: capped below 1 where it had several),
    delta_l2_goal (mean error norm on goal moves, m), delta_l2 (all moves), goal_auc (true
    goal deltas vs storage moves and perturbed deltas), and the losses. A metric whose
    samples are missing (e.g. no goal moves) is None.
    """
    goal = np.asarray(goal_reached, bool)
    losses = core_objective({k: jnp.asarray(v) for k, v in terms.items()}, config)
    logits = np.asarray(terms["goal_logits"])
    negatives = np.concatenate([logits[~goal, 0], logits[goal, 1:].ravel()])
    return {
        **{f"val_{k}": float(v) for k, v in losses.items()},
        "selection_accuracy": float(np.mean(terms["select_correct"])),
        "selection_accuracy_moved": float(np.mean(terms["select_moved"])),
        "delta_l2_goal": float(np.mean(terms["delta_error"][goal])) if goal.any() else None,
        "delta_l2": float(np.mean(terms["delta_error"])),
        "goal_auc": roc_auc(logits[goal, 0], negatives),
    }


def collision_metrics(logits: np.ndarray, collides: np.ndarray, config: LossConfig,
                      distance: np.ndarray | None = None) -> dict[str, float | None]:
    """val_loss (BCE), accuracy, precision and recall of u_xi at `collision_threshold`.

    With the pairs' signed distances f[M] (m), also the accuracy inside and outside
    |distance| <= `config.collision_near_band` (`collision_accuracy_near`, `_far`).
    Precision (recall) is None when nothing is predicted (labelled) colliding; a band's
    accuracy is None when it holds no pair.
    """
    logits = np.asarray(logits, np.float64)
    labels = np.asarray(collides, bool)
    predicted = 1.0 / (1.0 + np.exp(-logits)) > config.collision_threshold
    true_positive = np.sum(predicted & labels)
    bce = np.mean(np.maximum(logits, 0) - logits * labels + np.log1p(np.exp(-np.abs(logits))))
    metrics = {
        "val_loss": float(bce),
        "collision_accuracy": float(np.mean(predicted == labels)),
        "collision_precision": float(true_positive / predicted.sum()) if predicted.any() else None,
        "collision_recall": float(true_positive / labels.sum()) if labels.any() else None,
    }
    if distance is not None:
        near = np.abs(np.asarray(distance)) <= config.collision_near_band
        for name, rows in (("near", near), ("far", ~near)):
            metrics[f"collision_accuracy_{name}"] = (
                float(np.mean(predicted[rows] == labels[rows])) if rows.any() else None)
    return metrics


# ----------------------------------------------------------------------------- input checks


def check_demos(data: Mapping[str, np.ndarray], max_objects: int | None = None) -> None:
    """Raises ValueError naming the problem unless `data` is a valid demonstration set."""
    missing = [k for k in DEMO_KEYS if k not in data]
    if missing:
        raise ValueError(f"demonstrations lack arrays {missing}")
    nodes, mask = np.asarray(data["nodes"]), np.asarray(data["mask"])
    count = nodes.shape[0]
    if count == 0:
        raise ValueError("demonstrations are empty")
    if nodes.ndim != 3 or nodes.shape[2] != 6:
        raise ValueError(f"nodes must be f32[S,N,6], got shape {nodes.shape}")
    if max_objects is not None and nodes.shape[1] != max_objects:
        raise ValueError(f"nodes have N={nodes.shape[1]} slots, model expects {max_objects}")
    expected = {"mask": nodes.shape[:2], "selected": (count,), "select_options": nodes.shape[:2],
                "delta": (count, 3), "goal_reached": (count,)}
    for key, shape in expected.items():
        if np.shape(data[key]) != shape:
            raise ValueError(f"{key} must have shape {shape}, got {np.shape(data[key])}")
    for key in ("nodes", "delta"):
        if not np.all(np.isfinite(data[key])):
            raise ValueError(f"demonstration {key} contain non-finite values")
    selected = np.asarray(data["selected"])
    if np.any(selected < 0) or np.any(selected >= nodes.shape[1]):
        raise ValueError("selected holds indices outside [0, N)")
    if not np.all(mask.astype(bool)[np.arange(count), selected]):
        raise ValueError("selected points at padded (masked-out) slots")
    if not np.all(np.asarray(data["select_options"], bool)[np.arange(count), selected]):
        raise ValueError("select_options must include the selected object of every sample")


def with_select_options(data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`data` with `select_options` bool[S,N] added as one-hot(selected) where it is missing
    (datasets written before the expert recorded its equal choices)."""
    data = dict(data)
    if "select_options" not in data and "selected" in data and "mask" in data:
        slots = np.shape(data["mask"])[1]
        data["select_options"] = np.arange(slots) == np.asarray(data["selected"])[:, None]
    return data


def check_collisions(data: Mapping[str, np.ndarray]) -> None:
    """Raises ValueError naming the problem unless `data` is a valid collision set."""
    missing = [k for k in COLLISION_KEYS if k not in data]
    if missing:
        raise ValueError(f"collision data lack arrays {missing}")
    points_a, points_b = np.asarray(data["points_a"]), np.asarray(data["points_b"])
    if points_a.ndim != 3 or points_a.shape[2] != 3 or points_a.shape != points_b.shape:
        raise ValueError(f"points_a/points_b must be f32[M,P,3] alike, got "
                         f"{points_a.shape} and {points_b.shape}")
    if points_a.shape[0] == 0:
        raise ValueError("collision data are empty")
    if np.shape(data["collides"]) != points_a.shape[:1]:
        raise ValueError(f"collides must have shape {points_a.shape[:1]}")
    if not (np.all(np.isfinite(points_a)) and np.all(np.isfinite(points_b))):
        raise ValueError("collision points contain non-finite values")
