"""`nerp_jax.static_rows`: the table ops equal their plain-JAX forms, values and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerp_jax import static_rows
from nerp_jax.kgnn import _table, level_faces


def _plain_exclusive(x, holding, faces):
    """The max over every other row sharing a face, by brute force over the faces."""
    rows = []
    for m in range(x.shape[0]):
        others = [x[r] for i in faces[m] for r in holding[i] if r != m]
        rows.append(jnp.max(jnp.stack(others), axis=0) if others
                    else jnp.full(x.shape[1:], -jnp.inf))
    return jnp.stack(rows)


def _padded_values(rng, rows, shape, ties):
    x = rng.normal(size=(rows,) + shape).astype(np.float32)
    x[rng.uniform(size=rows) < 0.3] = -np.inf  # padding rows
    if ties:
        x[: rows // 2, 0] = 1.0
    return x


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_table_ops_equal_plain_jax_with_padding(n):
    rng = np.random.default_rng(n)
    for arity in (1, 2, 3):
        holding, faces = level_faces(n, arity)
        rows = faces.shape[0]
        if rows == 0:
            continue
        hk, fk = _table(n, "holding", arity), _table(n, "faces", arity)
        for ties in (True, False):
            x = jnp.asarray(_padded_values(rng, rows, (2, 3), ties))
            np.testing.assert_array_equal(static_rows.exclusive_max(hk, fk, x),
                                          _plain_exclusive(x, holding, faces))
            if arity > 1:
                for name in ("slots", "members"):
                    key = _table(n, name, arity)
                    table = static_rows._TABLES[key][0]
                    src = x if name == "slots" else jnp.asarray(
                        rng.normal(size=(static_rows._TABLES[key][1], 2, 3)).astype(np.float32))
                    want = jnp.max(src[table], axis=1, initial=-jnp.inf)
                    np.testing.assert_array_equal(static_rows.group_max(key, src), want)
                    np.testing.assert_allclose(static_rows.take_sum(key, jnp.nan_to_num(src)),
                                               jnp.sum(jnp.nan_to_num(src)[table], axis=1),
                                               rtol=1e-6)
        # gradients, on distinct values (at a tie each picks its own maximal row)
        x = jnp.asarray(_padded_values(rng, rows, (2, 3), False))

        def finite(f):  # sum of sin over the finite outputs (-inf: no neighbour)
            def total(v):
                out = f(v)
                return jnp.sum(jnp.sin(jnp.where(jnp.isfinite(out), out, 0.0)))
            return total

        np.testing.assert_allclose(
            jax.grad(finite(lambda v: static_rows.exclusive_max(hk, fk, v)))(x),
            jax.grad(finite(lambda v: _plain_exclusive(v, holding, faces)))(x), atol=1e-6)
        if arity > 1:
            for name in ("slots", "members"):
                key = _table(n, name, arity)
                table, size = static_rows._TABLES[key]
                src = jnp.asarray(rng.normal(size=(size, 2, 3)).astype(np.float32))
                np.testing.assert_allclose(
                    jax.grad(finite(lambda v: static_rows.group_max(key, v)))(src),
                    jax.grad(finite(lambda v: jnp.max(v[table], axis=1,
                                                      initial=-jnp.inf)))(src), atol=1e-6)
                np.testing.assert_allclose(
                    jax.grad(lambda v: jnp.sum(jnp.sin(static_rows.take_sum(key, v))))(src),
                    jax.grad(lambda v: jnp.sum(jnp.sin(jnp.sum(v[table], axis=1))))(src),
                    rtol=1e-5, atol=1e-6)


def test_tied_max_sends_the_whole_gradient_to_one_maximal_row():
    key = _table(6, "slots", 3)
    x = jnp.ones((20, 4))  # every triple of 6 slots ties
    grad = jax.grad(lambda v: jnp.sum(static_rows.group_max(key, v)))(x)
    np.testing.assert_allclose(grad.sum(axis=0), 6.0)  # one unit per slot and column
    assert set(np.unique(np.asarray(grad))) <= {0.0, 1.0, 2.0, 3.0}
    hk, fk = _table(6, "holding", 3), _table(6, "faces", 3)
    grad = jax.grad(lambda v: jnp.sum(static_rows.exclusive_max(hk, fk, v)))(x)
    np.testing.assert_allclose(grad.sum(axis=0), 20.0)  # one unit per triple and column


def test_materialise_keeps_every_value_and_dtype():
    tree = (jnp.array([np.nan, -np.inf, 0.0, -0.0, 3.0]), jnp.array([0, -1, 7], jnp.int32),
            jnp.zeros((0, 2)))
    out = jax.jit(static_rows.materialise)(tree)
    for a, b in zip(tree, out):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.signbit(out[0]), np.signbit(tree[0]))


def test_register_table_rejects_bad_or_conflicting_tables():
    with pytest.raises(ValueError, match="entries in"):
        static_rows.register_table(("test", "bad"), np.array([[0, 3]]), 3)
    static_rows.register_table(("test", "ok"), np.array([[0, 1]]), 2)
    static_rows.register_table(("test", "ok"), np.array([[0, 1]]), 2)  # the same again
    with pytest.raises(ValueError, match="already registered"):
        static_rows.register_table(("test", "ok"), np.array([[1, 0]]), 2)
