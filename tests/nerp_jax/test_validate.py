"""Host-side validation: every bad input gives a ValueError naming the problem."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax import validate
from nerp_jax.types import Observation, make_observation

N, P = 4, 16


def _pair(batch=None, seed=0):
    rng = np.random.default_rng(seed)
    lead = () if batch is None else (batch,)
    points = rng.uniform(-0.05, 0.05, lead + (N, P, 3)) + np.arange(N)[:, None, None] * 0.2
    colors = rng.uniform(0.0, 1.0, lead + (N, P, 3))
    mask = np.broadcast_to(np.array([True, True, True, False]), lead + (N,)).copy()
    return (points.astype(np.float32), colors.astype(np.float32), mask)


def _obs(points, colors, mask):
    return Observation(points=points, colors=colors, mask=mask)


def test_good_pair_is_cleaned():
    points, colors, mask = _pair()
    points[3] = np.nan  # padding content is ignored and zeroed
    cur, tgt = validate.check_observation_pair(
        _obs(points, colors, mask), _obs(points + 0.1, colors, mask), 6, aligned=True)
    assert cur.points.dtype == jnp.float32 and cur.mask.dtype == jnp.bool_
    assert np.all(np.asarray(cur.points[3]) == 0.0)
    np.testing.assert_allclose(np.asarray(cur.points[:3]), points[:3])
    np.testing.assert_allclose(np.asarray(tgt.points[:3]), points[:3] + 0.1, rtol=1e-6)


def test_float64_is_accepted_and_cast():
    points, colors, mask = _pair()
    cur, _ = validate.check_observation_pair(
        _obs(points.astype(np.float64), colors, mask), _obs(points, colors, mask), 6, True)
    assert cur.points.dtype == jnp.float32


def _mutations():
    def nan_point(p, c, m):
        p = p.copy(); p[1, 3, 0] = np.nan
        return p, c, m

    def inf_color(p, c, m):
        c = c.copy(); c[0, 0, 1] = np.inf
        return p, c, m

    def color_range(p, c, m):
        return p, c * 2.0 + 0.5, m

    def int_points(p, c, m):
        return (p * 100).astype(np.int32), c, m

    def int_mask(p, c, m):
        return p, c, m.astype(np.int32)

    def bad_points_shape(p, c, m):
        return p[..., :2], c[..., :2], m

    def bad_color_shape(p, c, m):
        return p, c[:, :-1], m

    def bad_mask_shape(p, c, m):
        return p, c, m[:-1]

    def no_objects(p, c, m):
        return p, c, np.zeros_like(m)

    def empty_object(p, c, m):
        p = p.copy(); p[2] = 0.0
        return p, c, m

    return {
        "NaN or inf": nan_point, "colors has NaN": inf_color, r"\[0, 1\]": color_range,
        "points must be floating": int_points, "mask must be bool": int_mask,
        r"points must have shape": bad_points_shape, "colors must have the shape": bad_color_shape,
        "mask must have shape": bad_mask_shape, "no valid objects": no_objects,
        r"index \[2\] is empty": empty_object,
    }


@pytest.mark.parametrize("message", list(_mutations()))
def test_each_bad_current_is_named(message):
    p, c, m = _pair()
    bad = _mutations()[message](p, c, m)
    with pytest.raises(ValueError, match=message) as info:
        validate.check_observation_pair(_obs(*bad), _obs(p, c, m), 6, aligned=False)
    assert "current" in str(info.value)


def test_target_problems_name_target():
    p, c, m = _pair()
    q = p.copy(); q[0, 0, 2] = np.inf
    with pytest.raises(ValueError, match="target.points has NaN or inf"):
        validate.check_observation_pair(_obs(p, c, m), _obs(q, c, m), 6, aligned=False)


def test_pair_mismatches():
    p, c, m = _pair()
    fewer = m.copy(); fewer[2] = False
    with pytest.raises(ValueError, match="different object counts"):
        validate.check_observation_pair(_obs(p, c, m), _obs(p, c, fewer), 6, aligned=False)
    with pytest.raises(ValueError, match="same shape"):
        validate.check_observation_pair(
            _obs(p, c, m), _obs(p[:, :8], c[:, :8], m), 6, aligned=False)
    with pytest.raises(ValueError, match="max_objects = 3"):
        validate.check_observation_pair(_obs(p, c, m), _obs(p, c, m), 3, aligned=False)
    moved = np.array([True, True, False, True])
    validate.check_observation_pair(_obs(p, c, m), _obs(p, c, moved), 6, aligned=False)
    with pytest.raises(ValueError, match="identical masks"):
        validate.check_observation_pair(_obs(p, c, m), _obs(p, c, moved), 6, aligned=True)
    with pytest.raises(ValueError, match="must be a nerp_jax.Observation"):
        validate.check_observation_pair(p, _obs(p, c, m), 6, aligned=False)


def test_batched_pair():
    p, c, m = _pair(batch=3)
    cur, tgt = validate.check_observation_pair(_obs(p, c, m), _obs(p, c, m), 6, False, True)
    assert cur.points.shape == (3, N, P, 3)
    m2 = m.copy(); m2[1, 0] = False
    with pytest.raises(ValueError, match="different object counts"):
        validate.check_observation_pair(_obs(p, c, m), _obs(p, c, m2), 6, False, True)
    with pytest.raises(ValueError, match=r"\[batch, N, P, 3\]"):
        validate.check_observation_pair(_obs(p[0], c[0], m[0]), _obs(p[0], c[0], m[0]),
                                        6, False, True)
    obs = make_observation(p[0], c[0], m[0])
    assert validate.check_observation_pair(obs, obs, 6, True)[0].points.shape == (N, P, 3)


def test_keys():
    typed = jax.random.key(0)
    assert validate.check_key(typed) is typed
    raw = jax.random.PRNGKey(0)
    np.testing.assert_array_equal(np.asarray(validate.check_key(raw)), np.asarray(raw))
    validate.check_key(jax.random.split(typed, 3), batch_size=3)
    validate.check_key(jax.random.split(raw, 3), batch_size=3)
    with pytest.raises(ValueError, match="PRNG key"):
        validate.check_key(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="key batch shape"):
        validate.check_key(typed, batch_size=2)
    with pytest.raises(ValueError, match="key batch shape"):
        validate.check_key(jax.random.split(typed, 3))


def test_params_and_horizon():
    good = {"core": {"w": jnp.ones(3)}, "collision": {"w": jnp.zeros(2)}}
    validate.check_params(good)
    with pytest.raises(ValueError, match="core"):
        validate.check_params({"collision": {}})
    validate.check_params({"collision": {"w": jnp.ones(2)}}, required=("collision",))
    with pytest.raises(ValueError, match="NaN or inf"):
        validate.check_params({"core": {"w": jnp.array([1.0, jnp.nan])}, "collision": {}})
    assert validate.check_horizon(None, 8) == 0
    assert validate.check_horizon(np.int64(3), 8) == 3
    for bad in (0, 9, 2.5, True):
        with pytest.raises(ValueError, match="horizon"):
            validate.check_horizon(bad, 8)
    assert validate.check_horizons([1, 2], 2, 8) == [1, 2]
    assert validate.check_horizons(None, 2, 8) == [0, 0]
    with pytest.raises(ValueError, match="2 ints"):
        validate.check_horizons([1, 2, 3], 2, 8)
