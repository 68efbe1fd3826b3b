"""Tests of object alignment: descriptor invariance and Hungarian recovery of a shuffle."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax.alignment import align, assignment_cost, object_features
from nerp_jax.types import Observation, make_observation

N, P = 6, 64


def _objects(rng, n):
    """Distinct boxes of random size and colour: points f64[n,P,3], colors f64[n,P,3]."""
    size = rng.uniform(0.03, 0.12, (n, 1, 3))
    points = rng.uniform(-1, 1, (n, P, 3)) * size
    points[..., 2] = np.abs(points[..., 2])
    base = rng.uniform(0.1, 0.9, (n, 1, 3))
    colors = np.clip(base + rng.normal(0, 0.03, (n, P, 3)), 0, 1)
    return points, colors


def _noisy_translated(rng, points, colors):
    """Same objects, moved on the table, resampled order, with depth and colour noise."""
    shift = rng.uniform(-0.4, 0.4, (points.shape[0], 1, 3))
    shift[..., 2] = 0.0
    order = np.stack([rng.permutation(P) for _ in range(points.shape[0])])
    pts = np.take_along_axis(points, order[..., None], 1) + shift + rng.normal(0, 0.002, points.shape)
    cols = np.clip(np.take_along_axis(colors, order[..., None], 1) + rng.normal(0, 0.01, colors.shape), 0, 1)
    return pts, cols


@pytest.fixture(scope="module")
def align_jit():
    return jax.jit(align)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_align_recovers_random_permutation(align_jit, seed):
    rng = np.random.default_rng(seed)
    num_valid = N - seed % 3  # some scenes have padding slots at the end
    mask = np.arange(N) < num_valid
    points, colors = _objects(rng, N)
    current = make_observation(points, colors, mask)
    tgt_points, tgt_colors = _noisy_translated(rng, points, colors)
    shuffle = np.concatenate([rng.permutation(num_valid), np.arange(num_valid, N)])
    # target slot j holds current object shuffle[j]
    target = make_observation(tgt_points[shuffle], tgt_colors[shuffle], mask[shuffle])
    perm = np.asarray(align_jit(current, target))
    assert perm.dtype == np.int32 and sorted(perm.tolist()) == list(range(N))
    np.testing.assert_array_equal(shuffle[perm][:num_valid], np.arange(num_valid))
    aligned = target.permute(jnp.asarray(perm))
    np.testing.assert_array_equal(np.asarray(aligned.mask), mask)


def test_align_uses_geometry_when_colours_agree(align_jit):
    rng = np.random.default_rng(11)
    points, _ = _objects(rng, N)
    grey = np.full_like(points, 0.5)
    current = make_observation(points, grey)
    tgt_points, _ = _noisy_translated(rng, points, grey)
    shuffle = rng.permutation(N)
    target = make_observation(tgt_points[shuffle], grey)
    perm = np.asarray(align_jit(current, target))
    np.testing.assert_array_equal(shuffle[perm], np.arange(N))


def test_padding_matched_to_padding_with_interleaved_slots(align_jit):
    rng = np.random.default_rng(7)
    points, colors = _objects(rng, N)
    cur_mask = np.array([True, False, True, True, False, True])
    tgt_mask = np.array([False, True, True, True, True, False])
    current = make_observation(points, colors, cur_mask)
    # target slots 1..4 hold current objects 5, 0, 3, 2
    order = np.array([1, 5, 0, 3, 2, 4])
    tp, tc = _noisy_translated(rng, points, colors)
    target = make_observation(tp[order], tc[order], tgt_mask)
    perm = np.asarray(align_jit(current, target))
    assert perm[0] == 2 and perm[2] == 4 and perm[3] == 3 and perm[5] == 1
    assert set(perm[~cur_mask].tolist()) == {0, 5}


def test_features_translation_invariant_and_padding_zero():
    rng = np.random.default_rng(8)
    points, colors = _objects(rng, 3)
    mask = np.array([True, True, False])
    obs = make_observation(points, colors, mask)
    moved = make_observation(points + np.array([0.3, -0.2, 0.0]), colors, mask)
    f, g = np.asarray(object_features(obs)), np.asarray(object_features(moved))
    np.testing.assert_allclose(f, g, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(f[2], 0.0)
    np.testing.assert_allclose(f[:2, :3], colors[:2].mean(axis=1), rtol=1e-5)
    std = np.sort(np.sqrt(np.linalg.eigvalsh(np.stack([np.cov(p.T, bias=True) for p in points[:2]]))), 1)
    np.testing.assert_allclose(f[:2, 12:15], std / 0.1, rtol=1e-3, atol=1e-4)


def test_custom_feature_fn_and_vmap():
    rng = np.random.default_rng(9)
    points, colors = _objects(rng, N)
    current = make_observation(points, colors)
    shuffle = rng.permutation(N)
    target = make_observation(points[shuffle] + 0.1, colors[shuffle])
    by_colour = lambda obs: obs.colors.mean(axis=1)
    perm = np.asarray(jax.jit(align, static_argnums=2)(current, target, by_colour))
    np.testing.assert_array_equal(shuffle[perm], np.arange(N))
    stack = lambda o: jax.tree.map(lambda x: jnp.stack([x, x]), o)
    batched = jax.jit(jax.vmap(align))(stack(current), stack(target))
    np.testing.assert_array_equal(np.asarray(batched[0]), shuffle.argsort())


def test_assignment_cost_padding_rules():
    d = jnp.array([[0.1, 0.5], [0.2, 0.3]])
    cost = np.asarray(assignment_cost(d, jnp.array([True, False]), jnp.array([True, False])))
    assert cost[0, 0] == pytest.approx(0.1) and cost[1, 1] == 0.0
    assert cost[0, 1] > 2 * 0.1 and cost[1, 0] > 2 * 0.1


def test_align_rejects_bad_input():
    rng = np.random.default_rng(10)
    points, colors = _objects(rng, N)
    obs = make_observation(points, colors)
    with pytest.raises(ValueError, match="same number of slots"):
        align(obs, make_observation(points[:4], colors[:4]))
    with pytest.raises(ValueError, match="feature_fn"):
        align(obs, obs, lambda o: o.colors)
    with pytest.raises(ValueError, match="callable"):
        align(obs, obs, 3)
    with pytest.raises(ValueError, match="colors"):
        align(Observation(obs.points, obs.colors[:, :3], obs.mask), obs)
