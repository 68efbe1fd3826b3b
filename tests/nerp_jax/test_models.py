"""Tests of NeRPCore (f_Theta, h_Phi, pi_Omega, r_Psi), CollisionNet and init_params."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.models import CollisionNet, ModelConfig, NeRPCore, init_params, normalize_pair_cloud
from tests.jaxprs import dot_generals

SMALL = ModelConfig(
    hidden=16,
    max_objects=5,
    collision_points=16,
    ball_query_k=8,
    sa1_widths=(8, 8, 16),
    sa2_widths=(16, 16),
    global_widths=(16, 32),
    collision_fc_widths=(16, 8),
)
N = 5


def random_nodes(seed, n=N):
    rng = np.random.default_rng(seed)
    now = rng.uniform([0.3, -0.4, 0.0], [0.8, 0.4, 0.0], size=(n, 3))
    tgt = rng.uniform([0.3, -0.4, 0.0], [0.8, 0.4, 0.0], size=(n, 3))
    now[:, 2] = tgt[:, 2] = 0.05
    return jnp.asarray(np.concatenate([now, tgt], axis=1), jnp.float32)


@pytest.fixture(scope="module")
def all_params():
    params = init_params(jax.random.PRNGKey(0), SMALL)
    # Non-zero biases so that empty aggregations and zero inputs are not trivially 0.
    return jax.tree.map(lambda x: x + 0.05, params)


@pytest.fixture(scope="module")
def core(all_params):
    model = NeRPCore(SMALL)
    params = all_params
    encode = jax.jit(lambda p, nodes, mask: model.apply(
        p, scene_graph_from_nodes(nodes, mask), method=model.encode).nodes["embedding"])
    return model, params, encode


def test_shapes_ranges_and_padding_zero(core):
    model, params, encode = core
    nodes = random_nodes(1)
    mask = jnp.array([True, True, False, True, True])
    out = jax.jit(lambda p, x, m: model.apply(p, scene_graph_from_nodes(x, m)))(
        params["core"], nodes, mask).nodes
    out["z"] = out.pop("embedding")
    np.testing.assert_array_equal(np.asarray(out.pop("mask")), np.asarray(mask))
    np.testing.assert_array_equal(np.asarray(out.pop("features")),
                                  np.where(np.asarray(mask)[:, None], np.asarray(nodes), 0.0))
    assert out["z"].shape == (N, SMALL.hidden)
    assert out["select_logits"].shape == (N,)
    assert out["delta"].shape == (N, 3)
    assert out["goal_logits"].shape == (N,)
    for value in out.values():
        assert bool(jnp.all(jnp.isfinite(value)))
    assert bool(jnp.all(out["z"] >= 0.0))
    np.testing.assert_array_equal(np.asarray(out["z"][2]), 0.0)
    assert float(jnp.abs(out["z"][0]).sum()) > 0.0
    probs = jax.nn.sigmoid(out["select_logits"])
    assert bool(jnp.all((probs > 0) & (probs < 1)))


def _numpy_layer(layer_params, h, valid, neighbours):
    """relu(h W1 + b + max_{valid neighbours} h W2), brute force."""
    own = h @ np.asarray(layer_params["self"]["kernel"]) + np.asarray(layer_params["self"]["bias"])
    msg = h @ np.asarray(layer_params["neighbour"]["kernel"])
    out = np.zeros_like(own)
    for s in range(h.shape[0]):
        if not valid[s]:
            continue
        nbr = [t for t in neighbours[s] if valid[t]]
        pooled = msg[nbr].max(axis=0) if nbr else 0.0
        out[s] = np.maximum(own[s] + pooled, 0.0)
    return out


def _numpy_encoder(params, nodes, mask):
    """Reference 1-2-3-GNN written with explicit loops over sets (see KGNNEncoder)."""
    p = params["params"]["encoder"]
    nodes = np.where(mask[:, None], np.asarray(nodes, np.float64), 0.0)
    n = nodes.shape[0]
    sets = {k: list(itertools.combinations(range(n), k)) for k in (1, 2, 3)}
    nbrs = {
        k: [[t for t, other in enumerate(sets[k]) if len(set(s) & set(other)) == k - 1]
            for s in sets[k]]
        for k in (1, 2, 3)
    }
    h1 = nodes
    for layer in range(SMALL.gnn_layers_per_level):
        h1 = _numpy_layer(p[f"node_{layer}"], h1, mask, nbrs[1])
    now, tgt = nodes[:, :3], nodes[:, 3:]
    pair_valid = np.array([mask[a] and mask[b] for a, b in sets[2]])
    geom, x2 = [], []
    for a, b in sets[2]:
        d_now, d_tgt = np.abs(now[a] - now[b]), np.abs(tgt[a] - tgt[b])
        c1, c2 = np.linalg.norm(now[a] - tgt[b]), np.linalg.norm(now[b] - tgt[a])
        g = np.concatenate([d_now, d_tgt, [np.linalg.norm(d_now), np.linalg.norm(d_tgt),
                                           min(c1, c2), max(c1, c2)]])
        geom.append(g)
        x2.append(np.concatenate([np.maximum(h1[a], h1[b]), (h1[a] + h1[b]) / 2, g]))
    h2 = np.where(pair_valid[:, None], np.array(x2), 0.0)
    for layer in range(SMALL.gnn_layers_per_level):
        h2 = _numpy_layer(p[f"pair_{layer}"], h2, pair_valid, nbrs[2])
    pair_id = {s: i for i, s in enumerate(sets[2])}
    triple_valid = np.array([all(mask[list(t)]) for t in sets[3]])
    x3 = []
    for t in sets[3]:
        sub = [pair_id[q] for q in itertools.combinations(t, 2)]
        d_now = np.sort([geom[i][6] for i in sub])
        d_tgt = np.sort([geom[i][7] for i in sub])
        x3.append(np.concatenate([h2[sub].max(0), h2[sub].mean(0), d_now, d_tgt]))
    h3 = np.where(triple_valid[:, None], np.array(x3), 0.0)
    for layer in range(SMALL.gnn_layers_per_level):
        h3 = _numpy_layer(p[f"triple_{layer}"], h3, triple_valid, nbrs[3])
    z = np.zeros((n, SMALL.hidden))
    for i in range(n):
        if not mask[i]:
            continue
        from2 = [h2[j] for j, s in enumerate(sets[2]) if i in s and pair_valid[j]]
        from3 = [h3[j] for j, s in enumerate(sets[3]) if i in s and triple_valid[j]]
        r = np.concatenate([h1[i], np.max(from2, 0) if from2 else np.zeros(SMALL.hidden),
                            np.max(from3, 0) if from3 else np.zeros(SMALL.hidden)])
        z[i] = np.maximum(r @ np.asarray(p["readout"]["kernel"]) + np.asarray(p["readout"]["bias"]), 0)
    return z


@pytest.mark.parametrize("mask", [[True] * 5, [True, False, True, True, False], [False, True, False, False, False]])
def test_encoder_matches_numpy_reference(core, mask):
    _, params, encode = core
    nodes = random_nodes(2)
    mask = np.array(mask)
    z = encode(params["core"], nodes, jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(z), _numpy_encoder(params["core"], nodes, mask),
                               rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("n", [3, pytest.param(7, marks=pytest.mark.slow)])  # 7: the slow tier
def test_face_and_segment_encoders_agree(all_params, n):
    """The fast encoder equals the segment_max one on random padded scenes (values and
    grads), one scene or a batch of them."""
    rng = np.random.default_rng(n)
    nodes, mask = random_nodes(n, n), jnp.asarray(rng.uniform(size=n) < 0.7)

    def encode(aggregation, params):
        graph = scene_graph_from_nodes(nodes, mask)
        return NeRPCore(SMALL, aggregation=aggregation).apply(
            params, graph, method="encode").nodes["embedding"]

    params = all_params["core"]
    np.testing.assert_allclose(encode("faces", params), encode("segment", params),
                               rtol=1e-6, atol=1e-6)
    grads = [jax.grad(lambda p: jnp.sum(jnp.tanh(encode(a, p))))(params)
             for a in ("faces", "segment")]
    # The two sum in different orders, and tanh of z ~ 1e3 amplifies rounding: compare on
    # each leaf's scale (in float64 they agree to 1e-12).
    jax.tree.map(lambda a, b: np.testing.assert_allclose(
        a, b, rtol=1e-4, atol=1e-3 * float(np.abs(b).max()) + 1e-6), *grads)
    batch = jax.vmap(scene_graph_from_nodes)(jnp.stack([nodes, nodes[::-1]]),
                                             jnp.stack([mask, mask[::-1]]))
    batched = NeRPCore(SMALL).apply(params, batch, method="encode").nodes["embedding"]
    np.testing.assert_allclose(batched[0], encode("segment", params), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(batched[1], encode("segment", params)[::-1], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="aggregation 'segment' encodes one scene"):
        NeRPCore(SMALL, aggregation="segment").apply(params, batch, method="encode")
    with pytest.raises(ValueError, match="aggregation"):
        encode("scatter", params)


def test_permutation_equivariance(core):
    model, params, encode = core
    nodes = random_nodes(3)
    mask = jnp.array([True, True, True, False, True])
    perm = jnp.array([3, 0, 4, 2, 1])
    z = encode(params["core"], nodes, mask)
    z_perm = encode(params["core"], nodes[perm], mask[perm])
    np.testing.assert_allclose(np.asarray(z_perm), np.asarray(z[perm]), rtol=1e-5, atol=1e-6)
    select = lambda zz: model.apply(params["core"], zz, method=model.select_logits)
    np.testing.assert_allclose(np.asarray(select(z_perm)), np.asarray(select(z)[perm]),
                               rtol=1e-5, atol=1e-6)


def test_padding_never_changes_valid_outputs(core):
    _, params, encode = core
    compact = random_nodes(4, n=3)
    z_compact = encode(params["core"], compact, jnp.ones(3, bool))
    garbage = jnp.asarray(np.random.default_rng(0).normal(size=(2, 6)) * 50.0, jnp.float32)
    padded = jnp.stack([compact[0], garbage[0], compact[1], garbage[1], compact[2]])
    mask = jnp.array([True, False, True, False, True])
    z_padded = encode(params["core"], padded, mask)
    np.testing.assert_allclose(np.asarray(z_padded[mask]), np.asarray(z_compact),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(z_padded[~mask]), 0.0)


def test_pair_and_triple_levels_reach_z(core):
    _, params, encode = core
    nodes = random_nodes(5)
    mask = jnp.ones(N, bool)
    z = encode(params["core"], nodes, mask)
    for level in ("pair", "triple"):
        ablated = jax.tree_util.tree_map_with_path(
            lambda path, x: jnp.zeros_like(x) if level in jax.tree_util.keystr(path) else x,
            params["core"],
        )
        z_ablated = encode(ablated, nodes, mask)
        assert float(jnp.max(jnp.abs(z_ablated - z))) > 1e-3, level


def test_gradients_finite_with_padding(core):
    model, params, _ = core
    nodes = random_nodes(6)
    mask = jnp.array([True, False, True, False, False])

    def loss(p):
        out = model.apply(p, scene_graph_from_nodes(nodes, mask)).nodes
        return jnp.sum(out["select_logits"] ** 2) + jnp.sum(out["delta"] ** 2)

    grads = jax.jit(jax.grad(loss))(params["core"])
    leaves = jax.tree.leaves(grads)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
    assert sum(float(jnp.abs(g).sum()) for g in leaves) > 0.0


def test_dropout_keys(core):
    model, params, encode = core
    z = encode(params["core"], random_nodes(7), jnp.ones(N, bool))
    z_rep = jnp.broadcast_to(z[1], (8, SMALL.hidden))
    propose = jax.jit(
        lambda p, zz, key, det: model.apply(p, zz, det, method=model.propose, rngs={"dropout": key}),
        static_argnums=3,
    )
    k1, k2 = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    off_1, off_2 = propose(params["core"], z_rep, k1, True), propose(params["core"], z_rep, k2, True)
    np.testing.assert_array_equal(np.asarray(off_1), np.asarray(off_2))
    np.testing.assert_array_equal(np.asarray(off_1), np.asarray(off_1[:1]).repeat(8, 0))
    on_1, on_2 = propose(params["core"], z_rep, k1, False), propose(params["core"], z_rep, k1, False)
    np.testing.assert_array_equal(np.asarray(on_1), np.asarray(on_2))
    on_3 = propose(params["core"], z_rep, k2, False)
    assert float(jnp.max(jnp.abs(on_1 - on_3))) > 1e-6
    assert len({tuple(np.round(np.asarray(r), 7)) for r in on_1}) > 1  # replicas differ
    assert on_1.shape == (8, 3)


def test_goal_logits_broadcast_and_vmap(core):
    model, params, encode = core
    z = encode(params["core"], random_nodes(8), jnp.ones(N, bool))
    deltas = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3)) * 0.1, jnp.float32)
    goal = lambda zz, dd: model.apply(params["core"], zz, dd, method=model.goal_logits)
    broadcast = goal(z[2], deltas)
    assert broadcast.shape == (4,)
    per_row = jax.vmap(goal, in_axes=(None, 0))(z[2], deltas)
    np.testing.assert_allclose(np.asarray(broadcast), np.asarray(per_row), rtol=1e-5, atol=1e-6)
    assert goal(z, deltas[:1]).shape == (N,)


def test_encode_vmaps_over_scenes(core):
    _, params, encode = core
    nodes = jnp.stack([random_nodes(s) for s in (9, 10, 11)])
    masks = jnp.array([[True] * 5, [True, True, False, False, True], [True, False, False, False, False]])
    batched = jax.jit(jax.vmap(encode, in_axes=(None, 0, 0)))(params["core"], nodes, masks)
    for b in range(3):
        np.testing.assert_allclose(np.asarray(batched[b]),
                                   np.asarray(encode(params["core"], nodes[b], masks[b])),
                                   rtol=1e-5, atol=1e-6)


def test_core_rejects_bad_input(core):
    model, params, _ = core
    p = params["core"]
    with pytest.raises(ValueError, match="nodes"):
        scene_graph_from_nodes(jnp.zeros((N, 5)), jnp.ones(N, bool))
    with pytest.raises(ValueError, match="mask"):
        scene_graph_from_nodes(jnp.zeros((N, 6)), jnp.ones(N))
    with pytest.raises(ValueError, match="mask"):
        scene_graph_from_nodes(jnp.zeros((N, 6)), jnp.ones(N + 1, bool))
    with pytest.raises(ValueError, match="SceneGraph"):
        model.apply(p, jnp.zeros((N, 6)), method=model.encode)
    with pytest.raises(ValueError, match="z"):
        model.apply(p, jnp.zeros((N, 7)), method=model.select_logits)
    with pytest.raises(ValueError, match="delta"):
        model.apply(p, jnp.zeros((N, SMALL.hidden)), jnp.zeros((N, 2)), method=model.goal_logits)
    with pytest.raises(ValueError, match="broadcast"):
        model.apply(p, jnp.zeros((N, SMALL.hidden)), jnp.zeros((N + 1, 3)), method=model.goal_logits)
    for bad in (dict(hidden=0), dict(hidden=18), dict(dropout_rate=1.0), dict(sa1_radius=0.0),
                dict(sa2_ratio=1.5), dict(sa1_widths=()), dict(sa2_widths=[16, 16])):
        with pytest.raises(ValueError, match="ModelConfig"):
            ModelConfig(**bad)
    with pytest.raises(ValueError, match="config"):
        init_params(jax.random.PRNGKey(0), {"hidden": 16})


@pytest.fixture(scope="module")
def collision(all_params):
    model = CollisionNet(SMALL)
    params = all_params["collision"]
    apply = jax.jit(lambda a, b: model.apply(params, a, b))
    return model, params, apply


def _cloud(seed, centre, size=0.05, p=32):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-size, size, (p, 3)) + np.asarray(centre), jnp.float32)


def test_collision_logit_scalar_and_similarity_invariant(collision):
    _, _, apply = collision
    a, b = _cloud(0, [0.5, 0.0, 0.05]), _cloud(1, [0.55, 0.02, 0.05])
    logit = apply(a, b)
    assert logit.shape == () and bool(jnp.isfinite(logit))
    shift, scale = jnp.array([1.0, -2.0, 0.3]), 3.0
    moved = apply(scale * a + shift, scale * b + shift)
    np.testing.assert_allclose(float(moved), float(logit), rtol=1e-4, atol=1e-5)
    far = apply(a, b + 1.0)
    assert float(jnp.abs(far - logit)) > 1e-6
    # Identical clouds (zero radius after centring) stay finite.
    assert bool(jnp.isfinite(apply(jnp.zeros((32, 3)), jnp.zeros((32, 3)))))


def test_collision_bfloat16_layers_keep_float32_geometry(collision):
    _, params, apply = collision
    bf16 = CollisionNet(SMALL, dtype=jnp.bfloat16)
    a, b = _cloud(0, [0.5, 0.0, 0.05]), _cloud(1, [0.55, 0.02, 0.05])
    dots = [tuple(str(v.aval.dtype) for v in eqn.invars) for eqn in
            dot_generals(jax.make_jaxpr(lambda x, y: bf16.apply(params, x, y))(a, b))]
    assert dots and all(d == ("bfloat16", "bfloat16") for d in dots), dots
    run = jax.jit(lambda x, y: bf16.apply(params, x, y))
    logit = run(a, b)
    assert logit.dtype == jnp.float32
    np.testing.assert_allclose(float(logit), float(apply(a, b)), atol=0.05)
    # The points stay float32 until they are normalised: 0.7 m further from the origin
    # (where bfloat16 spaces values 4 mm apart) the same pair gives the same logit.
    shift = jnp.array([0.7, -0.7, 0.0])
    np.testing.assert_allclose(float(run(a + shift, b + shift)), float(logit), atol=0.02)
    # The parameters are the float32 ones: a bfloat16 module initialises float32 params.
    init = jax.eval_shape(bf16.init, jax.random.PRNGKey(0), a, b)
    assert {str(x.dtype) for x in jax.tree_util.tree_leaves(init)} == {"float32"}


def test_normalize_pair_cloud_unit_sphere():
    pts = _cloud(2, [0.3, 0.2, 0.1], size=0.2, p=40)
    unit = np.asarray(normalize_pair_cloud(pts))
    np.testing.assert_allclose(np.linalg.norm(unit, axis=1).max(), 1.0, rtol=1e-5)
    np.testing.assert_allclose((unit.min(0) + unit.max(0)) / 2, 0.0, atol=1e-6)


def test_collision_vmap_and_key(collision):
    model, params, apply = collision
    a = jnp.stack([_cloud(s, [0.5, 0.0, 0.05]) for s in range(3)])
    b = jnp.stack([_cloud(s + 10, [0.5 + 0.05 * s, 0.0, 0.05]) for s in range(3)])
    batched = jax.jit(jax.vmap(lambda x, y: model.apply(params, x, y)))(a, b)
    assert batched.shape == (3,)
    for i in range(3):
        np.testing.assert_allclose(float(batched[i]), float(apply(a[i], b[i])), rtol=1e-5, atol=1e-6)
    keyed = jax.jit(lambda x, y, k: model.apply(params, x, y, k))
    k = jax.random.PRNGKey(5)
    # the key draws which 16 of the 32 points u_xi sees: the same key repeats the logit,
    # other keys (other subsets) change it
    first = float(keyed(a[0], b[0], k))
    assert np.isfinite(first) and float(keyed(a[0], b[0], jax.random.PRNGKey(5))) == first
    others = {float(keyed(a[0], b[0], jax.random.PRNGKey(s))) for s in range(6, 10)}
    assert others - {first}
    with pytest.raises(ValueError, match="fewer"):
        model.apply(params, a[0][:8], b[0])
    with pytest.raises(ValueError, match="points_b"):
        model.apply(params, a[0], b[0][:, :2])


def test_init_params_paper_sizes():
    config = ModelConfig()
    shapes = jax.eval_shape(lambda k: init_params(k, config), jax.random.PRNGKey(0))
    core = shapes["core"]["params"]
    assert core["encoder"]["readout"]["kernel"].shape == (3 * 512, 512)
    assert [core["selector"][f"dense_{i}"]["kernel"].shape for i in range(3)] == [
        (512, 512), (512, 256), (256, 1)]
    assert [core["proposal"][f"dense_{i}"]["kernel"].shape[1] for i in range(5)] == [
        512, 384, 256, 128, 3]
    assert core["goal"]["dense_0"]["kernel"].shape == (515, 512)
    coll = shapes["collision"]["params"]
    # First SA layers are split into a features part and a 3-D offset part: 1 + 3 = 4 inputs.
    assert coll["sa1"]["input_features"]["kernel"].shape == (1, 32)
    assert coll["sa1"]["input_offset"]["kernel"].shape == (3, 32)
    assert [coll["sa1"]["mlp"][f"dense_{i}"]["kernel"].shape for i in range(2)] == [
        (32, 32), (32, 64)]
    assert coll["sa2"]["input_features"]["kernel"].shape == (64, 128)
    assert coll["sa2"]["input_offset"]["kernel"].shape == (3, 128)
    assert coll["sa2"]["mlp"]["dense_0"]["kernel"].shape == (128, 128)
    assert coll["global_sa"]["mlp"]["dense_0"]["kernel"].shape == (128 + 3, 256)
    assert coll["global_sa"]["mlp"]["dense_1"]["kernel"].shape == (256, 512)
    assert [coll["fc"][f"dense_{i}"]["kernel"].shape for i in range(3)] == [
        (512, 256), (256, 128), (128, 1)]
