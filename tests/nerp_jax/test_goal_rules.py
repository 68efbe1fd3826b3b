"""The rules that send an object to its goal exactly or away from it: the hard goal
keep-out of a step's candidates and the capped rollout error."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax import nerp_step, search
from nerp_jax.config import PlanConfig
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
