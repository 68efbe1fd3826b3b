"""eval.loop.nudges: which plans are nudges, and the second plan that avoids them."""

import jax
import numpy as np
import pytest

from envs.world import problems
from eval.loop import episode
from eval.loop.nudges import goal_gaps, nudges, second_opinion
from eval.loop.step import Planned, Targets
from nerp_jax.types import PlanResult, make_observation

N, P, R = 4, 8, 3


def _obs(centres, mask):
    """An Observation of flat clouds at f[N,3] `centres` (its reference points)."""
    points = np.asarray(centres, np.float32)[:, None, :] + np.zeros((1, P, 3), np.float32)
    return make_observation(points, None, np.asarray(mask, bool))


def _result(objects, deltas, errors, done=None, stuck=None, rollouts=R):
    m = len(objects)
    return PlanResult(
        object=np.asarray(objects, np.int32), delta=np.asarray(deltas, np.float32),
        placement_points=np.zeros((m, 2, 3), np.float32), placement_mask=np.ones((m, 2), bool),
        cost_map=np.zeros((m, 2), np.float32), predicted_error=np.asarray(errors, np.float32),
        no_free_candidate=np.zeros(m, bool) if stuck is None else np.asarray(stuck),
        done=np.zeros(m, bool) if done is None else np.asarray(done),
        target_order=np.tile(np.arange(N, dtype=np.int32), (m, 1)),
        rollout_errors=np.zeros((m, rollouts), np.float32), outside_workspace=np.zeros(m, bool))


GOALS = np.array([[0.3, 0.0, 0.42], [0.4, 0.1, 0.42], [0.5, -0.1, 0.42], [0.0, 0.0, 0.0]])
# object 0 seen 3 mm off its goal, object 1 on it, object 2 8 cm off; slot 3 is padding
CURRENT = GOALS + np.array([[0.003, 0, 0], [0, 0, 0], [0.08, 0, 0], [0, 0, 0]])
MASK = [True, True, True, False]


@pytest.fixture(scope="module")
def setting():
    problem = problems.generate_problem(3, 3, "test")
    batch = episode.init([problem, problem], [6, 6], [5, 5], 0.005, N)
    targets = Targets([_obs(GOALS, MASK)] * 2, [jax.random.key(0)] * 2, None)
    return batch, targets


def test_goal_gaps_against_a_reference_with_padding():
    gaps = goal_gaps(_obs(CURRENT, MASK), _obs(GOALS, MASK), np.arange(N))
    np.testing.assert_allclose(gaps[:3], [0.003, 0.0, 0.08], atol=1e-6)
    assert gaps[3] == np.inf
    swapped = goal_gaps(_obs(CURRENT, MASK), _obs(GOALS, MASK), np.array([1, 0, 2, 3]))
    np.testing.assert_allclose(swapped[0], np.linalg.norm(CURRENT[0, :2] - GOALS[1, :2]), atol=1e-6)
    with pytest.raises(ValueError, match="target_order"):
        goal_gaps(_obs(CURRENT, MASK), _obs(GOALS, MASK), np.arange(N - 1))


def test_nudges_are_short_moves_of_objects_on_their_goals(setting):
    _, targets = setting
    cur = _obs(CURRENT, MASK)
    result = _result([0, 2], [[-0.003, 0, 0], [-0.004, 0, 0]], [0.1, 0.1])
    planned = Planned([0, 1], result, [cur, cur], 1.0, 2)
    np.testing.assert_array_equal(nudges(planned, targets), [True, False])  # object 2 is far off
    long_move = _result([0, 0], [[-0.003, 0, 0], [0.1, 0, 0]], [0.1, 0.1], done=[True, False])
    np.testing.assert_array_equal(nudges(planned._replace(result=long_move), targets),
                                  [False, False])  # done, and a park


def test_second_opinion_avoids_near_goal_objects_and_keeps_the_better_plan(setting):
    batch, targets = setting
    cur = _obs(CURRENT, MASK)
    first = _result([0, 1], [[-0.003, 0, 0], [0.001, 0, 0]], [0.09, 0.02])
    calls = []

    def plan_fn(current, target, keys, horizons, avoid, workspace):
        calls.append(np.asarray(avoid))
        rows = avoid.shape[0]  # the second plan: both rows nudged; row 0 improves, row 1 not
        return _result([2] * rows, [[-0.08, 0, 0]] * rows, [0.03, 0.05][:rows], rollouts=R + 2)

    out = second_opinion(plan_fn, batch, Planned([0, 1], first, [cur, cur], 1.0, 2), targets, 16)
    assert len(calls) == 1
    np.testing.assert_array_equal(calls[0], [[True, True, False, False]] * 2)  # 3 mm and 0 mm
    assert out.result.object.tolist() == [2, 1]  # the park where it imagines less error
    np.testing.assert_allclose(out.result.delta[0], [-0.08, 0, 0])
    assert out.result.rollout_errors.shape == (2, R + 2)  # padded to the wider result
    assert np.all(np.isinf(out.result.rollout_errors[1, R:]))


def test_second_opinion_keeps_an_endgame_nudge(setting):
    batch, targets = setting
    cur = _obs(CURRENT, MASK)
    first = _result([0, 1], [[-0.003, 0, 0], [0.002, 0, 0]], [0.01, 0.01])
    stuck = lambda *args: _result([-1, -1], [[0, 0, 0]] * 2, [0.0, 0.0], stuck=[True, True])  # noqa: E731
    out = second_opinion(stuck, batch, Planned([0, 1], first, [cur, cur], 1.0, 2), targets, 16)
    assert out.result.object.tolist() == [0, 1]
    with pytest.raises(ValueError, match="near"):
        second_opinion(stuck, batch, Planned([0, 1], first, [cur, cur], 1.0, 2), targets, 16,
                       0.0)
