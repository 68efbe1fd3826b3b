"""Property tests: malformed input to plan, align and object_features.

Every malformed case must give a ValueError whose message names the problem, before any
jitted code runs (under a user's jit: at trace time, or from the device check with the
same message); every valid but unusual case (duplicated objects, objects far off the
table, garbage in padding slots, a scene already at its goal, ...) must give a valid
action: no NaN anywhere, a finite delta, and the documented "no action" fields
(`done`: object -1 and a zero delta; `no_free_candidate`: a zero delta).

Shapes of the valid cases stay those of tests/nerp_jax/test_planner.py (N = 4, P = 32 and
the same config), so the planner compiles once per test process. `TRIED` counts the
cases hypothesis generated, by kind; run with `-s` to see the counts.
"""

from __future__ import annotations

import collections
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nerp_jax import validate
from nerp_jax.alignment import align, object_features
from nerp_jax.planner import plan, plan_batch
from nerp_jax.types import Observation
from tests.nerp_jax.test_planner import BASE, N, P, make_scene, tiny_params

TRIED: collections.Counter = collections.Counter()
PROPERTY = settings(max_examples=6, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])  # per kind
MALFORMED = ("non_finite_point", "non_finite_colour", "colour_range", "points_dtype",
             "colours_dtype", "mask_dtype", "last_axis", "colours_shape", "mask_shape",
             "batch_axis", "no_points", "all_masked", "empty_object", "single_point",
             "count_mismatch", "slot_mismatch", "point_mismatch", "too_many_slots",
             "far_beyond_bound", "not_an_observation", "ragged")
UNUSUAL = ("duplicated_object", "duplicated_in_both", "far_off_table", "whole_scene_far",
           "below_table", "at_goal", "single_object", "identical_objects", "tiny_objects",
           "garbage_in_padding", "float64", "float16", "shuffled_target", "huge_objects")
SIDES = st.sampled_from(["current", "target"])


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    yield
    if TRIED:
        total = sum(TRIED.values())
        print(f"\nmalformed/unusual cases tried: {total} "
              f"{dict(sorted(TRIED.items()))}")


def _arrays(seed: int):
    """Numpy (points, colors, mask) of a valid aligned scene: current and target."""
    current, target, _ = make_scene(seed)
    as_np = lambda o: [np.array(o.points), np.array(o.colors), np.array(o.mask)]  # noqa: E731
    return as_np(current), as_np(target)


def _obs(points, colors, mask) -> Observation:
    return Observation(points=points, colors=colors, mask=mask)


