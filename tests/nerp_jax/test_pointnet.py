"""Tests of farthest point sampling, ball query and set abstraction against numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax.pointnet import (
    GlobalSetAbstraction,
    SetAbstraction,
    ball_query,
    ball_query_graph,
    farthest_point_sampling,
)


def numpy_fps(points, num_samples):
    """Brute force: every step recomputes all distances to all chosen samples."""
    chosen = [0]
    for _ in range(1, num_samples):
        d = np.array([[np.sum((p - points[c]) ** 2) for c in chosen] for p in points])
        chosen.append(int(np.argmax(d.min(axis=1))))
    return np.array(chosen)


def numpy_ball_query(points, centroids, radius, k):
    out = []
    for c in centroids:
        inside = [j for j, p in enumerate(points) if np.sum((p - c) ** 2) <= radius**2]
        out.append(inside[:k])
    return out


@pytest.fixture(scope="module")
def fps_jit():
    return jax.jit(farthest_point_sampling, static_argnums=1)


@pytest.fixture(scope="module")
def ball_jit():
    return jax.jit(ball_query, static_argnums=(2, 3))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fps_matches_brute_force(fps_jit, seed):
    pts = np.random.default_rng(seed).normal(size=(40, 3)).astype(np.float32)
    idx = np.asarray(fps_jit(jnp.asarray(pts), 12))
    np.testing.assert_array_equal(idx, numpy_fps(pts, 12))
    assert len(set(idx.tolist())) == 12


def test_fps_vmaps(fps_jit):
    pts = np.random.default_rng(3).normal(size=(4, 40, 3)).astype(np.float32)
    batched = jax.jit(jax.vmap(lambda p: farthest_point_sampling(p, 12)))(jnp.asarray(pts))
    for b in range(4):
        np.testing.assert_array_equal(np.asarray(batched[b]), numpy_fps(pts[b], 12))


@pytest.mark.parametrize("k", [4, 64])
def test_ball_query_matches_brute_force(ball_jit, k):
    rng = np.random.default_rng(4)
    pts = rng.uniform(-1, 1, size=(40, 3)).astype(np.float32)
    centroids = np.concatenate([pts[:5], rng.uniform(-1, 1, (3, 3)), [[5.0, 5.0, 5.0]]]).astype(np.float32)
    radius = 0.6
    idx, valid = ball_jit(jnp.asarray(pts), jnp.asarray(centroids), radius, k)
    idx, valid = np.asarray(idx), np.asarray(valid)
    assert idx.shape == valid.shape == (len(centroids), k)
    reference = numpy_ball_query(pts, centroids, radius, k)
    for s, expected in enumerate(reference):
        found = idx[s][valid[s]].tolist()
        assert found == expected
        assert len(found) <= k
        dist = np.linalg.norm(pts[found] - centroids[s], axis=1)
        assert np.all(dist <= radius + 1e-6)
        # Invalid slots repeat the first neighbour (or 0 when there is none): in range.
        filler = expected[0] if expected else 0
        assert np.all(idx[s][~valid[s]] == filler)
    assert not valid[-1].any()  # the far centroid has no neighbour
    assert valid[0].sum() == min(k, len(reference[0]))


def test_ball_query_rejects_bad_input():
    pts = jnp.zeros((5, 3))
    with pytest.raises(ValueError, match="radius"):
        ball_query(pts, pts, 0.0, 2)
    with pytest.raises(ValueError, match="max_neighbours"):
        ball_query(pts, pts, 0.1, 0)
    with pytest.raises(ValueError, match="centroids"):
        ball_query(pts, jnp.zeros((5, 2)), 0.1, 2)
    with pytest.raises(ValueError, match="num_samples"):
        farthest_point_sampling(pts, 6)
    with pytest.raises(ValueError, match="points"):
        farthest_point_sampling(jnp.zeros((5,)), 2)


def _numpy_mlp(params, x):
    for i in range(len(params)):
        layer = params[f"dense_{i}"]
        x = np.maximum(x @ np.asarray(layer["kernel"]) + np.asarray(layer["bias"]), 0.0)
    return x


def test_set_abstraction_matches_numpy():
    rng = np.random.default_rng(5)
    pos = rng.uniform(-1, 1, (24, 3)).astype(np.float32)
    feats = rng.normal(size=(24, 2)).astype(np.float32)
    sa = SetAbstraction(ratio=0.5, radius=0.7, max_neighbours=5, widths=(6, 4))
    params = jax.jit(sa.init)(jax.random.PRNGKey(0), pos, feats)
    params = jax.tree.map(lambda x: x + 0.1, params)
    centres, pooled = jax.jit(sa.apply)(params, pos, feats)
    centre_idx = numpy_fps(pos, 12)
    np.testing.assert_allclose(np.asarray(centres), pos[centre_idx])
    p = params["params"]
    w_feat, bias = np.asarray(p["input_features"]["kernel"]), np.asarray(p["input_features"]["bias"])
    w_pos = np.asarray(p["input_offset"]["kernel"])
    for s, group in enumerate(numpy_ball_query(pos, pos[centre_idx], 0.7, 5)):
        # Dense + ReLU on [features_j, pos_j - pos_c], then the rest of the MLP, max pool.
        x = np.concatenate([feats[group], pos[group] - pos[centre_idx[s]]], axis=1)
        first = np.maximum(x @ np.concatenate([w_feat, w_pos]) + bias, 0.0)
        np.testing.assert_allclose(np.asarray(pooled[s]), _numpy_mlp(p["mlp"], first).max(0),
                                   rtol=1e-5, atol=1e-5)

    gsa = GlobalSetAbstraction(widths=(5, 3))
    gparams = jax.jit(gsa.init)(jax.random.PRNGKey(1), pos, feats)
    out = gsa.apply(gparams, pos, feats)
    expected = _numpy_mlp(gparams["params"]["mlp"], np.concatenate([feats, pos], 1)).max(0)
    np.testing.assert_allclose(np.asarray(out), expected, rtol=1e-5, atol=1e-5)


def test_ball_query_graph_is_the_groups():
    rng = np.random.default_rng(8)
    pts = jnp.asarray(rng.uniform(-1, 1, (20, 3)), jnp.float32)
    centres = pts[:6]
    idx, valid = ball_query(pts, centres, 0.6, 4)
    graph = ball_query_graph(pts, centres, 0.6, 4)
    np.testing.assert_array_equal(np.asarray(graph.senders), np.asarray(idx).reshape(-1))
    np.testing.assert_array_equal(np.asarray(graph.receivers), np.repeat(np.arange(20, 26), 4))
    np.testing.assert_array_equal(np.asarray(graph.edges["mask"]), np.asarray(valid).reshape(-1))
    np.testing.assert_array_equal(np.asarray(graph.nodes["position"]),
                                  np.concatenate([pts, centres]))


@pytest.mark.parametrize("radius", [0.05, 0.5, 3.0])  # balls of one point, some, all full
def test_dense_and_segment_aggregation_equal(radius):
    rng = np.random.default_rng(9)
    pos = jnp.asarray(rng.uniform(-1, 1, (32, 3)), jnp.float32)
    feats = jnp.asarray(rng.normal(size=(32, 4)), jnp.float32)
    layers = {agg: SetAbstraction(0.5, radius, 6, (8, 5), aggregation=agg)
              for agg in ("dense", "segment")}
    params = layers["dense"].init(jax.random.PRNGKey(2), pos, feats)
    params = jax.tree.map(lambda x: x - 0.1, params)  # negative biases: some all-zero balls
    out = {agg: jax.jit(layer.apply)(params, pos, feats) for agg, layer in layers.items()}
    np.testing.assert_array_equal(np.asarray(out["dense"][0]), np.asarray(out["segment"][0]))
    np.testing.assert_allclose(np.asarray(out["dense"][1]), np.asarray(out["segment"][1]),
                               rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="aggregation"):
        SetAbstraction(0.5, radius, 6, (8, 5), aggregation="mean").apply(params, pos, feats)
