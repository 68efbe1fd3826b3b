"""Row gathers and maxes over static index tables, with gather-only gradients.

The 1-2-3-GNN's "faces" encoder (`nerp_jax.kgnn`) moves whole rows of a k-set-major
array f[R, ..., D] through index tables fixed by the slot count. Differentiated as
written, every `x[table]` transposes to a scatter-add (a serial loop on XLA:CPU) and
every max to equality masks over the gathered rows. Here each op carries its own
gradient, built from the table's inverse (for every row, the places that read it: also
static), so the backward pass is gathers, compares and sums too; the forward pass under
differentiation keeps each max's argmax, and without differentiation it is the plain
gather and reduction. A max routes its gradient to one row: the first (lowest table
position) of the rows holding it, a subgradient like any other at a tie.

Every op takes a hashable `key` naming its table (see `register_table`), so that the
tables and the custom-gradient functions are built once per table.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

_TABLES: dict = {}


def register_table(key, table: np.ndarray, num_rows: int) -> None:
    """Names table int[G, c] (each entry a row index in [0, num_rows)) by hashable `key`."""
    table = np.asarray(table, np.int32)
    if table.ndim != 2 or (table.size and (table.min() < 0 or table.max() >= num_rows)):
        raise ValueError(f"table {key!r} must be int[G, c] with entries in [0, {num_rows})")
    known = _TABLES.get(key)
    if known is not None and (known[1] != num_rows or not np.array_equal(known[0], table)):
        raise ValueError(f"table {key!r} is already registered with other entries")
    _TABLES[key] = (table, int(num_rows))


@functools.lru_cache(maxsize=None)
def _inverse(key) -> tuple[np.ndarray, np.ndarray, bool]:
    """(groups int[R, r], positions int[R, r], padded): for every row, the groups whose
    table reads it and where; rows read fewer than r times point at group G (a filler)."""
    table, num_rows = _TABLES[key]
    groups, positions = np.nonzero(table >= 0)
    rows = table[groups, positions]
    order = np.argsort(rows, kind="stable")
    rows, groups, positions = rows[order], groups[order], positions[order]
    counts = np.bincount(rows, minlength=num_rows)
    width = int(counts.max()) if counts.size else 0
    inv_groups = np.full((num_rows, width), table.shape[0], np.int32)
    inv_positions = np.full((num_rows, width), -1, np.int32)
    slot = np.arange(rows.size) - np.repeat(np.cumsum(counts) - counts, counts)
    inv_groups[rows, slot] = groups
    inv_positions[rows, slot] = positions
    return inv_groups, inv_positions, bool(np.any(counts < width))


def _trailing(x: jnp.ndarray, like: jnp.ndarray) -> jnp.ndarray:
    """x (numpy or jnp, shape P) reshaped to P + (1,) * (like.ndim - len(P))."""
    x = jnp.asarray(x)
    return x.reshape(x.shape + (1,) * (like.ndim - x.ndim))


def _pad_group(x: jnp.ndarray, value) -> jnp.ndarray:
    """x f[G, ...] with one more group of `value` (the filler of `_inverse`)."""
    return jnp.concatenate([x, jnp.full((1,) + x.shape[1:], value, x.dtype)])


def _max_arg(grouped: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(max f[G, ...], argmax int32[G, ...], its lowest position) over axis 1 of grouped."""
    if grouped.shape[1] == 0:
        shape = grouped.shape[:1] + grouped.shape[2:]
        return jnp.full(shape, -jnp.inf, grouped.dtype), jnp.zeros(shape, jnp.int32)
    best = jnp.max(grouped, axis=1)
    position = jax.lax.broadcasted_iota(jnp.int32, grouped.shape, 1)
    arg = jnp.min(jnp.where(grouped == best[:, None], position, grouped.shape[1]), axis=1)
    return best, arg


