"""nerp_jax.plan against the Python-loop reference, plus invariants, ablations, batching."""

import dataclasses
import functools
import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from eval.bench.reference_plan import reference_plan
from nerp_jax import collision_check, hand_check, nerp_step, planner, search
from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.models import ModelConfig, NeRPCore, init_params
from nerp_jax.config import (NO_PACKED_TABLE_RULES, PAPER_SETTINGS, PlanConfig, Rules, Sizes,
                             StorageSettings)
from nerp_jax.planner import plan, plan_batch
from nerp_jax.types import make_observation

TINY = ModelConfig(hidden=32, dropout_rate=0.5, max_objects=4, gnn_layers_per_level=1,
                   collision_points=16, sa1_widths=(8, 8, 16), sa2_widths=(16, 16),
                   global_widths=(32, 32), collision_fc_widths=(16, 8), ball_query_k=8)
N, P, B, R = 4, 32, 4, 2
BASE = PlanConfig(model=TINY, n_rollouts=R, num_candidates=B, max_objects=6,
                  placement_radius=10.0)
# Algorithm 1's own rules, for the tests of its mechanisms (alignment, selection sampling,
# the ablation switches, the goal snap) on tiny random nets; the packed-table rules
# (goal_first, min_move, stay_in_workspace, step_cost) are tested beside the storage.
PAPER_RULES = dataclasses.replace(BASE, goal_first=False, min_move=0.0,
                                  stay_in_workspace=False, step_cost=0.0).with_settings(
                                      {"rules.error_cap": 0.0})
COLORS = np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9], [0.5, 0.5, 0.5]])


def make_scene(seed, count=3, shuffle=False, at_goal=()):
    """Box-shaped clouds (+-3 cm) on a 10 cm grid; returns (current, target, perm)."""
    rng = np.random.default_rng(seed)
    start = np.array([[0.3 + 0.12 * k, 0.0, 0.05] for k in range(N)])
    goal = start + np.array([0.0, 0.15, 0.0]) + rng.uniform(-0.02, 0.02, (N, 3)) * [1, 1, 0]
    goal[list(at_goal)] = start[list(at_goal)]
    shape = rng.uniform(-0.03, 0.03, (N, P, 3))
    mask = np.arange(N) < count
    colors = np.broadcast_to(COLORS[:, None, :], (N, P, 3))
    current = make_observation(start[:, None] + shape, colors, mask)
    perm = rng.permutation(N) if shuffle else np.arange(N)
    target_points = (goal[:, None] + shape)[perm]
    target = make_observation(target_points, colors[perm], mask[perm])
    return current, target, perm


def with_collision_bias(params, bias):
    """params whose u_xi logit is `bias` plus a negligible input term (never/always collides)."""
    def set_last(tree):
        fc = dict(tree["params"]["fc"])
        last = sorted(fc)[-1]
        fc[last] = {"kernel": fc[last]["kernel"] * 0.0, "bias": fc[last]["bias"] * 0 + bias}
        return {"params": {**tree["params"], "fc": fc}}
    return {"core": params["core"], "collision": set_last(params["collision"])}


@functools.lru_cache(maxsize=None)
def tiny_params():
    """Untrained TINY params, built once per test process (shared with test_baselines)."""
    return init_params(jax.random.key(0), TINY)


@pytest.fixture(scope="module")
def params():
    return tiny_params()


@pytest.fixture(scope="module")
def scene():
    return make_scene(0)


def assert_same_plan(got, want):
    assert int(got.object) == int(want.object)
    np.testing.assert_allclose(np.asarray(got.delta), want.delta, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(got.placement_mask), want.placement_mask)
    np.testing.assert_allclose(np.asarray(got.placement_points), want.placement_points, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got.cost_map), want.cost_map, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got.rollout_errors), want.rollout_errors, rtol=1e-5)
    np.testing.assert_allclose(float(got.predicted_error), float(want.predicted_error),
                               rtol=1e-5)
    assert bool(got.no_free_candidate) == bool(want.no_free_candidate)
    assert bool(got.done) == bool(want.done)


# the step-level tests below check each switch; here all of them at once against the loop,
# which knows the paper's step only (pi_Omega's proposals, u_xi's object-only check)
PAPER = PAPER_SETTINGS
ABLATIONS = {"paper": PAPER, "ablated": {**PAPER, "use_dropout": False, "use_selector": False,
                                         "use_goal_net": False, "horizon_mode": "K+1"}}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", list(ABLATIONS))
