"""The rules that send an object to its goal exactly or away from it: the hard goal
keep-out of a step's candidates, the capped rollout error, parking only objects that
stand on a pending goal, and the free goal move kept where the hand does not fit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax import nerp_step, search, storage
from nerp_jax.config import PlanConfig
from nerp_jax.hand_check import hand_fits
from nerp_jax.types import make_observation
from tests.nerp_jax.test_storage import TABLE, box_cloud
from tests.nerp_jax.test_planner import BASE, make_scene, tiny_params, with_collision_bias


def _state_and_problem(config):
    current, target, _ = make_scene(0)
    problem, state, _ = search.prepare(current, target, config)
    return problem, state


def test_rollout_error_caps_each_object_against_numpy():
    problem, state = _state_and_problem(BASE)
    dist = np.linalg.norm(np.asarray(state.centroids) - np.asarray(problem.target_centroids),
                          axis=-1) * np.asarray(problem.mask)
    for cap in (0.0, 0.02, 0.5):
        config = BASE.with_settings({"rules.error_cap": cap})
        want = np.minimum(dist, cap).sum() if cap > 0 else dist.sum()
        got = float(search.rollout_error(config, state, problem))
        np.testing.assert_allclose(got, want, rtol=1e-6)
    # off: Algorithm 1's plain sum
    np.testing.assert_allclose(float(search.scene_error(state, problem)), dist.sum(), rtol=1e-6)


def test_goal_keepout_refuses_moves_near_but_not_onto_the_goal():
    """Candidates 1 cm and 5 cm beside the exact goal move, u_xi never colliding: with the
    keep-out only the one 1 cm off is refused (there is no fallback onto it), the goal move
    itself always passes; without it all three pass."""
    config = BASE.with_settings({"rules.hand_check": False})
    params = with_collision_bias(tiny_params(), -100.0)
    problem, state = _state_and_problem(config)
    picked = nerp_step.select(config, params, problem, state, jax.random.key(0))
    picked = picked._replace(obj=jnp.int32(0))
    goal = search.goal_delta(config, problem, state, jnp.int32(0))
    deltas = jnp.stack([goal + jnp.array([0.01, 0.0, 0.0]), goal - jnp.array([0.0, 0.05, 0.0]),
                        goal])
    cands = nerp_step.Candidates(deltas=deltas, cleared=jnp.zeros(3, bool),
                                 on_goal=jnp.zeros(3, bool))
    cands = nerp_step.score(config, params, picked, cands, jax.random.key(1))
    for keepout in (0.0, 0.02):
        rules = config.with_settings({"rules.goal_keepout": keepout})
        checked = nerp_step.check(rules, params, picked, state, cands)
        want = [keepout == 0.0, True, True]
        assert checked.allowed.dtype == checked.free.dtype == jnp.bool_
        assert np.asarray(checked.allowed).tolist() == want
        assert np.asarray(checked.free).tolist() == want


def test_error_cap_is_checked_and_off_in_the_paper_planner():
    with pytest.raises(ValueError, match=r"PlanConfig\.rules\.error_cap must be >= 0"):
        PlanConfig().with_settings({"rules.error_cap": -0.01})
    assert PlanConfig.paper().rules.error_cap == 0.0
    assert PlanConfig().rules.error_cap == 0.02


def _covering_scene():
    """(config, problem, state) of four boxes with no pending goal free: box 0 stands on
    the goals of boxes 1 and 2, box 1 on those of boxes 0 and 3, box 3 on box 1's goal
    beside box 0, box 2 on no goal. Boxes 0 and 1 each alone cover a goal, box 3 does not."""
    rng = np.random.default_rng(3)
    goals = np.array([[0.60, 0.10], [0.40, 0.0], [0.46, 0.0], [0.60, 0.17]])
    places = np.array([[0.43, 0.0], [0.60, 0.135], [0.65, -0.15], [0.38, -0.05]])
    height = np.full((4, 1), 0.425)
    shape = np.stack([box_cloud(rng, np.zeros(3)) for _ in goals])
    colors = np.broadcast_to(rng.uniform(0.1, 0.9, (4, 1, 3)), shape.shape)
    config = BASE.with_settings({"rules.hand_check": False})
    observe = lambda xy: make_observation(np.hstack([xy, height])[:, None] + shape, colors)  # noqa: E731
    problem, state, _ = search.prepare(observe(places), observe(goals), config,
                                       workspace=np.array(TABLE, np.float32))
    return config, problem, state


def test_goal_cover_matches_brute_force_cells():
    """cover[i, j] against sets of grid cells in numpy; free goals and blockers from it."""
    config, problem, state = _covering_scene()
    size = config.storage.grid
    lo = np.array([TABLE[0], TABLE[2]])
    cell = (np.array([TABLE[1], TABLE[3]]) - lo) / size
    cells = lambda xy: {tuple(c) for c in np.clip(np.floor((xy - lo) / cell), 0, size - 1)}  # noqa: E731
    mask = np.asarray(problem.mask)
    current = [cells(np.asarray(p)[:, :2]) for p in state.points]
    target = [cells(np.asarray(p)[:, :2]) for p in problem.target_points]
    n = len(mask)
    want = np.array([[i != j and mask[i] and bool(current[i] & target[j]) for j in range(n)]
                     for i in range(n)])
    np.testing.assert_array_equal(np.asarray(storage.goal_cover(config, problem, state)), want)
    assert want[:4, :4].tolist() == [[False, True, True, False], [True, False, False, True],
                                     [False] * 4, [False, True, False, False]]
    np.testing.assert_array_equal(np.asarray(storage.free_goals(config, problem, state)),
                                  mask & ~want.any(0))
    blockers = lambda pending, config=config: np.asarray(storage.goal_blockers(  # noqa: E731
        config, problem, state, jnp.asarray(pending)))
    sole = (want & (want.sum(0) == 1)[None]).any(1)  # alone on some goal: boxes 0 and 1
    np.testing.assert_array_equal(blockers(mask), sole)
    # box 1 is on two swaps (with 0 and with 3), box 0 on one
    cycles = config.with_settings({"rules.park_cycles": True})
    assert blockers(mask, cycles)[:4].tolist() == [False, True, False, False]
    # box 2's goal no longer pending: box 0 only shares box 1's goal with box 3
    only = mask & (np.arange(len(mask)) != 2)
    assert blockers(only)[:4].tolist() == [False, True, False, False]


def test_park_blockers_never_selects_an_object_that_blocks_nothing():
    """No pending goal is free: with `rules.park_blockers` the step selects box 0 or 1
    (each alone on a pending goal, so its park frees one), never box 2 (on no goal) or
    box 3 (beside box 0 on box 1's goal); with `rules.park_cycles` too, box 1 (on the
    swaps with 0 and with 3); without either every box."""
    config, problem, state = _covering_scene()
    params = tiny_params()
    keys = jax.random.split(jax.random.key(0), 64)
    for blockers, cycles, want in ((True, False, {0, 1}), (True, True, {1}),
                                   (False, False, {0, 1, 2, 3})):
        rules = config.with_settings({"rules.park_blockers": blockers,
                                      "rules.park_cycles": cycles})
        picked = jax.vmap(lambda k: nerp_step.select(rules, params, problem, state, k).obj)(keys)
        assert set(np.asarray(picked).tolist()) == want


def test_goal_over_hand_keeps_the_free_goal_move_the_hand_does_not_fit():
    """Box 0's goal is walled in by four boxes 5 mm away, so the open fingers fit there by
    no axis, while a move to the open table fits them; u_xi never collides. With
    `rules.goal_over_hand` the exact goal move stays free beside the park; without it the
    hand's preference keeps the park alone."""
    rng = np.random.default_rng(5)
    goal = np.array([0.45, 0.0])
    walls = goal + np.array([[0.045, 0.0], [-0.045, 0.0], [0.0, 0.065], [0.0, -0.065]])
    places = np.vstack([[[0.62, -0.15]], walls])
    goals = np.vstack([goal[None], walls])
    shape = np.stack([box_cloud(rng, np.zeros(3)) for _ in places])
    colors = np.broadcast_to(rng.uniform(0.1, 0.9, (5, 1, 3)), shape.shape)
    height = np.full((5, 1), 0.425)
    observe = lambda xy: make_observation(np.hstack([xy, height])[:, None] + shape, colors)  # noqa: E731
    config = BASE.with_settings({"rules.hand_check": True, "rules.hand_fallback": True})
    params = with_collision_bias(tiny_params(), -100.0)
    problem, state, _ = search.prepare(observe(places), observe(goals), config,
                                       workspace=np.array(TABLE, np.float32))
    picked = nerp_step.select(config, params, problem, state, jax.random.key(0))
    picked = picked._replace(obj=jnp.int32(0))
    to_goal = search.goal_delta(config, problem, state, jnp.int32(0))
    deltas = jnp.stack([jnp.array([0.0, 0.25, 0.0]), to_goal])
    fits = hand_fits(config.hand, picked.frames, picked.clear, picked.obj, deltas,
                     state.points, problem.mask)
    assert np.asarray(fits).tolist() == [True, False]
    cands = nerp_step.Candidates(deltas=deltas, cleared=jnp.zeros(2, bool),
                                 on_goal=jnp.zeros(2, bool))
    cands = nerp_step.score(config, params, picked, cands, jax.random.key(1))
    for on in (True, False):
        rules = config.with_settings({"rules.goal_over_hand": on})
        checked = nerp_step.check(rules, params, picked, state, cands)
        assert np.asarray(checked.free).tolist() == [True, on]


