"""Batched planner functions: the retry of stuck rows with a wider search (u_xi pair budget, rollouts)."""

import jax
import numpy as np
import pytest

from eval.loop import planners
from nerp_jax.config import PlanConfig
from nerp_jax.types import PlanResult


def _result(batch: int, stuck, fill: float, r: int = 2) -> PlanResult:
    """A PlanResult of `batch` rows and `r` rollouts (2r placements), every number `fill`,
    no_free_candidate `stuck`."""
    k, n = 2 * r, 3
    return PlanResult(
        object=np.full((batch,), int(fill), np.int32), delta=np.full((batch, 3), fill),
        placement_points=np.full((batch, k, 3), fill), placement_mask=np.ones((batch, k), bool),
        cost_map=np.full((batch, k), fill), predicted_error=np.full((batch,), fill),
        no_free_candidate=np.asarray(stuck, bool), done=np.zeros((batch,), bool),
        target_order=np.tile(np.arange(n, dtype=np.int32), (batch, 1)),
        rollout_errors=np.full((batch, r), fill), outside_workspace=np.zeros((batch,), bool))


def test_only_stuck_rows_take_the_wider_plan_each_alone():
    calls = []

    def narrow(current, target, keys, horizons, avoid, workspace):
        return _result(len(current), current, 1.0)

    def wider(current, target, keys, horizons, avoid, workspace):
        calls.append((keys.tolist(), horizons.tolist(), avoid, workspace.tolist()))
        return _result(1, [False], 2.0 + keys[0])

    fn = planners.with_retry(narrow, wider)
    stuck, keys = np.array([True, False, True]), np.array([10, 11, 12])
    out = fn(stuck, None, keys, np.array([5, 6, 7]), None, np.arange(3)[:, None] * [1.0, 2.0])
    # each stuck row alone, with its own key, horizon and workspace
    assert calls == [([10], [5], None, [[0.0, 0.0]]), ([12], [7], None, [[2.0, 4.0]])]
    np.testing.assert_array_equal(out.delta[:, 0], [12.0, 1.0, 14.0])
    np.testing.assert_array_equal(out.placement_points[:, 0, 0], [12.0, 1.0, 14.0])
    np.testing.assert_array_equal(out.object, [12, 1, 14])
    np.testing.assert_array_equal(out.no_free_candidate, [False, False, False])
    # a call where no row is stuck never runs the wider planner
    out = fn(np.zeros(3, bool), None, keys, None)
    assert len(calls) == 2 and np.all(out.delta == 1.0)


def test_a_wider_search_with_more_rollouts_pads_the_rows_it_leaves():
    fn = planners.with_retry(lambda c, *_: _result(2, c, 1.0),
                                  lambda c, *_: _result(1, [False], 2.0, r=8))
    out = fn(np.array([False, True]), None, np.arange(2), None)
    assert out.rollout_errors.shape == (2, 8) and out.placement_points.shape == (2, 16, 3)
    np.testing.assert_array_equal(out.rollout_errors[1], 2.0)  # the retried row: all its own
    np.testing.assert_array_equal(out.rollout_errors[0], [1.0, 1.0] + [np.inf] * 6)
    np.testing.assert_array_equal(out.cost_map[0], [1.0] * 4 + [np.inf] * 12)
    np.testing.assert_array_equal(out.placement_mask[0], [True] * 4 + [False] * 12)
    np.testing.assert_array_equal(out.placement_points[0, 4:], 0.0)
    np.testing.assert_array_equal(out.delta[:, 0], [1.0, 2.0])


def test_wider_search_settings():
    base = PlanConfig.cpu()
    wider = planners.wider_search(base, 8, 4)
    assert wider.collision.pair_budget == 8 * base.collision.pair_budget
    assert wider.sizes.n_rollouts == 4 * base.sizes.n_rollouts
    assert wider.rules.hand_select_share == 0.0
    assert base.rules.park_blockers and not wider.rules.park_blockers
    pairs_only = planners.wider_search(base, 8, 0)
    assert pairs_only.sizes.n_rollouts == base.sizes.n_rollouts
    assert pairs_only.rules.hand_select_share == base.rules.hand_select_share
    assert pairs_only.rules.park_blockers
    assert planners.wider_search(base, 1, 1) is None
    assert planners.wider_search(PlanConfig.cpu(pair_budget=None), 8, 0) is None
    with pytest.raises(ValueError, match="retry_rollout_factor must be an integer >= 0"):
        planners.make_batch_planner("nerp", None, base, 8, retry_rollout_factor=-2)


def test_retry_factor_is_checked_and_needs_a_pair_budget():
    base = PlanConfig.cpu()
    with pytest.raises(ValueError, match="retry_pair_factor"):
        planners.make_batch_planner("nerp", None, base, retry_pair_factor=-1)
    with pytest.raises(ValueError, match="unknown planner"):
        planners.make_batch_planner("oracle", None, base, retry_pair_factor=8)
    plain = planners.make_batch_planner("nerp", None, base, retry_pair_factor=0)
    retried = planners.make_batch_planner("nerp", None, base, retry_pair_factor=8)
    assert plain.__name__ != "retry" and retried.__name__ == "retry"
    dense = PlanConfig.cpu(pair_budget=None)  # every pair is checked already
    assert planners.make_batch_planner("nerp", None, dense, 8).__name__ != "retry"
    assert planners.make_batch_planner("nerp", None, dense, 8, 4).__name__ == "retry"


def test_the_paper_planner_is_plan_config_paper():
    """eval's `nerp_paper` on the dense preset is exactly `PlanConfig.paper()`, and `dense`
    is today's planner at the default sizes."""
    from nerp_jax.config import PRESETS, PlanConfig
    assert planners.planner_config("nerp_paper", PlanConfig.dense()) == PlanConfig.paper()
    assert PlanConfig.dense() == PlanConfig()
    assert PlanConfig.paper() != PlanConfig()
    assert set(PRESETS) == {"cpu", "gpu", "dense", "paper"}


@pytest.mark.slow  # compiles the wider search; the retry's splicing is tested without it
def test_the_retry_runs_the_real_planner_on_stuck_rows_alone():
    """u_xi that always says "collides" (every pair checked): every row is stuck, the wider search (4 times the rollouts) replans each alone, and
    the merged result has the wider search's rollout axis."""
    from tests.nerp_jax.test_planner import BASE, make_scene, tiny_params, with_collision_bias
    from nerp_jax.types import Observation

    params = with_collision_bias(tiny_params(), 100.0)
    fn = planners.make_batch_planner("nerp", params, BASE, retry_pair_factor=8,
                                     retry_rollout_factor=4)
    scenes = [make_scene(seed) for seed in (0, 1)]
    current, target = (jax.tree.map(lambda *x: np.stack(x), *[s[i] for s in scenes])
                       for i in (0, 1))
    assert isinstance(current, Observation)
    out = fn(current, target, jax.random.split(jax.random.key(0), 2), np.array([8, 8]))
    assert np.asarray(out.no_free_candidate).tolist() == [True, True]
    assert out.rollout_errors.shape == (2, 4 * BASE.sizes.n_rollouts)
    assert np.isinf(out.rollout_errors).all()