def test_matches_python_loop_reference(params, name):
    config = dataclasses.replace(BASE, **ABLATIONS[name])
    current, target, _ = make_scene(1, shuffle=True, at_goal=(1,))
    for seed in range(2):
        key = jax.random.key(seed)
        assert_same_plan(plan(params, current, target, key, config),
                         reference_plan(params, current, target, key, config))


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", list(ABLATIONS))
def test_avoid_keeps_the_first_action_off_those_objects(params, name):
    """The returned action never moves an avoided object (the loop reference agrees);
    avoiding every valid object is the same as avoiding none."""
    config = dataclasses.replace(BASE, **ABLATIONS[name])
    current, target, _ = make_scene(1, shuffle=True, at_goal=(1,))
    mask = np.asarray(current.mask)
    for seed in range(3):
        key = jax.random.key(seed)
        free = plan(params, current, target, key, config)
        avoid = np.zeros(N, bool)
        avoid[int(free.object)] = True
        got = plan(params, current, target, key, config, avoid=avoid)
        assert mask[int(got.object)] and int(got.object) != int(free.object)
        assert_same_plan(got, reference_plan(params, current, target, key, config,
                                             avoid=avoid))
        assert_same_plan(plan(params, current, target, key, config, avoid=mask.copy()),
                         jax.tree.map(np.asarray, free))


def test_batch_avoid_is_per_problem(params):
    scenes = [make_scene(s, count=3) for s in (2, 3)]
    stack = lambda i: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[s[i] for s in scenes])
    keys = jax.random.split(jax.random.key(5), len(scenes))
    avoid = np.array([[True, False, False, False], [False, True, True, False]])
    batch = plan_batch(params, stack(0), stack(1), keys, BASE, avoid=avoid)
    for m, (cur, tgt, _) in enumerate(scenes):
        one = plan(params, cur, tgt, keys[m], BASE, avoid=avoid[m])
        assert not avoid[m, int(one.object)]
        for x, y in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(one)):
            np.testing.assert_allclose(np.asarray(x)[m], np.asarray(y), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"avoid must be None or bool\[2, 4\]"):
        plan_batch(params, stack(0), stack(1), keys, BASE, avoid=avoid[0])


def check_invariants(result, current, config):
    obj = int(result.object)
    mask = np.asarray(current.mask)
    assert 0 <= obj < N and mask[obj]
    leaves = [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(result)]
    assert not any(np.isnan(x).any() for x in leaves)
    delta, cost = np.asarray(result.delta), np.asarray(result.cost_map)
    keep, pts = np.asarray(result.placement_mask), np.asarray(result.placement_points)
    assert np.all(np.isfinite(delta)) and delta[2] == 0.0
    centroid = np.asarray(current.centroids())[obj]
    if not bool(result.no_free_candidate):
        assert keep[0] and cost[0] == 0.0
        np.testing.assert_allclose(pts[0], centroid + delta, atol=1e-5)
    assert np.all(np.diff(cost[keep]) >= 0) and np.all(np.isinf(cost[~keep]))
    best = centroid + delta
    np.testing.assert_allclose(cost[keep], np.linalg.norm(pts[keep] - best, axis=-1), atol=1e-5)
    assert np.all(cost[keep] <= config.rules.placement_radius)
    assert np.isfinite(float(result.predicted_error))


def test_invariants_and_determinism(params, scene):
    current, target, _ = scene
    a = plan(params, current, target, jax.random.key(3), BASE)
    check_invariants(a, current, BASE)
    b = plan(params, current, target, jax.random.key(3), BASE)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    deltas = {tuple(np.asarray(plan(params, current, target, jax.random.key(s), BASE).delta))
              for s in range(4)}
    assert len(deltas) > 1  # the key drives the sampling


def test_batch_equals_loop(params):
    scenes = [make_scene(s, count=c, shuffle=True) for s, c in ((2, 3), (3, 2), (4, 4))]
    stack = lambda i: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[s[i] for s in scenes])
    keys = jax.random.split(jax.random.key(7), len(scenes))
    batch = plan_batch(params, stack(0), stack(1), keys, BASE, horizon=[3, 4, 2])
    for m, (cur, tgt, _) in enumerate(scenes):
        one = plan(params, cur, tgt, keys[m], BASE, horizon=[3, 4, 2][m])
        check_invariants(one, cur, BASE)
        for x, y in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(one)):
            np.testing.assert_allclose(np.asarray(x)[m], np.asarray(y), rtol=1e-5, atol=1e-6)