# ----------------------------------------------------------------- malformed -> ValueError
def _malformed(data, kind, cur, tgt):
    """Applies defect `kind` (its details drawn) to the [points, colors, mask] lists `cur`
    and `tgt`; returns (current, target, message regex), Observations or whatever
    replaces them."""
    side = data.draw(SIDES)
    arrays = cur if side == "current" else tgt
    points, colors, mask = arrays
    valid = np.flatnonzero(mask)
    k = data.draw(st.sampled_from(valid.tolist()))
    i = data.draw(st.integers(0, P - 1))
    d = data.draw(st.integers(0, 2))
    message = None
    if kind == "non_finite_point":
        points[k, i, d] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        message = rf"{side}\.points has NaN or inf"
    elif kind == "non_finite_colour":
        colors[k, i, d] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        message = rf"{side}\.colors has NaN or inf"
    elif kind == "colour_range":
        colors[k, i, d] = data.draw(st.one_of(st.floats(-10.0, -1e-3), st.floats(1.001, 10.0)))
        message = rf"{side}\.colors must lie in \[0, 1\]"
    elif kind == "points_dtype":
        dtype = data.draw(st.sampled_from([np.int32, np.int64, np.bool_, np.complex64]))
        arrays[0] = points.astype(dtype)
        message = rf"{side}\.points must be floating point"
    elif kind == "colours_dtype":
        arrays[1] = (colors > 0.5).astype(data.draw(st.sampled_from([np.int32, np.bool_])))
        message = rf"{side}\.colors must be floating point"
    elif kind == "mask_dtype":
        arrays[2] = mask.astype(data.draw(st.sampled_from([np.int32, np.float32, np.uint8])))
        message = rf"{side}\.mask must be bool"
    elif kind == "last_axis":
        width = data.draw(st.sampled_from([1, 2, 4]))
        arrays[0] = np.resize(points, points.shape[:-1] + (width,))
        arrays[1] = np.resize(colors, colors.shape[:-1] + (width,))
        message = rf"{side}\.points must have shape \[N, P, 3\]"
    elif kind == "colours_shape":
        arrays[1] = colors[:, : data.draw(st.integers(1, P - 1))]
        message = rf"{side}\.colors must have the shape of {side}\.points"
    elif kind == "mask_shape":
        arrays[2] = data.draw(st.sampled_from([mask[:-1], np.append(mask, True), mask[None]]))
        message = rf"{side}\.mask must have shape"
    elif kind == "batch_axis":
        arrays[:] = [points[None], colors[None], mask[None]]
        message = rf"{side}\.points must have shape \[N, P, 3\]"
    elif kind == "no_points":
        cur[:2] = [cur[0][:, :0], cur[1][:, :0]]
        tgt[:2] = [tgt[0][:, :0], tgt[1][:, :0]]
        side, message = "current", "current has P = 0 points per object"
    elif kind == "all_masked":
        arrays[2] = np.zeros_like(mask)
        message = rf"{side} has no valid objects \(mask is all False\)"
    elif kind == "empty_object":
        fill = data.draw(st.floats(-1.0, 1.0))
        points[k] = fill
        message = rf"{side} object at index \[{k}\] is empty"
    elif kind == "single_point":
        cur[:2] = [cur[0][:, :1], cur[1][:, :1]]
        tgt[:2] = [tgt[0][:, :1], tgt[1][:, :1]]
        side, message = "current", r"current has P = 1 point per object: every object is empty"
    elif kind == "count_mismatch":
        arrays[2] = mask.copy()
        arrays[2][k] = False
        message = "current and target have different object counts"
    elif kind == "slot_mismatch":
        arrays[:] = [np.concatenate([points, points[:1]]), np.concatenate([colors, colors[:1]]),
                     np.append(mask, False)]
        message = "current and target must have the same shape"
    elif kind == "point_mismatch":
        keep = data.draw(st.integers(2, P - 1))
        arrays[:2] = [points[:, :keep], colors[:, :keep]]
        message = "current and target must have the same shape"
    elif kind == "too_many_slots":
        extra = BASE.sizes.max_objects - N + data.draw(st.integers(1, 3))
        for a in (cur, tgt):
            a[:] = [np.concatenate([a[0], np.zeros((extra, P, 3), a[0].dtype)]),
                    np.concatenate([a[1], np.zeros((extra, P, 3), a[1].dtype)]),
                    np.append(a[2], np.zeros(extra, bool))]
        message = rf"more than the configured max_objects = {BASE.sizes.max_objects}"
    elif kind == "far_beyond_bound":
        sign = data.draw(st.sampled_from([-1.0, 1.0]))
        points[k, :, d] += sign * data.draw(st.floats(1.01 * validate.MAX_COORDINATE, 3e38))
        message = rf"{side}\.points has a coordinate beyond 10000 m"
    elif kind == "not_an_observation":
        replacement = data.draw(st.sampled_from(["tuple", "dict", "array", "none"]))
        value = {"tuple": tuple(arrays), "dict": dict(zip(("points", "colors", "mask"), arrays)),
                 "array": points, "none": None}[replacement]
        message = rf"{side} must be a nerp_jax\.Observation"
        obs = value
        return (obs if side == "current" else _obs(*cur)), \
            (obs if side == "target" else _obs(*tgt)), message
    elif kind == "ragged":
        arrays[0] = [points[j, : P - j].tolist() for j in range(N)]
        message = rf"{side}\.points cannot be converted to an array"
    return _obs(*cur), _obs(*tgt), message


@pytest.mark.parametrize("kind", MALFORMED)
@PROPERTY
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_malformed_plan_input_is_a_named_value_error(kind, data, seed):
    cur, tgt = _arrays(seed)
    current, target, message = _malformed(data, kind, cur, tgt)
    TRIED[f"plan/{kind}"] += 1
    with pytest.raises(ValueError, match=message):
        plan(tiny_params(), current, target, jax.random.key(seed), BASE)


_USER_STEP = jax.jit(lambda params, current, target, key: plan(params, current, target, key,
                                                                 BASE))


@pytest.mark.parametrize("kind", MALFORMED)
@settings(PROPERTY, max_examples=2)
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_malformed_input_under_a_user_jit_gives_the_same_error(kind, data, seed):
    """Static defects raise the ValueError at trace time; value defects raise on device,
    reaching the caller as JaxRuntimeError with the same message."""
    cur, tgt = _arrays(seed)
    current, target, message = _malformed(data, kind, cur, tgt)
    TRIED[f"jit/{kind}"] += 1
    with pytest.raises((ValueError, jax.errors.JaxRuntimeError), match=message):
        jax.block_until_ready(_USER_STEP(tiny_params(), current, target, jax.random.key(seed)))