def materialise(tree):
    """`tree` (a pytree of arrays) unchanged, computed before anything reads it.

    XLA:CPU fuses a reduction into the gathers or broadcasts that read its result and
    then redoes the reduction at every read (ten times over at a face of the triple
    level); `jax.lax.optimization_barrier` does not stop it there. A conditional does:
    its operands are buffers. The predicate is always true but depends on the data, so
    the compiler keeps it; the other branch never runs."""
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves or any(leaf.size == 0 for leaf in leaves):
        return tree
    first = leaves[0].reshape(-1)[0]
    bits = (jax.lax.bitcast_convert_type(first, jnp.int32) if first.dtype == jnp.float32
            else first.astype(jnp.int32))
    return jax.lax.cond((bits | 1) != 0, lambda t: t,
                        lambda t: jax.tree_util.tree_map(jnp.zeros_like, t), tree)


def _route(key, arg: jnp.ndarray, g: jnp.ndarray) -> jnp.ndarray:
    """dx f[R, ...]: each group's gradient g f[G, ...] sent to the row at arg[G, ...]."""
    inv_groups, inv_positions, padded = _inverse(key)
    if padded:
        arg, g = _pad_group(arg, -1), _pad_group(g, 0)
    read_arg, read_g = materialise((arg[inv_groups], g[inv_groups]))
    hit = read_arg == _trailing(inv_positions, read_arg)
    return jnp.sum(jnp.where(hit, read_g, jnp.zeros((), g.dtype)), axis=1)


@functools.lru_cache(maxsize=None)
def _take_sum_fn(key) -> Callable:
    table, _ = _TABLES[key]

    @jax.custom_vjp
    def take_sum(x):
        return jnp.sum(x[table], axis=1)

    def bwd(_, g):
        inv_groups, _, padded = _inverse(key)
        if padded:
            g = _pad_group(g, 0)
        return (materialise(jnp.sum(materialise(g[inv_groups]), axis=1)),)

    take_sum.defvjp(lambda x: (take_sum(x), None), bwd)
    return take_sum


def take_sum(key, x: jnp.ndarray) -> jnp.ndarray:
    """f[G, ...]: per group of table `key` (int[G, c]), the sum of x f[R, ...] over its rows."""
    return _take_sum_fn(key)(x)


@functools.lru_cache(maxsize=None)
def _group_max_fn(key) -> Callable:
    table, _ = _TABLES[key]

    @jax.custom_vjp
    def group_max(x):
        return _max(x[table])

    def fwd(x):
        best, arg = materialise(_max_arg(materialise(x[table])))
        return best, arg

    def bwd(arg, g):
        return (materialise(_route(key, arg, g)),)

    group_max.defvjp(fwd, bwd)
    return group_max


def group_max(key, x: jnp.ndarray) -> jnp.ndarray:
    """f[G, ...]: per group of table `key` (int[G, c]), the max of x f[R, ...] over its
    rows (-inf rows allowed: -inf where all are). Gradient: to one maximal row."""
    return _group_max_fn(key)(x)


@functools.lru_cache(maxsize=None)
def _face_positions(holding_key, faces_key) -> tuple[np.ndarray, np.ndarray]:
    """(back int[M, k]: the flat index f * c + p at which row m is the entry p of its
    face i = f; read int[F, c]: the flat index m * k + i of row m = holding[f, p]'s face
    i = f). Both tables are bijections of the M * k = F * c (row, face) incidences."""
    holding, faces = _TABLES[holding_key][0], _TABLES[faces_key][0]
    if holding.size != faces.size:
        raise ValueError(f"tables {holding_key!r} and {faces_key!r} do not match")
    k, c = faces.shape[1], holding.shape[1]
    back = np.full(faces.shape, -1, np.int32)
    read = np.full(holding.shape, -1, np.int32)
    for m, i in np.ndindex(*faces.shape):  # host side, once per table
        p = np.flatnonzero(holding[faces[m, i]] == m)
        if p.size != 1:
            raise ValueError(f"tables {holding_key!r} and {faces_key!r} do not match")
        back[m, i], read[faces[m, i], p[0]] = faces[m, i] * c + p[0], m * k + i
    if np.any(read < 0):
        raise ValueError(f"tables {holding_key!r} and {faces_key!r} do not match")
    return back, read