def test_plan_is_plan_batch_on_a_batch_of_one(params):
    current, target, _ = make_scene(2, count=3, shuffle=True)
    key = jax.random.key(5)
    one = plan(params, current, target, key, BASE, horizon=3)
    batch = jax.tree_util.tree_map(lambda x: x[None], (current, target))
    rows = plan_batch(params, *batch, key[None], BASE, horizon=[3])
    for x, y in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(rows)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[0])


def test_alignment_inside_plan(params):
    shuffled, target, perm = make_scene(5, count=4, shuffle=True)
    _, aligned_target, _ = make_scene(5, count=4, shuffle=False)
    key = jax.random.key(1)
    got = plan(params, shuffled, target, key, PAPER_RULES)
    np.testing.assert_array_equal(np.asarray(target.permute(got.target_order).mask),
                                  np.asarray(aligned_target.mask))
    np.testing.assert_array_equal(perm[np.asarray(got.target_order)], np.arange(N))
    want = reference_plan(params, shuffled, aligned_target, key,
                          dataclasses.replace(PAPER_RULES, align_objects=False))
    assert int(got.object) == int(want.object)
    np.testing.assert_allclose(np.asarray(got.delta), np.asarray(want.delta), atol=1e-6)


def test_done_and_no_free_candidate(params, scene):
    current, target, _ = scene
    done = plan(params, current, current, jax.random.key(0), BASE)
    assert bool(done.done) and int(done.object) == -1 and not bool(done.no_free_candidate)
    assert np.all(np.asarray(done.delta) == 0) and not np.asarray(done.placement_mask).any()
    assert float(done.predicted_error) < 1e-6
    blocked = plan(with_collision_bias(params, 100.0), current, target, jax.random.key(0), BASE)
    assert bool(blocked.no_free_candidate) and not bool(blocked.done)
    assert np.all(np.asarray(blocked.delta) == 0) and not np.asarray(blocked.placement_mask).any()
    assert np.asarray(current.mask)[int(blocked.object)]
    assert np.all(np.isinf(np.asarray(blocked.rollout_errors)))
    check_invariants(blocked, current, BASE)


def test_padding_content_is_ignored(params, scene):
    current, target, _ = scene
    dirty = current.replace(points=current.points.at[3].set(jnp.nan))
    a = plan(params, dirty, target, jax.random.key(2), BASE)
    b = plan(params, current, target, jax.random.key(2), BASE)
    np.testing.assert_array_equal(np.asarray(a.delta), np.asarray(b.delta))
    assert int(a.object) == int(b.object)


@pytest.mark.parametrize("mutate, message", [
    (lambda c, t: (c.replace(points=c.points.at[0, 0, 0].set(jnp.inf)), t), "NaN or inf"),
    (lambda c, t: (c, t.replace(mask=t.mask.at[0].set(False))), "different object counts"),
    (lambda c, t: (c.replace(points=c.points.at[1].set(0.0)), t), "empty"),
    (lambda c, t: (c.replace(mask=c.mask.astype(jnp.int32)), t), "mask must be bool"),
])
def test_plan_rejects_bad_observations(params, scene, mutate, message):
    current, target = mutate(*scene[:2])
    with pytest.raises(ValueError, match=message):
        plan(params, current, target, jax.random.key(0), BASE)


def test_plan_rejects_bad_arguments(params, scene):
    current, target, _ = scene
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="max_objects = 3"):
        plan(params, current, target, key, dataclasses.replace(BASE, max_objects=3))
    with pytest.raises(ValueError, match="horizon must lie in"):
        plan(params, current, target, key, BASE, horizon=2 * N + 1)
    with pytest.raises(ValueError, match="PlanConfig"):
        plan(params, current, target, key, {"n_rollouts": 2})
    with pytest.raises(ValueError, match="collision"):
        plan({"core": params["core"]}, current, target, key, BASE)
    with pytest.raises(ValueError, match="PRNG key"):
        plan(params, current, target, 3, BASE)
    for bad in (np.zeros(N - 1, bool), np.zeros(N, int), [[False] * N]):
        with pytest.raises(ValueError, match=r"avoid must be None or bool\[4\]"):
            plan(params, current, target, key, BASE, avoid=bad)
    with pytest.raises(ValueError, match="do not match config.model"):
        plan(params, current, target, key,
             dataclasses.replace(BASE, model=dataclasses.replace(TINY, hidden=16)))
    for bad in ({"horizon_mode": "3K"}, {"collision_threshold": 1.0}, {"num_candidates": 0},
                {"collision_dtype": "float16"}, {"pair_budget": 0}):
        with pytest.raises(ValueError, match="PlanConfig"):
            dataclasses.replace(BASE, **bad)


