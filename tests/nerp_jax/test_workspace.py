"""The workspace argument of `plan`, `plan_batch` and the baselines: checks (eager and
under a user's jit), the outside-the-workspace warning, vmap over tables, and storage
spots on the given table."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax import workspace as ws
from nerp_jax.baselines import BaselineConfig, plan_baseline, plan_baseline_batch
from nerp_jax.planner import plan, plan_batch
from tests.nerp_jax.test_planner import BASE, make_scene, tiny_params

TABLE = np.array([0.2, 0.8, -0.1, 0.3], np.float32)  # holds make_scene's clouds


def _stacked(*trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


BAD = [  # (workspace, message)
    ([0.2, 0.8, -0.1], r"workspace must be None or a real array of shape \[4\]"),
    (np.array([True, False, True, True]), "workspace must be None or a real array"),
    ([0.2, np.nan, -0.1, 0.3], "workspace has NaN or inf"),
    ([0.8, 0.2, -0.1, 0.3], r"workspace must be \(x_min, x_max, y_min, y_max"),
    ([0.2, 0.8, 0.3, 0.3], r"workspace must be \(x_min, x_max, y_min, y_max"),
    ([0.2, 0.8, -0.1, 0.3, 0.5, 0.4], r"0 <= reach_min < reach_max"),
    ([0.2, 0.8, -0.1, 0.3, -0.1, 0.4], r"0 <= reach_min < reach_max"),
    ([0.2, 0.8, -0.1, 0.3, 0.3], r"shape \[4\] or \[6\]"),
    ([0.2, 2e4, -0.1, 0.3], "workspace has a coordinate beyond"),
]


@pytest.mark.parametrize("workspace,message", BAD)
def test_bad_workspace_is_a_value_error_naming_it(workspace, message):
    current, target, _ = make_scene(0)
    params, key = tiny_params(), jax.random.key(0)
    with pytest.raises(ValueError, match=message):
        plan(params, current, target, key, BASE, workspace=workspace)
    with pytest.raises(ValueError, match=message):
        plan_baseline("random", params, current, target, key,
                      BaselineConfig(search=BASE), workspace=workspace)


@pytest.mark.slow  # compiles plan twice more; test_plan_jit checks the messages under jit
def test_bad_workspace_under_a_user_jit_carries_the_message():
    current, target, _ = make_scene(0)
    params = tiny_params()
    step = jax.jit(lambda w: plan(params, current, target, jax.random.key(0), BASE,
                                  workspace=w))
    assert int(step(jnp.asarray(TABLE)).object) >= 0
    for workspace, message in BAD[2:4]:
        with pytest.raises(jax.errors.JaxRuntimeError, match=message):
            jax.block_until_ready(step(jnp.asarray(workspace, jnp.float32)))
    with pytest.raises(ValueError, match="workspace must be None or a real array"):
        step(jnp.zeros(3))


@pytest.mark.slow  # compiles plan once more for a warning
def test_workspace_not_holding_the_objects_is_a_warning():
    current, target, _ = make_scene(1)
    params, key = tiny_params(), jax.random.key(1)
    inside = plan(params, current, target, key, BASE, workspace=TABLE)
    assert not bool(inside.outside_workspace)
    assert not bool(plan(params, current, target, key, BASE).outside_workspace)
    small = np.array([0.25, 0.45, -0.1, 0.3], np.float32)  # the clouds reach x = 0.69
    outside = plan(params, current, target, key, BASE, workspace=small)
    assert bool(outside.outside_workspace) and int(outside.object) >= 0


@pytest.mark.slow  # compiles plan_batch and a vmap of plan; test_planner checks the batch
def test_workspace_batches_per_problem_under_vmap_and_plan_batch():
    scenes = [make_scene(s) for s in (1, 2)]
    current, target = _stacked(*(s[0] for s in scenes)), _stacked(*(s[1] for s in scenes))
    tables = np.stack([TABLE, [0.25, 0.45, -0.1, 0.3]]).astype(np.float32)
    params, keys = tiny_params(), jax.random.split(jax.random.key(3), 2)
    batched = plan_batch(params, current, target, keys, BASE, workspace=tables)
    vmapped = jax.jit(jax.vmap(lambda c, t, k, w: plan(params, c, t, k, BASE, workspace=w)))(
        current, target, keys, tables)
    for got in (batched, vmapped):
        np.testing.assert_array_equal(np.asarray(got.outside_workspace), [False, True])
    for m, (cur, tgt, _) in enumerate(scenes):
        one = plan(params, cur, tgt, keys[m], BASE, workspace=tables[m])
        np.testing.assert_allclose(np.asarray(batched.delta[m]), np.asarray(one.delta),
                                   atol=1e-6)
    base = plan_baseline_batch("heuristic", params, current, target, keys,
                               BaselineConfig(search=BASE), workspace=tables)
    np.testing.assert_array_equal(np.asarray(base.outside_workspace), [False, True])
    with pytest.raises(ValueError, match=r"shape \[2, 4\]"):
        plan_batch(params, current, target, keys, BASE, workspace=np.zeros((3, 4)))


def test_reach_bounds_the_moves_kept_against_brute_force():
    """moves_inside keeps a move when the moved cloud stays in the box and the middle of
    its xy box lies in the reach ring; a box alone reaches everywhere (`full`)."""
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-0.02, 0.02, (32, 3)) + np.array([0.45, 0.0, 0.03])
    deltas = np.concatenate([rng.uniform(-0.4, 0.3, (256, 2)), np.zeros((256, 1))], -1)
    box = np.array([0.05, 0.75, -0.4, 0.4], np.float32)
    ring = np.concatenate([box, [0.3, 0.6]]).astype(np.float32)
    np.testing.assert_array_equal(ws.full(box), np.concatenate([box, [0.0, ws.FAR]]))
    got_box = np.asarray(ws.moves_inside(ws.full(jnp.asarray(box)), jnp.asarray(cloud, jnp.float32),
                                         jnp.asarray(deltas, jnp.float32)))
    got_ring = np.asarray(ws.moves_inside(jnp.asarray(ring), jnp.asarray(cloud, jnp.float32),
                                          jnp.asarray(deltas, jnp.float32)))
    moved = cloud[None, :, :2] + deltas[:, None, :2]
    inside = np.all((moved >= box[[0, 2]] - ws.OUTSIDE_SLACK)
                    & (moved <= box[[1, 3]] + ws.OUTSIDE_SLACK), axis=(1, 2))
    middle = 0.5 * (moved.min(1) + moved.max(1))
    dist = np.linalg.norm(middle, axis=-1)
    np.testing.assert_array_equal(got_box, inside)
    np.testing.assert_array_equal(got_ring, inside & (dist >= 0.3) & (dist <= 0.6))
    assert got_box.sum() > got_ring.sum() > 0  # the ring cuts some, keeps some


def test_a_box_alone_plans_as_the_box_with_an_unbounded_reach():
    current, target, _ = make_scene(1)
    params, key = tiny_params(), jax.random.key(1)
    alone = plan(params, current, target, key, BASE, workspace=TABLE)
    padded = plan(params, current, target, key, BASE,
                  workspace=np.concatenate([TABLE, [0.0, ws.FAR]]).astype(np.float32))
    for a, b in zip(jax.tree_util.tree_leaves(alone), jax.tree_util.tree_leaves(padded)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