@functools.lru_cache(maxsize=None)
def _exclusive_max_fn(holding_key, faces_key) -> Callable:
    holding, faces = _TABLES[holding_key][0], _TABLES[faces_key][0]
    back, read = _face_positions(holding_key, faces_key)
    (num_faces, c), k = holding.shape, faces.shape[1]
    inf = -jnp.inf

    @jax.custom_vjp
    def exclusive_max(x):  # undifferentiated: no argmax is kept
        grouped = x[holding]  # [F, c, ...]
        first = _max(grouped)
        is_first = grouped == first[:, None]
        rest = _max(jnp.where(is_first, jnp.array(inf, x.dtype), grouped))
        second = jnp.where(is_first.sum(axis=1) > 1, first, rest)
        first, second = first[faces], second[faces]  # [M, k, ...]
        return _max(jnp.where(x[:, None] >= first, second, first))

    def face_major(values, arg1):  # f[F, c, ...]: per entry, the largest of the others
        first, second = values
        slot = jax.lax.broadcasted_iota(jnp.int32, (num_faces, c) + first.shape[1:], 1)
        return jnp.where(slot == arg1[:, None], second[:, None], first[:, None])

    def fwd(x):
        grouped = materialise(x[holding])
        first, arg1 = materialise(_max_arg(grouped))
        slot = jax.lax.broadcasted_iota(jnp.int32, grouped.shape, 1)
        second, arg2 = materialise(_max_arg(jnp.where(slot == arg1[:, None],
                                                      jnp.array(inf, x.dtype), grouped)))
        others = materialise(_rows(face_major((first, second), arg1), back))  # [M, k, ...]
        pooled, choice = materialise(_max_arg(others))
        return pooled, (arg1, arg2, choice)

    def bwd(residuals, g):
        arg1, arg2, choice = residuals
        zero = jnp.zeros((), g.dtype)
        slot = jax.lax.broadcasted_iota(jnp.int32, (g.shape[0], k) + g.shape[1:], 1)
        chosen = jnp.where(slot == choice[:, None], g[:, None], zero)  # [M, k, ...]
        chosen = materialise(_rows(chosen, read))  # [F, c, ...]: per face, its readers
        slot = jax.lax.broadcasted_iota(jnp.int32, chosen.shape, 1)
        own = slot == arg1[:, None]  # the reader is the face's largest: it read the second
        g1, g2 = materialise((jnp.sum(jnp.where(own, zero, chosen), axis=1),
                              jnp.sum(jnp.where(own, chosen, zero), axis=1)))
        dx = materialise(jnp.where(own, g1[:, None], zero)
                         + jnp.where(slot == arg2[:, None], g2[:, None], zero))
        return (materialise(jnp.sum(_rows(dx, back), axis=1)),)

    exclusive_max.defvjp(fwd, bwd)
    return exclusive_max


def _rows(x: jnp.ndarray, flat: np.ndarray) -> jnp.ndarray:
    """f[P, Q, ...]: the rows `flat` int[P, Q] of x f[A, B, ...] flattened to [A * B, ...]."""
    return x.reshape((-1,) + x.shape[2:])[flat]


def _max(grouped: jnp.ndarray) -> jnp.ndarray:
    """f[G, ...]: max over axis 1 of grouped f[G, c, ...]; -inf where c = 0."""
    return jnp.max(grouped, axis=1, initial=-jnp.inf)


def exclusive_max(holding_key, faces_key, x: jnp.ndarray) -> jnp.ndarray:
    """f[M, ...]: per row m of x f[M, ...], the max over every other row sharing a face
    with it (-inf rows allowed; -inf where there is none).

    holding_key names the table int[F, c] of the rows holding each face, faces_key the
    table int[M, k] of each row's faces (`nerp_jax.kgnn.level_faces`). Per face it keeps
    the largest and second largest row, and each row reads, per face, the largest of
    the others. Gradient: to one maximal row.
    """
    return _exclusive_max_fn(holding_key, faces_key)(x)