@functools.lru_cache(maxsize=None)
def _step_fn(config):
    def run(params, problem, state, keys):
        step = functools.partial(nerp_step.nerp_step, config, params)
        return jax.vmap(lambda k: step(problem, state, k))(keys)
    return jax.jit(run)


def _step_samples(params, config, current, target, count=128):
    problem, state, _ = search.prepare(current, target, config)
    keys = jax.random.split(jax.random.key(11), count)
    return problem, state, _step_fn(config)(params, problem, state, keys)


@jax.jit
def _scores(params, problem, state, objects, deltas):
    """Selector probabilities rho f32[N] and r_Psi logits f32[S,B] of sampled steps."""
    core = NeRPCore(TINY)
    nodes = jnp.concatenate([state.centroids, problem.target_centroids], -1)
    z = core.apply(params["core"], scene_graph_from_nodes(nodes, problem.mask),
                   method=NeRPCore.encode).nodes["embedding"]
    rho = jax.nn.sigmoid(core.apply(params["core"], z, method=NeRPCore.select_logits))
    value = core.apply(params["core"], z[objects][:, None, :], deltas, method=NeRPCore.goal_logits)
    return rho, value


def test_selector_sampling_follows_scores(params):
    current, target, _ = make_scene(6, at_goal=(0,))
    problem, state, out = _step_samples(params, PAPER_RULES, current, target)
    rho = np.asarray(_scores(params, problem, state, out.object, out.deltas)[0])
    want = np.where(np.asarray(problem.mask), rho, 0.0)
    freq = np.bincount(np.asarray(out.object), minlength=N) / out.object.shape[0]
    np.testing.assert_allclose(freq, want / want.sum(), atol=0.1)
    assert freq[0] > 0  # the at-goal object can be drawn by h_Phi


ABLATED = dataclasses.replace(PAPER_RULES, use_selector=False, use_goal_net=False, use_dropout=False,
                              storage_samples=0)


def test_ablation_switches(params):
    """All three switches off (one compile): uniform objects, random choice, fixed deltas."""
    current, target, _ = make_scene(6, at_goal=(0,))
    problem, state, out = _step_samples(params, ABLATED, current, target)
    freq = np.bincount(np.asarray(out.object), minlength=N) / out.object.shape[0]
    assert freq[0] == 0 and freq[3] == 0  # never the object at its goal, never padding
    np.testing.assert_allclose(freq[1:3], [0.5, 0.5], atol=0.12)
    assert np.ptp(np.asarray(out.deltas), axis=1).max() == 0.0  # B identical proposals
    free, choice = np.asarray(out.free), np.asarray(out.choice)
    rows = free.any(-1)
    assert rows.any() and np.all(free[np.arange(free.shape[0]), choice][rows])
    # r_Psi would tie on identical deltas and take index 0; the random choice spreads
    assert len(set(choice[rows & free.all(-1)].tolist())) > 1


def test_goal_net_and_dropout_switches(params, scene):
    current, target, _ = scene
    problem, state, out = _step_samples(params, PAPER_RULES, current, target)
    value = _scores(params, problem, state, out.object, out.deltas)[1]
    best = np.argmax(np.where(np.asarray(out.free), np.asarray(value), -np.inf), axis=-1)
    rows = np.asarray(out.free).any(-1)
    assert rows.any()
    np.testing.assert_array_equal(np.asarray(out.choice)[rows], best[rows])
    assert np.ptp(np.asarray(out.deltas), axis=1).max() > 1e-4  # dropout spreads proposals


