"""Tests of the aligned scene graph (node features, jraph graphs of the k-set levels)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax.graph import (fully_connected_edges, max_message_passing, node_features,
                            scene_graph, scene_graph_from_nodes)
from nerp_jax.kgnn import level_faces, member_max, neighbour_max
from nerp_jax.types import TOP_BAND_M, cloud_centroids, make_observation


def _observations(seed, n=4, p=8, mask=None):
    rng = np.random.default_rng(seed)
    cur = rng.uniform(-0.3, 0.3, (n, p, 3)) + rng.uniform(0, 1, (n, 1, 3))
    tgt = rng.uniform(-0.3, 0.3, (n, p, 3)) + rng.uniform(0, 1, (n, 1, 3))
    return make_observation(cur, mask=mask), make_observation(tgt, mask=mask), cur, tgt


def test_fully_connected_edges_brute_force():
    senders, receivers = fully_connected_edges(4)
    pairs = sorted(zip(senders.tolist(), receivers.tolist()))
    assert pairs == sorted((s, r) for s in range(4) for r in range(4) if s != r)
    assert fully_connected_edges(1)[0].shape == (0,)
    with pytest.raises(ValueError, match="num_nodes"):
        fully_connected_edges(0)


def top_surface_centroids(points: np.ndarray, band: float = TOP_BAND_M) -> np.ndarray:
    """Reference of cloud_centroids, one object at a time: top-surface x, y; mean z."""
    out = []
    for cloud in np.asarray(points, np.float64):
        top = cloud[cloud[:, 2] >= cloud[:, 2].max() - band]
        out.append([top[:, 0].mean(), top[:, 1].mean(), cloud[:, 2].mean()])
    return np.array(out)


def test_cloud_centroids_match_reference_and_batch():
    rng = np.random.default_rng(7)
    points = rng.uniform(0, 0.05, (3, 4, 32, 3)).astype(np.float32)
    points[..., :5, 2] = 0.06  # a flat top of five points per object
    mask = np.array([[True, True, False, True]] * 3)
    got = np.asarray(jax.jit(cloud_centroids)(points, mask))
    for b in range(3):
        want = top_surface_centroids(points[b])
        want[~mask[b]] = 0.0
        np.testing.assert_allclose(got[b], want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got[0, 0, :2], points[0, 0, :5, :2].mean(0), rtol=1e-5)
    # a translated cloud's reference point moves by the same translation
    shift = np.array([0.1, -0.2, 0.0], np.float32)
    moved = np.asarray(cloud_centroids(points[0] + shift, mask[0]))
    np.testing.assert_allclose(moved[mask[0]], got[0][mask[0]] + shift, atol=1e-6)


def test_node_features_are_centroids_and_padding_zero():
    mask = np.array([True, False, True, True])
    cur_obs, tgt_obs, cur, tgt = _observations(0, mask=mask)
    feats = np.asarray(jax.jit(node_features)(cur_obs, tgt_obs))
    expected = np.concatenate([top_surface_centroids(cur), top_surface_centroids(tgt)], axis=1)
    expected[~mask] = 0.0
    np.testing.assert_allclose(feats, expected, rtol=1e-5, atol=1e-6)


def test_scene_graph_masks_and_vmap():
    mask = np.array([True, True, False, True])
    cur_obs, tgt_obs, _, _ = _observations(1, mask=mask)
    graph = jax.jit(scene_graph)(cur_obs, tgt_obs).objects
    assert graph.nodes["features"].shape == (4, 6)
    assert graph.senders.shape == graph.receivers.shape == (12,)
    assert int(graph.n_node[0]) == 4 and int(graph.n_edge[0]) == 12
    s, r = np.asarray(graph.senders), np.asarray(graph.receivers)
    np.testing.assert_array_equal(np.asarray(graph.edges["mask"]), mask[s] & mask[r])
    np.testing.assert_array_equal(np.asarray(graph.nodes["mask"]), mask)
    batched = jax.vmap(node_features)(
        jax.tree.map(lambda x: jnp.stack([x, x]), cur_obs),
        jax.tree.map(lambda x: jnp.stack([x, x]), tgt_obs),
    )
    np.testing.assert_allclose(np.asarray(batched[1]), np.asarray(graph.nodes["features"]))


def test_graph_rejects_bad_input():
    cur_obs, tgt_obs, _, _ = _observations(2)
    other, _, _, _ = _observations(3, n=5)
    with pytest.raises(ValueError, match="same number of slots"):
        node_features(cur_obs, other)
    with pytest.raises(ValueError, match="current.mask"):
        node_features(cur_obs.replace(mask=jnp.ones(4)), tgt_obs)
    with pytest.raises(ValueError, match="target.points"):
        scene_graph(cur_obs, tgt_obs.replace(points=jnp.zeros((4, 8, 2))))
    with pytest.raises(ValueError, match="Observation"):
        node_features(np.zeros((4, 8, 3)), tgt_obs)


def test_kset_levels_brute_force():
    n = 5
    mask = np.array([True, False, True, True, True])
    features = np.random.default_rng(4).normal(size=(n, 6)).astype(np.float32)
    graph = jax.jit(scene_graph_from_nodes)(features, mask)
    for level, k in ((graph.pairs, 2), (graph.triples, 3)):
        sets = list(itertools.combinations(range(n), k))
        members = np.asarray(level.nodes["members"])
        assert [tuple(m) for m in members] == sets
        np.testing.assert_array_equal(np.asarray(level.nodes["mask"]),
                                      [all(mask[list(s)]) for s in sets])
        s, r = np.asarray(level.senders), np.asarray(level.receivers)
        want = sorted((a, b) for b in range(len(sets)) for a in range(len(sets))
                      if a != b and len(set(sets[a]) & set(sets[b])) == k - 1)
        assert sorted(zip(s.tolist(), r.tolist())) == want
        assert np.all(np.diff(r) >= 0)  # grouped by receiver
        valid = np.asarray(level.nodes["mask"])
        np.testing.assert_array_equal(np.asarray(level.edges["mask"]), valid[s] & valid[r])
        assert int(level.n_node[0]) == len(sets) and int(level.n_edge[0]) == len(s)
    pair_id = {p: i for i, p in enumerate(itertools.combinations(range(n), 2))}
    subsets = np.asarray(graph.triples.nodes["subsets"])
    for t, row in zip(itertools.combinations(range(n), 3), subsets):
        assert sorted(row.tolist()) == sorted(pair_id[q] for q in itertools.combinations(t, 2))
    np.testing.assert_array_equal(np.asarray(graph.objects.nodes["features"])[~mask], 0.0)
    assert graph.num_slots == n


def test_max_message_passing_brute_force():
    senders, receivers = fully_connected_edges(4)
    valid = np.array([True, True, False, True])
    graph = scene_graph_from_nodes(np.zeros((4, 6), np.float32), valid).objects
    values = np.random.default_rng(5).normal(size=(4, 3)).astype(np.float32)
    pooled = np.asarray(jax.jit(max_message_passing)(graph, values))
    for r in range(4):
        incoming = [values[s] for s in range(4) if s != r and valid[s] and valid[r]]
        np.testing.assert_allclose(pooled[r], np.max(incoming, 0) if incoming else 0.0)
    # a single slot has no edges at all
    lone = scene_graph_from_nodes(np.zeros((1, 6), np.float32), np.ones(1, bool)).objects
    np.testing.assert_array_equal(np.asarray(max_message_passing(lone, values[:1])), 0.0)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_face_aggregation_matches_segment_max_with_padding(n):
    """Every level's neighbour max and the member maxes: "faces" == "segment" == brute force,
    forward and gradient, on random graphs with padding and tied values."""
    rng = np.random.default_rng(n)
    mask = rng.uniform(size=n) < 0.7
    graph = scene_graph_from_nodes(rng.normal(size=(n, 6)).astype(np.float32), mask)
    for level in (graph.objects, graph.pairs, graph.triples):
        m = level.nodes["mask"].shape[0]
        values = rng.normal(size=(m, 3)).astype(np.float32)
        values[: m // 2, 0] = 1.0  # ties
        results = {agg: jax.jit(neighbour_max, static_argnums=(2, 3))(level, values, n, agg)
                   for agg in ("faces", "segment")}
        valid = np.asarray(level.nodes["mask"])
        sets = np.asarray(level.nodes["members"]) if "members" in level.nodes else np.arange(m)[:, None]
        k = sets.shape[1]
        for r in range(m):
            near = [values[s] for s in range(m) if s != r and valid[s] and valid[r]
                    and len(set(sets[s]) & set(sets[r])) == k - 1]
            np.testing.assert_array_equal(results["faces"][r], np.max(near, 0) if near else 0.0)
        np.testing.assert_array_equal(results["faces"], results["segment"])
        distinct = jnp.asarray(values + rng.normal(size=values.shape).astype(np.float32))
        grads = {agg: jax.grad(lambda v: jnp.sum(jnp.sin(neighbour_max(level, v, n, agg))))(
            distinct) for agg in ("faces", "segment")}
        np.testing.assert_allclose(grads["faces"], grads["segment"], atol=1e-6)
        if "members" in level.nodes:
            np.testing.assert_array_equal(member_max(level, values, n, "faces"),
                                          member_max(level, values, n, "segment"))


def test_level_faces_tables():
    holding, faces = level_faces(5, 3)
    triples = list(itertools.combinations(range(5), 3))
    pairs = list(itertools.combinations(range(5), 2))
    for f, row in zip(pairs, holding):
        assert sorted(row.tolist()) == [i for i, t in enumerate(triples) if set(f) <= set(t)]
    for t, row in zip(triples, faces):
        assert sorted(pairs[i] for i in row) == list(itertools.combinations(t, 2))
    with pytest.raises(ValueError, match="aggregation"):
        neighbour_max(scene_graph_from_nodes(np.zeros((3, 6), np.float32),
                                             np.ones(3, bool)).pairs, jnp.zeros((3, 2)), 3, "x")