def _stack(bad, good):
    """A batch of two problems: the defective one first, a good one second (the bad one
    twice where a defect in dtype or shape cannot be stacked with the good one; a ragged
    one beside the good one's nested lists, which no array holds either)."""
    if not isinstance(bad, Observation):
        return bad
    fields = []
    for x, y in zip((bad.points, bad.colors, bad.mask), good):
        try:
            x = np.asarray(x)
        except ValueError:  # ragged
            fields.append([x, np.asarray(y).tolist()])
            continue
        same = x.shape == y.shape and x.dtype == y.dtype
        fields.append(np.stack([x, y if same else x]))
    return _obs(*fields)


@pytest.mark.parametrize("kind", MALFORMED)
@settings(PROPERTY, max_examples=3)
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_malformed_batch_input_is_a_named_value_error(kind, data, seed):
    """The same defects in one problem of a batch of two: the whole batch is refused."""
    (cur, tgt), (cur2, tgt2) = _arrays(seed), _arrays(seed + 1)
    current, target, message = _malformed(data, kind, cur, tgt)
    current, target = _stack(current, cur2), _stack(target, tgt2)
    TRIED[f"plan_batch/{kind}"] += 1
    message = message.replace(r"must have shape \[N, P, 3\]",
                              r"must have shape \[batch, N, P, 3\]")
    message = re.sub(r"index \\\[\d+\\\]", r"index \\[\\d+, \\d+\\]", message)
    with pytest.raises(ValueError, match=message):
        plan_batch(tiny_params(), current, target, jax.random.split(jax.random.key(0), 2),
                   BASE)


@settings(PROPERTY, max_examples=40)
@given(key=st.one_of(st.integers(-5, 5), st.floats(allow_nan=True), st.none(),
                     st.lists(st.integers(0, 2**32 - 1), min_size=0, max_size=4),
                     st.just("key")),
       horizon=st.one_of(st.integers(-3, 0), st.integers(2 * N + 1, 100),
                         st.floats(0.5, 5.5), st.booleans(), st.just("3")))
def test_bad_key_or_horizon_is_a_named_value_error(key, horizon):
    current, target, _ = make_scene(0)
    TRIED["plan/bad_key"] += 1
    raw_key = isinstance(key, list) and len(key) == 2  # a legacy uint32[2] key is valid
    if not raw_key:
        with pytest.raises(ValueError, match="key must be a jax PRNG key"):
            plan(tiny_params(), current, target, key, BASE)
    TRIED["plan/bad_horizon"] += 1
    with pytest.raises(ValueError, match="horizon must"):
        plan(tiny_params(), current, target, jax.random.key(0), BASE, horizon=horizon)


def test_bad_params_are_named_value_errors():
    current, target, _ = make_scene(0)
    params = tiny_params()
    nan = jax.tree_util.tree_map(lambda x: x * jnp.nan, params["collision"])
    cases = {"params contain NaN or inf": {"core": params["core"], "collision": nan},
             r"params must be a dict with \['core', 'collision'\]": {"core": params["core"]},
             r"params must be a dict": [params["core"], params["collision"]]}
    for message, bad in cases.items():
        TRIED["plan/bad_params"] += 1
        with pytest.raises(ValueError, match=message):
            plan(bad, current, target, jax.random.key(0), BASE)


# ----------------------------------------------------------------- unusual but valid
def check_action(result, current_mask, num_slots=N):
    """The documented contract of a PlanResult: no NaN, a finite action or no action."""
    for name, leaf in vars(result).items():
        value = np.asarray(leaf)
        if value.dtype.kind == "f":
            assert not np.isnan(value).any(), f"NaN in PlanResult.{name}"
    obj, delta = int(result.object), np.asarray(result.delta)
    assert np.all(np.isfinite(delta)) and delta[2] == 0.0
    assert np.isfinite(float(result.predicted_error))
    assert sorted(np.asarray(result.target_order).tolist()) == list(range(num_slots))
    keep, cost = np.asarray(result.placement_mask), np.asarray(result.cost_map)
    assert np.all(np.isfinite(cost[keep])) and np.all(np.isinf(cost[~keep]))
    assert np.all(np.isfinite(np.asarray(result.placement_points)))
    if bool(result.done):
        assert obj == -1 and not bool(result.no_free_candidate)
        np.testing.assert_array_equal(delta, 0.0)
    else:
        assert 0 <= obj < num_slots and current_mask[obj]
        if bool(result.no_free_candidate):
            np.testing.assert_array_equal(delta, 0.0)
            assert not keep.any()


