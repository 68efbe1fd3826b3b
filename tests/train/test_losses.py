"""Losses and metrics of training against numpy references and brute force."""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.models import NeRPCore
from train import losses
from tests.train import synthetic
from train.config import LossConfig

CONFIG = LossConfig(num_perturbed=3)
MODEL = NeRPCore(synthetic.TINY_MODEL)


def _bce(logit, label):
    return np.maximum(logit, 0) - logit * label + np.log1p(np.exp(-np.abs(logit)))


@pytest.fixture(scope="module")
def batch():
    arrays = [synthetic.make_demo_problem(synthetic.SyntheticDemoConfig(), i) for i in range(3)]
    batch = {k: np.concatenate([a[k] for a in arrays]) for k in losses.DEMO_KEYS}
    # several equal choices per sample, as the expert records them (the moved one among them)
    extra = np.random.default_rng(5).random(batch["mask"].shape) < 0.4
    batch["select_options"] = (batch["select_options"] | extra) & batch["mask"]
    # one sample with a padded slot (3 objects in 4 slots) is guaranteed by the config
    assert not batch["mask"].all()
    return batch


@pytest.fixture(scope="module")
def params():
    return synthetic.tiny_params()["core"]


@pytest.fixture(scope="module")
def terms_fn():
    """core_terms as in training: dropout on (one compile shared by the tests below)."""
    return jax.jit(lambda p, b, k: losses.core_terms(MODEL, p, b, k, CONFIG, False))


def test_roc_auc_matches_pairwise_count():
    rng = np.random.default_rng(0)
    pos = np.round(rng.normal(0.5, 1, 37), 1)  # rounding makes ties
    neg = np.round(rng.normal(0, 1, 23), 1)
    brute = np.mean([1.0 if p > n else 0.5 if p == n else 0.0
                     for p, n in itertools.product(pos, neg)])
    assert losses.roc_auc(pos, neg) == pytest.approx(brute, abs=1e-12)
    assert losses.roc_auc(pos, []) is None
    with pytest.raises(ValueError, match="non-finite"):
        losses.roc_auc([np.nan], [0.0])


def test_collision_metrics_match_counts():
    logits = np.array([3.0, -2.0, 0.5, -0.1, 4.0, -3.0])
    labels = np.array([True, True, False, False, True, False])
    m = losses.collision_metrics(logits, labels, LossConfig())
    # predicted colliding (sigmoid > 0.5): 0, 2, 4 -> tp = 2 (0, 4), fp = 1, fn = 1
    assert m["collision_accuracy"] == pytest.approx(4 / 6)
    assert m["collision_precision"] == pytest.approx(2 / 3)
    assert m["collision_recall"] == pytest.approx(2 / 3)
    assert m["val_loss"] == pytest.approx(np.mean(_bce(logits, labels)))
    none = losses.collision_metrics(np.array([-1.0]), np.array([False]), LossConfig())
    assert none["collision_precision"] is None and none["collision_recall"] is None
    assert "collision_accuracy_near" not in m
    # Pairs 0, 2, 3 lie within 5 mm of contact (2 of them right), 1, 4, 5 farther (2 right).
    distance = np.array([-0.001, -0.02, 0.004, 0.0049, -0.03, 0.01])
    banded = losses.collision_metrics(logits, labels, LossConfig(), distance)
    assert banded["collision_accuracy_near"] == pytest.approx(2 / 3)
    assert banded["collision_accuracy_far"] == pytest.approx(2 / 3)
    only_far = losses.collision_metrics(logits[4:], labels[4:], LossConfig(), distance[4:])
    assert only_far["collision_accuracy_near"] is None and only_far["collision_accuracy_far"] == 1.0


def test_safe_norm_value_and_gradient():
    x = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(losses.safe_norm(jnp.asarray(x)), [5.0, 0.0])
    grad = jax.grad(lambda v: losses.safe_norm(v).sum())(jnp.asarray(x))
    np.testing.assert_allclose(grad, [[0.6, 0.8, 0.0], [0.0, 0.0, 0.0]], atol=1e-6)


def test_perturbed_deltas_leave_the_tolerance_horizontally():
    delta = jnp.asarray(np.random.default_rng(1).normal(size=(50, 3)), jnp.float32)
    config = dataclasses.replace(CONFIG, num_perturbed=7)
    out = np.asarray(losses.perturbed_deltas(jax.random.key(0), delta, config))
    offset = out - np.asarray(delta)[:, None]
    radius = np.linalg.norm(offset, axis=-1)
    assert out.shape == (50, 7, 3)
    assert np.all(radius >= config.perturb_min - 1e-6) and np.all(radius <= config.perturb_max + 1e-6)
    assert np.all(radius > config.goal_tolerance)
    np.testing.assert_allclose(offset[..., 2], 0.0, atol=1e-7)