def test_on_cycle_matches_depth_first_search():
    """Nodes on a directed cycle, against a numpy search from each node, on random graphs
    of 1-12 nodes (and the padded slots of a 12-slot graph, which have no edges)."""
    rng = np.random.default_rng(0)
    cycle = jax.jit(storage.on_cycle)
    for trial in range(40):
        n = int(rng.integers(1, 13))
        edges = np.zeros((12, 12), bool)
        edges[:n, :n] = rng.random((n, n)) < rng.uniform(0.05, 0.3)
        want = []
        for start in range(12):
            seen, todo = set(), list(np.flatnonzero(edges[start]))
            while todo:
                node = int(todo.pop())
                if node not in seen:
                    seen.add(node)
                    todo.extend(np.flatnonzero(edges[node]))
            want.append(start in seen)
        np.testing.assert_array_equal(np.asarray(cycle(jnp.asarray(edges))), want)


def test_park_cycles_keeps_the_blockers_a_cycle_needs_parked():
    """cover[i, j]: i stands on j's goal. Boxes 0 and 1 stand on each other's goals (a
    cycle), box 0 also on box 2's, box 2 on box 3's, box 3 on none; box 4, at its goal,
    on box 1's beside box 0. Boxes 0, 1 and 2 are each alone on some goal, but only a
    park of 0 or 1 breaks the cycle: box 2 reaches its goal once box 0 has moved."""
    cover = np.zeros((5, 5), bool)
    for i, j in ((0, 1), (1, 0), (0, 2), (2, 3), (4, 1)):
        cover[i, j] = True
    pending = jnp.asarray([True, True, True, True, False])
    blockers = lambda config, cover: np.asarray(storage.goal_blockers(  # noqa: E731
        config, None, None, pending, jnp.asarray(cover))).tolist()
    on = BASE.with_settings({"rules.park_cycles": True})
    assert not (BASE.rules.park_cycles or PlanConfig.paper().rules.park_cycles)
    assert blockers(on, cover) == [True, True, False, False, False]
    assert blockers(BASE, cover) == [True, True, True, False, False]
    chain = cover.copy()
    chain[1, 0] = False  # no cycle left among the pending boxes: the sole blockers again
    assert blockers(on, chain) == blockers(BASE, chain) == [True, False, True, False, False]


