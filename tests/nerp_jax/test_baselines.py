"""Model-free baselines: checked against brute-force u_xi calls and forced collision nets."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax.baselines import BaselineConfig, plan_baseline, plan_baseline_batch
from nerp_jax.models import CollisionNet
from tests.nerp_jax.test_planner import (BASE, N, TINY, check_invariants, make_scene,
                                         tiny_params, with_collision_bias)

CONFIG = BaselineConfig(search=BASE)
REGION = (0.2, 0.8, -0.3, 0.5)


@pytest.fixture(scope="module")
def params():
    return tiny_params()


@jax.jit
def _collides(collision_params, moved, others):
    """sigmoid(u_xi) of one cloud f32[P,3] against each of others f32[M,P,3]."""
    net = CollisionNet(TINY)
    return jax.vmap(lambda b: jax.nn.sigmoid(net.apply(collision_params, moved, b)))(others)


def _centroids(obs):
    return np.asarray(obs.centroids())


def test_heuristic_goes_to_a_free_goal(params):
    current, target, _ = make_scene(0, at_goal=(1,))
    free_net = with_collision_bias(params, -100.0)
    for seed in range(3):
        result = plan_baseline("heuristic", free_net, current, target, jax.random.key(seed),
                               CONFIG)
        check_invariants(result, current, BASE)
        obj = int(result.object)
        assert obj in (0, 2)  # away from goal, not the one already there, not padding
        want = _centroids(target)[obj] - _centroids(current)[obj]
        np.testing.assert_allclose(np.asarray(result.delta)[:2], want[:2], atol=1e-6)
        assert np.asarray(result.placement_mask).sum() == 1
        gaps = np.linalg.norm(_centroids(target) - _centroids(current), axis=-1)[:3]
        gaps[obj] = abs(want[2])
        # the rollouts' error: each object's distance capped at rules.error_cap
        cap = CONFIG.search.rules.error_cap
        capped = np.minimum(gaps, cap) if cap else gaps
        np.testing.assert_allclose(float(result.predicted_error), capped.sum(), rtol=1e-4)


def test_heuristic_reports_no_free_candidate(params):
    current, target, _ = make_scene(0)
    result = plan_baseline("heuristic", with_collision_bias(params, 100.0), current, target,
                           jax.random.key(0), CONFIG)
    assert bool(result.no_free_candidate) and not bool(result.done)
    assert np.all(np.asarray(result.delta) == 0.0)
    assert not np.asarray(result.placement_mask).any()
    done = plan_baseline("heuristic", params, current, current, jax.random.key(0), CONFIG)
    assert bool(done.done) and int(done.object) == -1


def test_heuristic_agrees_with_brute_force_collisions(params):
    """With an untrained u_xi, each action must be the one its own collision calls justify."""
    scenes = [make_scene(s, count=3 + s % 2, shuffle=True) for s in range(6)]
    stack = lambda i: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[s[i] for s in scenes])
    keys = jax.random.split(jax.random.key(3), len(scenes))
    batch = plan_baseline_batch("heuristic", params, stack(0), stack(1), keys, CONFIG,
                                workspace=np.array(REGION, np.float32))
    moves = {"goal": 0, "storage": 0}
    for m, (cur, tgt, _) in enumerate(scenes):
        result = jax.tree_util.tree_map(lambda x: x[m], batch)
        aligned = tgt.permute(result.target_order)
        mask = np.asarray(cur.mask)
        if bool(result.no_free_candidate):
            continue
        check_invariants(result, cur, BASE)
        obj, delta = int(result.object), np.asarray(result.delta)
        others = [k for k in range(N) if k != obj and mask[k]]
        moved = np.asarray(cur.points[obj]) + delta
        eps = BASE.collision.threshold
        assert np.all(_collides(params["collision"], moved, np.asarray(cur.points)[others]) <= eps)
        to_goal = (_centroids(aligned) - _centroids(cur))[obj]
        if np.allclose(delta[:2], to_goal[:2], atol=1e-6):
            moves["goal"] += 1
            continue
        moves["storage"] += 1
        x, y = (_centroids(cur)[obj] + delta)[:2]
        assert REGION[0] <= x <= REGION[1] and REGION[2] <= y <= REGION[3]
        blocked = []
        for k in others:  # obj must block the goal of some object k
            goal_k = np.asarray(cur.points[k]) + (_centroids(aligned) - _centroids(cur))[k] * [1, 1, 0]
            probs = np.asarray(_collides(params["collision"], goal_k, np.asarray(cur.points)[[obj]]))
            blocked.append(probs[0] > eps)
        assert any(blocked)
    assert sum(moves.values()) > 0


def test_random_baseline_search(params):
    current, target, _ = make_scene(2, at_goal=(0,))
    free_net = with_collision_bias(params, -100.0)
    result = plan_baseline("random", free_net, current, target, jax.random.key(1), CONFIG)
    check_invariants(result, current, BASE)
    assert float(result.predicted_error) < 1e-5  # some rollout put every object at its goal
    obj = int(result.object)
    assert obj in (1, 2)
    want = _centroids(target)[obj] - _centroids(current)[obj]
    np.testing.assert_allclose(np.asarray(result.delta)[:2], want[:2], atol=1e-6)
    scenes = [make_scene(s) for s in (2, 4)]
    stack = lambda i: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[s[i] for s in scenes])
    keys = jax.random.split(jax.random.key(9), 2)
    batch = plan_baseline_batch("random", free_net, stack(0), stack(1), keys, CONFIG)
    for m, (cur, tgt, _) in enumerate(scenes):
        one = plan_baseline("random", free_net, cur, tgt, keys[m], CONFIG)
        for x, y in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(one)):
            np.testing.assert_allclose(np.asarray(x)[m], np.asarray(y), rtol=1e-5, atol=1e-6)


def test_baseline_rejects_bad_input(params):
    current, target, _ = make_scene(0)
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="kind must be one of"):
        plan_baseline("greedy", params, current, target, key, CONFIG)
    with pytest.raises(ValueError, match="BaselineConfig"):
        plan_baseline("random", params, current, target, key, BASE)
    with pytest.raises(ValueError, match="collision"):
        plan_baseline("random", {"core": params["core"]}, current, target, key, CONFIG)
    with pytest.raises(ValueError, match="different object counts"):
        plan_baseline("random", params, current, target.replace(mask=target.mask.at[0].set(False)),
                      key, CONFIG)
    with pytest.raises(ValueError, match="BaselineConfig.storage_margin"):
        BaselineConfig(storage_margin=-0.1)
    plan_baseline("heuristic", {"collision": params["collision"]}, current, target, key, CONFIG)


@pytest.mark.parametrize("kind", ["heuristic", "random"])
def test_single_is_the_batch_program_on_a_batch_of_one(params, kind):
    current, target, _ = make_scene(2, count=3, shuffle=True)
    key = jax.random.key(4)
    one = plan_baseline(kind, params, current, target, key, CONFIG)
    batch = jax.tree_util.tree_map(lambda x: x[None], (current, target))
    rows = plan_baseline_batch(kind, params, *batch, key[None], CONFIG)
    for x, y in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(rows)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[0])