def test_core_terms_match_per_sample_reference(batch, params, terms_fn):
    key = jax.random.key(3)
    terms = jax.tree_util.tree_map(np.asarray, terms_fn(params, batch, key))
    objective = losses.core_objective(terms, CONFIG)
    dropout_key, perturb_key = jax.random.split(key)
    negatives = np.asarray(losses.perturbed_deltas(perturb_key, jnp.asarray(batch["delta"]),
                                                   CONFIG))
    apply = jax.jit(MODEL.apply, static_argnames=("method", "deterministic"))
    z_all = []
    select_sum = valid = delta_sum = goal_sum = goal_count = 0.0
    for b in range(len(batch["selected"])):  # reference: one scene at a time, numpy losses
        mask, moved = batch["mask"][b], batch["selected"][b]
        options = batch["select_options"][b]
        graph = scene_graph_from_nodes(batch["nodes"][b], mask)
        z = np.asarray(apply(params, graph, method="encode").nodes["embedding"])
        logits = np.asarray(apply(params, z, method="select_logits"))
        select_sum += np.sum(_bce(logits, options)[mask])
        valid += mask.sum()
        choice = np.argmax(np.where(mask, logits, -np.inf))
        assert terms["select_correct"][b] == options[choice]
        assert terms["select_moved"][b] == (choice == moved)
        z_all.append(z[moved])
        reached = bool(batch["goal_reached"][b])
        deltas = np.concatenate([batch["delta"][b][None], negatives[b]]) if reached \
            else batch["delta"][b][None]
        labels = np.zeros(len(deltas))
        labels[0] = reached
        goal = np.asarray(apply(params, z[moved], deltas, method="goal_logits"))
        goal_sum += _bce(goal, labels).sum()
        goal_count += len(deltas)
    # dropout masks are drawn for the whole [B, hidden] batch of moved-object embeddings
    proposals = np.asarray(MODEL.apply(params, jnp.stack(z_all), deterministic=False,
                                       rngs={"dropout": dropout_key}, method="propose"))
    delta_sum = np.linalg.norm(proposals - batch["delta"], axis=-1).sum()
    count = len(batch["selected"])
    expected = {"select_loss": select_sum / valid, "delta_loss": delta_sum / count,
                "goal_loss": goal_sum / goal_count}
    for name, value in expected.items():
        assert float(objective[name]) == pytest.approx(value, rel=1e-4), name
    total = sum(getattr(CONFIG, n.replace("_loss", "_weight")) * v for n, v in expected.items())
    assert float(objective["loss"]) == pytest.approx(total, rel=1e-4)


def test_padded_slots_do_not_change_the_loss(batch, params, terms_fn):
    key = jax.random.key(4)
    noisy = dict(batch, nodes=np.where(batch["mask"][..., None], batch["nodes"],
                                       np.random.default_rng(2).normal(size=batch["nodes"].shape)
                                       .astype(np.float32)))
    a, b = terms_fn(params, batch, key), terms_fn(params, noisy, key)
    for name in a:
        np.testing.assert_allclose(a[name], b[name], rtol=1e-6, atol=1e-6, err_msg=name)


def test_dropout_key_changes_training_loss_only_through_proposals(batch, params, terms_fn):
    one, same, other = (losses.core_objective(terms_fn(params, batch, jax.random.key(k)),
                                              CONFIG) for k in (5, 5, 6))
    assert float(one["loss"]) == float(same["loss"])
    assert float(one["delta_loss"]) != float(other["delta_loss"])
    assert float(one["select_loss"]) == pytest.approx(float(other["select_loss"]), rel=1e-6)


def test_check_demos_names_the_problem(batch):
    losses.check_demos(batch)
    bad_slot = dict(batch, selected=np.where(batch["mask"][:, 3], 0, 3).astype(np.int32))
    with pytest.raises(ValueError, match="padded"):
        losses.check_demos(bad_slot)
    with pytest.raises(ValueError, match="non-finite"):
        losses.check_demos(dict(batch, delta=batch["delta"] * np.nan))
    with pytest.raises(ValueError, match="lack"):
        losses.check_demos({k: v for k, v in batch.items() if k != "mask"})
    with pytest.raises(ValueError, match="shape"):
        losses.check_demos(dict(batch, delta=batch["delta"][:, :2]))
    with pytest.raises(ValueError, match="model expects"):
        losses.check_demos(batch, max_objects=5)


def test_select_options_fallback_and_check():
    data = synthetic.make_demo_problem(synthetic.SyntheticDemoConfig(), 0)
    legacy = {k: v for k, v in data.items() if k != "select_options"}
    filled = losses.with_select_options(legacy)
    np.testing.assert_array_equal(filled["select_options"], data["select_options"])
    losses.check_demos(filled)
    bad = dict(filled, select_options=np.zeros_like(filled["select_options"]))
    with pytest.raises(ValueError, match="select_options must include the selected"):
        losses.check_demos(bad)