def test_park_cycles_prefers_the_blocker_on_the_most_short_cycles():
    """Boxes 0-3: 0 <-> 1 and 1 <-> 2 are swaps and 2 -> 3 -> 0 -> 1 -> 2 a long cycle;
    box 1 is on both swaps (its park breaks them at once), every box alone on a goal.
    short_cycles against a count of the 2- and 3-cycles by brute force."""
    import itertools
    cover = np.zeros((4, 4), bool)
    for i, j in ((0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 0)):
        cover[i, j] = True
    want = [sum(1 for k in (2, 3) for c in itertools.permutations(range(4), k)
                if c[0] == i and all(cover[c[m], c[(m + 1) % k]] for m in range(k)))
            for i in range(4)]
    np.testing.assert_array_equal(np.asarray(storage.short_cycles(jnp.asarray(cover))), want)
    pending = jnp.ones(4, bool)
    got = storage.goal_blockers(BASE.with_settings({"rules.park_cycles": True}), None, None,
                                pending, jnp.asarray(cover))
    assert np.asarray(got).tolist() == [False, True, False, False]


def _grid_cells(xy):
    """The cells (of `_covering_scene`'s grid) holding points xy f[Q,2], as a set."""
    size = BASE.storage.grid
    lo = np.array([TABLE[0], TABLE[2]])
    cell = (np.array([TABLE[1], TABLE[3]]) - lo) / size
    return {tuple(c) for c in np.clip(np.floor((xy - lo) / cell), 0, size - 1).astype(int)}