def test_sphere_culling_against_dense(params, scene):
    current, _, _ = scene
    pts = current.points[:3]
    cen = pts.mean(1)
    rad = jnp.linalg.norm(pts - cen[:, None], axis=-1).max(-1)
    deltas = jnp.array([[0.0, 0.0, 0.0], [0.12, 0.0, 0.0], [0.0, 0.5, 0.0], [0.06, 0.0, 0.0]])
    args = (pts[0], cen[0], rad[0], deltas, pts[1:], cen[1:], rad[1:], jnp.array([True, True]))
    check = jax.jit(collision_check.candidate_collisions, static_argnums=0)
    _, dense = check(BASE, params["collision"], *args)
    gap = (np.linalg.norm(np.asarray(cen[0] + deltas)[:, None] - np.asarray(cen[1:]), axis=-1)
           - np.asarray(rad[0]) - np.asarray(rad[1:]) - BASE.collision.sphere_margin)
    near = gap < 0
    assert near.any() and (~near).any()
    culled_cfg = dataclasses.replace(BASE, pair_budget=8)
    hit, prob = check(culled_cfg, params["collision"], *args)
    np.testing.assert_allclose(np.asarray(prob)[near], np.asarray(dense)[near], rtol=1e-5)
    assert np.all(np.asarray(prob)[~near] == 0.0)
    tight_cfg = dataclasses.replace(BASE, pair_budget=1)
    _, tight = check(tight_cfg, params["collision"], *args)
    closest = np.unravel_index(np.argmin(np.where(near, gap, np.inf)), gap.shape)
    np.testing.assert_allclose(np.asarray(tight)[closest], np.asarray(dense)[closest], rtol=1e-5)
    overflow = near.copy(); overflow[closest] = False
    assert np.all(np.asarray(tight)[overflow] == 1.0)  # beyond the budget: conservative
    # With a priority, whole candidates are checked in its order (highest first): the
    # near pairs of the top candidate go through u_xi, every other near pair stays conservative.
    per_cand = near.sum(-1)
    closest_gap = np.where(near, gap, np.inf).min(-1)
    assert (per_cand > 0).sum() >= 2
    top = int(np.argmax(np.where(per_cand > 0, closest_gap, -np.inf)))  # the farthest near one
    priority = jnp.where(jnp.arange(4) == top, 1.0, 0.0)
    budget_cfg = dataclasses.replace(BASE, pair_budget=int(per_cand[top]))
    _, ranked = check(budget_cfg, params["collision"], *args, priority)
    np.testing.assert_allclose(np.asarray(ranked)[top][near[top]],
                               np.asarray(dense)[top][near[top]], rtol=1e-5)
    rest = near.copy(); rest[top] = False
    assert np.all(np.asarray(ranked)[rest] == 1.0)
    logits = jax.jit(collision_check.collision_logits, static_argnums=0)
    bf16 = logits(dataclasses.replace(BASE, collision_dtype="bfloat16"), params["collision"],
                  pts[:2], pts[1:3])
    f32 = logits(BASE, params["collision"], pts[:2], pts[1:3])
    np.testing.assert_allclose(np.asarray(bf16), np.asarray(f32), atol=0.05)


def _trained_core(params):
    """pi_Omega fitted (with dropout on) to move each object to its goal on random scenes."""
    core = NeRPCore(TINY)

    def batch(key):
        k1, k2 = jax.random.split(key)
        now = jax.random.uniform(k1, (16, N, 3), minval=0.0, maxval=0.6).at[..., 2].set(0.05)
        goal = jax.random.uniform(k2, (16, N, 3), minval=0.0, maxval=0.6).at[..., 2].set(0.05)
        return jnp.concatenate([now, goal], -1), goal - now

    def loss(p, nodes, want, key):
        def one(n, w, k):
            z = core.apply(p, scene_graph_from_nodes(n, jnp.ones(N, bool)),
                           method=NeRPCore.encode).nodes["embedding"]
            d = core.apply(p, z, False, method=NeRPCore.propose, rngs={"dropout": k})
            return jnp.mean(jnp.sum((d - w) ** 2, -1))
        return jnp.mean(jax.vmap(one)(nodes, want, jax.random.split(key, nodes.shape[0])))

    opt = optax.adam(3e-3)

    @jax.jit
    def train(p, key):
        def body(carry, k):
            p, s = carry
            nodes, want = batch(k)
            value, g = jax.value_and_grad(loss)(p, nodes, want, jax.random.fold_in(k, 1))
            updates, s = opt.update(g, s, p)
            return (optax.apply_updates(p, updates), s), value
        (p, _), values = jax.lax.scan(body, (p, opt.init(p)), jax.random.split(key, 400))
        return p, values

    trained, values = train(params["core"], jax.random.key(5))
    assert float(values[-20:].mean()) < 0.5 * float(values[:20].mean())
    return trained