def _unusual(data, kind, cur, tgt):
    """Applies the valid-but-unusual change `kind` (details drawn); returns (cur, tgt,
    whether the scene is already at its goal)."""
    valid = np.flatnonzero(cur[2])
    j, k = data.draw(st.permutations(valid.tolist()))[:2]
    expect_done = False
    if kind == "duplicated_object":
        cur[0][k], cur[1][k] = cur[0][j], cur[1][j]
    elif kind == "duplicated_in_both":
        for a in (cur, tgt):
            a[0][k], a[1][k] = a[0][j], a[1][j]
    elif kind == "far_off_table":
        side = data.draw(st.sampled_from([cur, tgt]))
        shift = data.draw(st.floats(1.0, 0.99 * validate.MAX_COORDINATE))
        side[0][k, :, data.draw(st.integers(0, 2))] += data.draw(st.sampled_from([-1, 1])) * shift
    elif kind == "whole_scene_far":
        offset = np.array([data.draw(st.floats(-5e3, 5e3)) for _ in range(3)], np.float32)
        cur[0] += offset
        tgt[0] += offset
    elif kind == "below_table":
        cur[0][k, :, 2] -= data.draw(st.floats(0.1, 100.0))
    elif kind == "at_goal":
        tgt[0], tgt[1] = cur[0].copy(), cur[1].copy()
        expect_done = True
    elif kind == "single_object":
        for a in (cur, tgt):
            a[2][:] = False
            a[2][j] = True
    elif kind == "identical_objects":  # alignment cannot tell them apart
        for a in (cur, tgt):
            shape = a[0][j] - a[0][j].mean(0)
            for m in valid:
                a[0][m] = a[0][m].mean(0) + shape
                a[1][m] = a[1][j]
    elif kind == "tiny_objects":  # just above validate.MIN_OBJECT_EXTENT
        scale = data.draw(st.floats(1e-3, 0.1))
        for a in (cur, tgt):
            centre = a[0].mean(1, keepdims=True)
            a[0][:] = centre + (a[0] - centre) * scale
    elif kind == "garbage_in_padding":
        fill = data.draw(st.sampled_from([np.nan, np.inf, -np.inf, 3e38, -7.0]))
        for a in (cur, tgt):
            a[0][~a[2]] = fill
            a[1][~a[2]] = fill
    elif kind == "float64":
        for a in (cur, tgt):
            a[0], a[1] = a[0].astype(np.float64), a[1].astype(np.float64)
    elif kind == "float16":
        for a in (cur, tgt):
            a[0], a[1] = a[0].astype(np.float16), a[1].astype(np.float16)
    elif kind == "shuffled_target":
        perm = np.asarray(data.draw(st.permutations(range(N))))
        tgt[:] = [tgt[0][perm], tgt[1][perm], tgt[2][perm]]
    elif kind == "huge_objects":  # metres-wide clouds, still within the bound
        scale = data.draw(st.floats(10.0, 1000.0))
        cur[0][k] = cur[0][k].mean(0) + (cur[0][k] - cur[0][k].mean(0)) * scale
    return cur, tgt, expect_done