def test_leaves_a_goal_matches_brute_force_cells():
    """Box 0 stands on the goals of boxes 1 and 2: a 1.2 cm shuffle keeps it on both, a
    move onto box 3's goal leaves both, a move by 3 cm along x leaves one. Against sets
    of grid cells in numpy; every move passes where the object covers no goal; jit and
    vmap over objects agree."""
    config, problem, state = _covering_scene()
    deltas = jnp.array([[0.0, 0.012, 0.0], [0.17, 0.17, 0.0], [0.03, 0.0, 0.0]])
    covered = storage.goal_cover(config, problem, state)[0]
    assert np.asarray(covered)[:4].tolist() == [False, True, True, False]
    points = np.asarray(state.points[0])[:, :2]
    goals = [_grid_cells(np.asarray(p)[:, :2]) for p in problem.target_points]
    want = [any(np.asarray(covered)[j] and not (_grid_cells(points + np.asarray(d)[:2])
                                                & goals[j]) for j in range(len(goals)))
            for d in deltas]
    assert want == [False, True, True]
    got = jax.jit(storage.leaves_a_goal, static_argnums=0)(config, problem, state,
                                                          jnp.int32(0), deltas, covered)
    assert got.dtype == jnp.bool_ and np.asarray(got).tolist() == want
    none = storage.leaves_a_goal(config, problem, state, jnp.int32(0), deltas,
                                 jnp.zeros_like(covered))
    assert np.asarray(none).all()
    per_object = jax.vmap(lambda i: storage.leaves_a_goal(
        config, problem, state, i, deltas, storage.goal_cover(config, problem, state)[i]))(
        jnp.arange(2))
    np.testing.assert_array_equal(np.asarray(per_object[0]), want)


