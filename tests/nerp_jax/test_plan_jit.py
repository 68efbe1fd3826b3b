"""`plan` and `plan_batch` inside a user's jax.jit, jax.vmap and lax.scan.

Same shapes and config as test_planner.py, so the planner programs are shared.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nerp_jax
from nerp_jax.planner import plan, plan_batch
from tests.nerp_jax.test_planner import BASE, assert_same_plan, make_scene, tiny_params


def _stacked(*observations):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *observations)


def test_plan_under_a_user_jit_equals_the_eager_call():
    current, target, _ = make_scene(3, shuffle=True)
    params, key = tiny_params(), jax.random.key(7)
    want = plan(params, current, target, key, BASE)

    @jax.jit
    def control_step(params, current, target, key, avoid):
        return plan(params, current, target, key, BASE, avoid=avoid)

    none = np.zeros(4, bool)
    assert_same_plan(control_step(params, current, target, key, none), want)
    avoid = np.arange(4) == int(want.object)
    got = control_step(params, current, target, key, avoid)
    assert int(got.object) != int(want.object)
    assert_same_plan(got, plan(params, current, target, key, BASE, avoid=avoid))
    jitted = jax.jit(plan, static_argnames="config")
    assert_same_plan(jitted(params, current, target, key, config=BASE), want)


@pytest.mark.slow  # compiles plan under vmap and scan besides plan_batch
def test_plan_under_vmap_and_scan_equals_plan_batch_and_the_rows():
    scenes = [make_scene(s, shuffle=True) for s in (1, 2, 3)]
    current = _stacked(*(s[0] for s in scenes))
    target = _stacked(*(s[1] for s in scenes))
    params = tiny_params()
    keys = jax.random.split(jax.random.key(0), 3)
    vmapped = jax.jit(jax.vmap(lambda c, t, k: plan(params, c, t, k, BASE)))(
        current, target, keys)
    batched = plan_batch(params, current, target, keys, BASE)

    def body(carry, xs):
        return carry, plan(params, *xs, BASE)

    _, scanned = jax.lax.scan(body, 0, (current, target, keys))
    for m, (cur, tgt, _) in enumerate(scenes):
        want = plan(params, cur, tgt, keys[m], BASE)
        for got in (vmapped, batched, scanned):
            assert_same_plan(jax.tree_util.tree_map(lambda x: x[m], got), want)


def test_value_errors_under_jit_carry_the_eager_message():
    current, target, _ = make_scene(0)
    params = tiny_params()
    points = np.array(current.points)
    points[1, 3, 0] = np.nan
    bad = nerp_jax.Observation(points=points, colors=current.colors, mask=current.mask)
    step = jax.jit(lambda c, t, h: plan(params, c, t, jax.random.key(0), BASE, horizon=h))
    message = r"current\.points has NaN or inf in a valid object"
    with pytest.raises(ValueError, match=message):
        plan(params, bad, target, jax.random.key(0), BASE)
    with pytest.raises(jax.errors.JaxRuntimeError, match=message):
        jax.block_until_ready(step(bad, target, jnp.int32(3)))
    assert int(step(current, target, jnp.int32(3)).object) >= 0  # good input plans
    with pytest.raises(jax.errors.JaxRuntimeError, match=r"horizon must lie in \[1, 8\]"):
        jax.block_until_ready(step(current, target, jnp.int32(9)))
    with pytest.raises(ValueError, match="horizon must be None, an int or integer"):
        step(current, target, jnp.float32(2.0))


def test_check_inputs_is_the_eager_check():
    current, target, _ = make_scene(0)
    mask = np.array(current.mask)
    mask[0] = False
    fewer = nerp_jax.Observation(points=current.points, colors=current.colors, mask=mask)
    with pytest.raises(ValueError, match="different object counts"):
        nerp_jax.check_inputs(tiny_params(), fewer, target, jax.random.key(0), BASE)
    cur, tgt, key, horizon, avoid, workspace = nerp_jax.check_inputs(
        tiny_params(), current, target, jax.random.key(0), BASE)
    assert cur.points.dtype == jnp.float32 and int(horizon) == 0
    assert avoid.shape == (4,) and not bool(avoid.any()) and workspace is None