@pytest.mark.parametrize("kind", UNUSUAL)
@settings(PROPERTY, max_examples=4)
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_unusual_valid_input_gives_a_valid_action(kind, data, seed):
    cur, tgt = _arrays(seed)
    cur, tgt, expect_done = _unusual(data, kind, cur, tgt)
    TRIED[f"plan_valid/{kind}"] += 1
    result = plan(tiny_params(), _obs(*cur), _obs(*tgt), jax.random.key(seed), BASE)
    check_action(result, cur[2])
    if expect_done:
        assert bool(result.done)
    if kind in ("garbage_in_padding", "float64"):
        # padding content never reaches the result; float64 inputs are cast exactly
        clean_c, clean_t = _arrays(seed)
        reference = plan(tiny_params(), _obs(*clean_c), _obs(*clean_t), jax.random.key(seed),
                         BASE)
        for a, b in zip(jax.tree_util.tree_leaves(result), jax.tree_util.tree_leaves(reference)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# ----------------------------------------------------------------- alignment
ALIGN_DEFECTS = {  # kind -> message regex (sides filled in)
    "non_finite_point": r"{side}\.points has NaN or inf",
    "non_finite_colour": r"{side}\.colors has NaN or inf",
    "far_beyond_bound": r"{side}\.points has a coordinate beyond 10000 m",
    "mask_dtype": r"{side}\.mask must be bool",
    "last_axis": r"{side}\.points must have shape \[N, P, 3\]",
    "colours_shape": r"{side}\.colors must match",
    "mask_shape": r"{side}\.mask must have shape",
    "slot_mismatch": "same number of slots N",
    "not_an_observation": r"{side} must be an Observation",
    "no_points": r"{side} needs at least one slot and one point",
    "ragged": r"{side}\.points cannot be converted",
}


@pytest.mark.parametrize("kind", sorted(ALIGN_DEFECTS))
@settings(PROPERTY, max_examples=4)
@given(data=st.data(), seed=st.integers(0, 10_000), side=SIDES)
def test_malformed_alignment_input_is_a_named_value_error(kind, data, seed, side):
    cur, tgt = _arrays(seed)
    arrays = cur if side == "current" else tgt
    points, colors, mask = arrays
    k = data.draw(st.sampled_from(np.flatnonzero(mask).tolist()))
    if kind == "non_finite_point":
        points[k, data.draw(st.integers(0, P - 1)), 0] = data.draw(
            st.sampled_from([np.nan, np.inf, -np.inf]))
    elif kind == "non_finite_colour":
        colors[k, data.draw(st.integers(0, P - 1)), 1] = np.nan
    elif kind == "far_beyond_bound":
        points[k] *= data.draw(st.floats(1e6, 1e30))
    elif kind == "mask_dtype":
        arrays[2] = mask.astype(np.int32)
    elif kind == "last_axis":
        arrays[0] = points[..., :2]
    elif kind == "colours_shape":
        arrays[1] = colors[:, :-1]
    elif kind == "mask_shape":
        arrays[2] = mask[:-1]
    elif kind == "slot_mismatch":
        arrays[:] = [points[:-1], colors[:-1], mask[:-1]]
    elif kind == "no_points":
        arrays[:2] = [points[:, :0], colors[:, :0]]
    elif kind == "ragged":
        arrays[0] = [points[j, : P - j].tolist() for j in range(N)]
    current = _obs(*cur)
    target = _obs(*tgt)
    if kind == "not_an_observation":
        if side == "current":
            current = tuple(cur)
        else:
            target = tuple(tgt)
    message = ALIGN_DEFECTS[kind].format(side=side)
    TRIED[f"align/{kind}"] += 1
    with pytest.raises(ValueError, match=message):
        align(current, target)
    if kind != "slot_mismatch":
        TRIED[f"object_features/{kind}"] += 1
        with pytest.raises(ValueError, match=message.replace(side, "obs")
                           if "same number" not in message else message):
            object_features(current if side == "current" else target)


@pytest.mark.parametrize("kind", ["all_masked", "count_mismatch", "duplicated",
                                  "far_off_table", "empty_object", "shuffled"])
@settings(PROPERTY, max_examples=5)
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_alignment_of_unusual_scenes_is_a_permutation(kind, data, seed):
    """All-masked scenes, different counts, duplicates, far objects: a permutation, finite
    features, and padding never matched to a valid object when the counts agree."""
    cur, tgt = _arrays(seed)
    valid = np.flatnonzero(cur[2])
    if kind == "all_masked":
        for a in data.draw(st.sampled_from([(cur,), (tgt,), (cur, tgt)])):
            a[2][:] = False
    elif kind == "count_mismatch":
        tgt[2][data.draw(st.sampled_from(valid.tolist()))] = False
    elif kind == "duplicated":
        j, k = data.draw(st.permutations(valid.tolist()))[:2]
        for a in (cur, tgt):
            a[0][k], a[1][k] = a[0][j], a[1][j]
    elif kind == "far_off_table":
        cur[0][valid[0]] += data.draw(st.floats(-9e3, 9e3))
    elif kind == "empty_object":
        cur[0][valid[0]] = 0.0
    elif kind == "shuffled":
        perm = np.asarray(data.draw(st.permutations(range(N))))
        tgt[:] = [tgt[0][perm], tgt[1][perm], tgt[2][perm]]
    TRIED[f"align_valid/{kind}"] += 1
    current, target = _obs(*cur), _obs(*tgt)
    perm = np.asarray(align(current, target))
    assert sorted(perm.tolist()) == list(range(N))
    for obs in (current, target):
        assert np.all(np.isfinite(np.asarray(object_features(obs))))
    if cur[2].sum() == tgt[2].sum():
        np.testing.assert_array_equal(tgt[2][perm], cur[2])