def test_park_frees_keeps_the_free_moves_that_leave_a_goal():
    """No candidate of box 0 parks off the pending goals (each lands on one), u_xi never
    collides: with `rules.park_frees` only the move onto box 3's goal, which frees the
    goals of boxes 1 and 2, stays free, not the 1.2 cm shuffle that stays on both; without
    it, and in the paper's planner, both."""
    config, problem, state = _covering_scene()
    params = with_collision_bias(tiny_params(), -100.0)
    picked = nerp_step.select(config, params, problem, state, jax.random.key(0))
    cover = storage.goal_cover(config, problem, state)
    picked = picked._replace(obj=jnp.int32(0), covered=cover[0] & problem.mask)
    deltas = jnp.stack([jnp.array([0.0, 0.012, 0.0]), jnp.array([0.17, 0.17, 0.0]),
                        search.goal_delta(config, problem, state, jnp.int32(0))])
    cands = nerp_step.Candidates(deltas=deltas, cleared=jnp.zeros(3, bool),
                                 on_goal=jnp.array([True, True, False]))
    cands = nerp_step.score(config, params, picked, cands, jax.random.key(1))
    assert not (PlanConfig().rules.park_frees or PlanConfig.paper().rules.park_frees)
    for on, want in ((True, [False, True]), (False, [True, True])):
        rules = config.with_settings({"rules.park_frees": on})
        checked = nerp_step.check(rules, params, picked, state, cands)
        assert np.asarray(checked.free)[:2].tolist() == want
        assert not np.asarray(checked.preferred)[:2].any()


def test_park_frees_ranks_storage_spots_off_the_goals_the_object_stands_on():
    """On `_covering_scene`, with the goals box 0 stands on (boxes 1 and 2's) given, every
    storage spot returned lies off both (by grid cells in numpy); with none given the
    spots are those of the ranking without the rule."""
    config, problem, state = _covering_scene()
    config = config.with_settings({"sizes.num_candidates": 8, "storage.samples": 4,
                                   "storage.temperature": 0.0})
    covered = storage.goal_cover(config, problem, state)[0] & problem.mask
    key = jax.random.key(2)
    moves, _, on_goal = storage.storage_deltas(config, problem, state, jnp.int32(0), key,
                                               None, covered)
    points = np.asarray(state.points[0])[:, :2]
    goals = set().union(*[_grid_cells(np.asarray(problem.target_points[j])[:, :2])
                          for j in np.flatnonzero(np.asarray(covered))])
    assert all(not (_grid_cells(points + np.asarray(m)[:2]) & goals) for m in moves)
    assert on_goal.shape == (4,) and on_goal.dtype == jnp.bool_
    # with every spot scored off those goals alike, the ranking is the one without them
    nowhere = jnp.zeros_like(covered)
    np.testing.assert_array_equal(
        np.asarray(storage.storage_deltas(config, problem, state, jnp.int32(0), key)[0]),
        np.asarray(storage.storage_deltas(config, problem, state, jnp.int32(0), key, None,
                                          nowhere)[0]))


def test_planar_goal_judges_the_goal_in_the_plane():
    """Object 0 of a scene seen 6 mm higher than at its target and 1 mm beside it in the
    plane: pending by the 3D distance, at its goal with `rules.planar_goal`; numpy's norms
    as the reference, and the plan of a table whose objects only differ so is done."""
    current, target, _ = make_scene(0)
    lifted = target.replace(points=target.points.at[0, :, 2].add(0.006)
                            .at[0, :, 0].add(0.001))
    problem, state, _ = search.prepare(lifted, target, BASE)
    offset = np.asarray(state.centroids - problem.target_centroids)[0]
    assert np.linalg.norm(offset) > BASE.rules.goal_tolerance > np.linalg.norm(offset[:2])
    tol = BASE.rules.goal_tolerance
    assert bool(search.away_from_goal(state, problem, tol)[0])
    assert not bool(search.away_from_goal(state, problem, tol, planar=True)[0])
    np.testing.assert_allclose(np.asarray(search.goal_distances(state, problem, True))[0],
                               np.linalg.norm(offset[:2]), rtol=1e-5)
    assert PlanConfig().rules.planar_goal and not PlanConfig.paper().rules.planar_goal
    from nerp_jax.planner import plan
    params = tiny_params()
    for planar in (False, True):
        config = BASE.with_settings({"rules.planar_goal": planar})
        result = plan(params, lifted, target, jax.random.key(0), config)
        assert bool(result.done) == planar
