"""Look-alike problems: groups of identical objects, group-wise success against a brute
force over assignments, and the alignment that is free within a group."""

import itertools

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from envs.world import camera, suites
from envs.world import scene as scene_lib
from envs.world.problem_files import load_problem, save_problem
from eval.loop import records
from eval.loop.metrics import displacement_stats, summarize
from nerp_jax import alignment


@pytest.fixture(scope="module")
def lookalikes():
    return suites.make_problems("lookalike", 0, 5)


def test_groups_are_identical_objects_and_every_goal_is_another_groups(lookalikes):
    for p in lookalikes:
        g = p.groups
        assert p.grouped and len(np.unique(g)) < p.num_objects
        assert np.bincount(g).max() <= p.num_objects / 2
        for i, j in itertools.combinations(range(p.num_objects), 2):
            same = np.array_equal(p.shapes[i].vertices, p.shapes[j].vertices) \
                and p.shapes[i].rgba == p.shapes[j].rgba
            assert same == (g[i] == g[j])
        for i in range(p.num_objects):  # the goal is where an object of another group stood
            owner = np.flatnonzero(np.all(np.isclose(p.start_pos, p.goal_pos[i]), axis=1))
            assert len(owner) == 1 and g[owner[0]] != g[i]


def test_groups_survive_save_and_load(tmp_path, lookalikes):
    save_problem(tmp_path / "p.npz", lookalikes[0])
    np.testing.assert_array_equal(load_problem(tmp_path / "p.npz").groups,
                                  lookalikes[0].groups)


def _brute_force(final, target, groups):
    """(least max, least sum) of distances over every group-preserving assignment."""
    best_max, best_sum = np.inf, np.inf
    n = len(groups)
    for perm in itertools.permutations(range(n)):
        perm = np.array(perm)
        if np.any(groups[perm] != groups):
            continue
        d = np.linalg.norm(final[perm] - target, axis=1)  # object perm[k] fills target k
        best_max, best_sum = min(best_max, d.max()), min(best_sum, d.sum())
    return best_max, best_sum


def test_groupwise_displacement_against_brute_force():
    rng = np.random.default_rng(0)
    for trial in range(30):
        n = int(rng.integers(2, 8))
        groups = rng.integers(0, max(1, n - 2), n)
        target = rng.uniform(-0.2, 0.2, (n, 3))
        final = target[rng.permutation(n)] + rng.normal(0, 0.01, (n, 3)) * (trial % 3)
        got = displacement_stats(final, target, groups)
        np.testing.assert_allclose(got, _brute_force(final, target, groups), rtol=1e-12)
    strict = displacement_stats(final, target)  # no groups: object by object
    d = np.linalg.norm(final - target, axis=1)
    assert strict == (d.max(), d.sum())


def test_an_episode_with_copies_swapped_succeeds_group_wise_only(lookalikes):
    p = lookalikes[0]
    g = p.groups
    swap = np.arange(p.num_objects)
    first = np.flatnonzero(g == g[0])
    swap[first] = np.roll(first, 1)  # the first group's copies take each other's goals
    episode = records.record(records.Run("expert", 0, 0.005), 0, p,
                             records.Ending(p.goal_pos[swap], 4, 0.0, None))
    assert episode.success() and not episode.strict_success()
    assert episode.failure is None and episode.strict_max_displacement_m > 0.02
    summary = summarize([episode])
    assert summary["success_rate_5mm"][0] == 100.0
    assert summary["strict_success_rate_5mm"][0] == 0.0


def test_alignment_is_free_within_a_group(lookalikes):
    """Copies standing on their group-mates' goals keep them with the look-alike
    tolerance; without it the matching is the plain Hungarian one (scipy as reference)."""
    kept = strict_kept = 0
    for p in lookalikes:
        g = p.groups
        swap = np.arange(p.num_objects)
        for group in np.unique(g):
            members = np.flatnonzero(g == group)
            swap[members] = np.roll(members, 1)
        state = p.goal_pos[swap]  # object k stands on goal swap[k]: solved group-wise
        scene = scene_lib.build_scene(p)
        rng = np.random.default_rng(1)
        current = camera.observe_c(scene, state, rng, max_objects=10)
        target = camera.observe_c(scene, p.goal_pos, rng, max_objects=10)
        n = p.num_objects
        free = np.asarray(alignment.align(current, target,
                                          lookalike_tolerance=alignment.LOOKALIKE_TOLERANCE))
        plain = np.asarray(alignment.align(current, target))
        feats = [np.asarray(alignment.object_features(o))[:n] for o in (current, target)]
        cost = np.linalg.norm(feats[0][:, None] - feats[1][None], axis=-1)
        rows, cols = linear_sum_assignment(cost)
        np.testing.assert_array_equal(plain[:n], cols)
        for perm in (free, plain):
            np.testing.assert_array_equal(g[perm[:n]], g)  # always within the group
        # current object k stands on target swap[k]: it should be matched to it
        kept += int(np.sum(free[:n] == swap))
        strict_kept += int(np.sum(plain[:n] == swap))
    total = sum(p.num_objects for p in lookalikes)
    assert kept >= 0.9 * total and kept > strict_kept


def test_lookalike_distances_tie_within_a_group():
    rng = np.random.default_rng(2)
    d = rng.uniform(0.5, 2.0, (5, 5))
    near = np.full((5, 5), 3.0)
    near[np.ix_([0, 1, 2], [0, 1, 2])] = 0.05
    out = np.asarray(alignment.lookalike_distances(d, near, np.ones(5, bool), 0.1))
    np.testing.assert_allclose(out[:3], np.broadcast_to(d[:3].min(0), (3, 5)))
    np.testing.assert_allclose(out[3:], d[3:])
    with pytest.raises(ValueError, match="lookalike_tolerance"):
        obs = camera_free_observation()
        alignment.align(obs, obs, lookalike_tolerance=-1.0)


def camera_free_observation():
    from nerp_jax.types import make_observation

    rng = np.random.default_rng(0)
    return make_observation(rng.uniform(0, 0.05, (3, 16, 3)), rng.uniform(0, 1, (3, 16, 3)))