@pytest.mark.timeout(120)
def test_tiny_trained_params_reach_the_goal(params, scene):
    trained = {"core": _trained_core(params),
               "collision": with_collision_bias(params, -100.0)["collision"]}
    current, target, _ = scene
    config = PAPER_RULES
    result = plan(trained, current, target, jax.random.key(0), config)
    check_invariants(result, current, config)
    obj = int(result.object)
    want = np.asarray(target.centroids()[obj] - current.centroids()[obj])
    assert np.linalg.norm(np.asarray(result.delta)[:2] - want[:2]) < 0.5 * np.linalg.norm(want)
    initial = np.linalg.norm(np.asarray(target.centroids() - current.centroids()),
                             axis=-1)[:3].sum()
    assert float(result.predicted_error) < 0.6 * initial
    untrained = plan(with_collision_bias(params, -100.0), current, target, jax.random.key(0),
                     config)
    assert float(result.predicted_error) < float(untrained.predicted_error)


def test_goal_snap_moves_exactly_to_the_target_centroid(params, scene):
    current, target, _ = scene
    free = with_collision_bias(params, -100.0)
    snap = dataclasses.replace(PAPER_RULES, goal_snap_radius=1.0)
    got = plan(free, current, target, jax.random.key(3), snap)
    k = int(got.object)
    want = (np.asarray(target.centroids())[k] - np.asarray(current.centroids())[k]) * [1, 1, 0]
    np.testing.assert_allclose(np.asarray(got.delta), want, atol=1e-5)
    # without the snap the chosen move is pi_Omega's, not exactly the goal move (the
    # imagined steps snap too, so the chosen rollout and object may differ)
    plain = plan(free, current, target, jax.random.key(3),
                 dataclasses.replace(PAPER_RULES, goal_snap_radius=0.0))
    j = int(plain.object)
    exact = (np.asarray(target.centroids())[j] - np.asarray(current.centroids())[j]) * [1, 1, 0]
    assert not np.allclose(np.asarray(plain.delta), exact, atol=1e-3)
    with pytest.raises(ValueError, match="goal_snap_radius"):
        dataclasses.replace(PAPER_RULES, goal_snap_radius=-1.0)


def test_presets_are_the_documented_settings():
    paper, gpu, cpu = PlanConfig.paper(), PlanConfig.gpu(), PlanConfig.cpu()
    sizes = lambda c: (c.sizes.n_rollouts, c.sizes.num_candidates, c.collision.pair_budget)  # noqa: E731
    assert sizes(paper) == (10, 64, None)
    # the paper's planner: Algorithm 1's own rules on the defaults' sizes and nets
    assert paper == PlanConfig(
        storage=StorageSettings(samples=0),
        rules=Rules(hand_check=False, goal_snap_radius=0.0, step_cost=0.0, min_move=0.0,
                    goal_first=False, stay_in_workspace=False, goal_keepout=0.0,
                    error_cap=0.0, blocked_goal_cost=0.0, storage_off_goals=False,
                    park_blockers=False, goal_over_hand=False, planar_goal=False))
    # the flat names of earlier versions still set the same settings
    assert paper == dataclasses.replace(
        PlanConfig(), storage_samples=0, hand_check="objects", goal_snap_radius=0.0,
        step_cost=0.0, min_move=0.0, goal_first=False, stay_in_workspace=False,
        goal_keepout=0.0, blocked_goal_cost=0.0,
        storage_blocks_goals=True).with_settings({"rules.error_cap": 0.0,
                                                  "rules.park_blockers": False,
                                                  "rules.goal_over_hand": False,
                                                  "rules.planar_goal": False})
    assert paper != PlanConfig()
    assert PlanConfig.dense() == PlanConfig()
    assert PlanConfig.dense(n_rollouts=2).sizes.n_rollouts == 2
    assert PlanConfig.paper(n_rollouts=2).rules.goal_first is False  # overrides keep the rules
    assert sizes(gpu) == (10, 64, 64)
    assert (gpu.collision.dtype, gpu.collision.points) == ("bfloat16", 64)
    assert sizes(cpu) == (4, 16, 16)
    assert PlanConfig.gpu(n_rollouts=3).sizes.n_rollouts == 3  # overrides win
    assert PlanConfig.gpu(sizes=Sizes(n_rollouts=3)).sizes.num_candidates == 64  # a section too


def test_every_departure_from_algorithm_1_has_its_off_value_in_paper_settings():
    """PAPER_SETTINGS sets every field documented with an "(off: VALUE)" whose default is
    not VALUE, to VALUE, and nothing else; the validation names the section."""
    import ast
    import inspect

    from nerp_jax.config import SECTIONS
    off = {}
    for section, kind in SECTIONS.items():
        for name, value in re.findall(r"^    (\w+): .*\(off: ([^,)]+)", inspect.getsource(kind),
                                      re.M):
            off[f"{section}.{name}"] = ast.literal_eval(value)
    default = PlanConfig()
    departed = {path: value for path, value in off.items()
                if getattr(getattr(default, path.split(".")[0]), path.split(".")[1]) != value}
    assert len(off) >= 11 and PAPER_SETTINGS == departed
    assert all(off[path] == value for path, value in NO_PACKED_TABLE_RULES.items())
    with pytest.raises(ValueError, match=r"PlanConfig\.rules\.step_cost must be >= 0"):
        PlanConfig(rules=Rules(step_cost=-1.0))
    with pytest.raises(ValueError, match="no setting 'rules.no_such_rule'"):
        PlanConfig().with_settings({"rules.no_such_rule": 1})


def test_wider_widens_the_sizes_and_frees_the_selection():
    base = PlanConfig.cpu()
    wider = base.wider()
    assert wider.collision.pair_budget == 8 * base.collision.pair_budget
    assert wider.sizes.n_rollouts == 4 * base.sizes.n_rollouts
    assert (wider.rules.hand_select_share, wider.rules.park_blockers) == (0.0, False)
    assert wider.replace(collision=base.collision, sizes=base.sizes,
                         rules=base.rules) == base  # nothing else changes
    assert base.wider(1, 0) == base and base.wider(0, 1) == base
    assert PlanConfig.cpu(pair_budget=None).wider(8, 0) == PlanConfig.cpu(pair_budget=None)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="pair_factor must be an integer >= 0"):
            base.wider(bad, 4)


def test_hand_select_share_narrows_that_share_of_steps_to_hand_pickable_objects(params):
    """Uniform selection over three pending boxes, of which only box 0 leaves the open
    hand room (boxes 1 and 2 stand 3 mm from a taller neighbour on their +x side, box 3
    the tallest, at its goal): a step takes box 0 with probability share + (1 - share) / 3,
    2/3 at share 0.5 (1/3 with no narrowing, 1 with it in every step)."""
    from tests.nerp_jax.test_hand_check import box
    share = 0.5
    start = np.array([[0.3, 0.0, 0.03], [0.45, 0.0, 0.03], [0.493, 0.0, 0.06], [0.536, 0.0, 0.09]])
    halves = np.array([[0.02, 0.02, 0.03], [0.02, 0.02, 0.03], [0.02, 0.02, 0.06],
                       [0.02, 0.02, 0.09]])
    clouds = np.stack([box(c, h, points=P, seed=k) for k, (c, h) in enumerate(zip(start, halves))])
    colors = np.broadcast_to(COLORS[:, None, :], clouds.shape)
    goals = clouds + np.where(np.arange(N) < 3, 0.25, 0.0)[:, None, None] * [0.0, 1.0, 0.0]
    current = make_observation(clouds, colors)
    target = make_observation(goals.astype(np.float32), colors)
    frames = hand_check.grasp_frames(ABLATED.hand, jnp.asarray(clouds))
    clear = hand_check.pick_clear(ABLATED.hand, frames, jnp.asarray(clouds), jnp.ones(N, bool))
    assert np.asarray(hand_check.hand_pickable(frames, clear)).tolist() == [True, False, False, True]
    config = ABLATED.with_settings({"rules.hand_select_share": share})
    _, _, out = _step_samples(params, config, current, target, count=256)
    took_box0 = float(np.mean(np.asarray(out.object) == 0))
    np.testing.assert_allclose(took_box0, share + (1.0 - share) / 3.0, atol=0.1)
    assert set(np.asarray(out.object).tolist()) <= {0, 1, 2}  # never box 3, at its goal


def test_hand_select_share_is_checked():
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match=r"rules.hand_select_share must lie in \[0, 1\]"):
            PlanConfig().with_settings({"rules.hand_select_share": bad})
