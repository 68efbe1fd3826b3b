"""Local 1-2-3-GNN graph encoder f_Theta (Morris et al. 2019) with max aggregation.

It reads the three levels of `nerp_jax.graph.SceneGraph`: level 1 works on the N object
slots of the fully connected scene graph, level 2 on all unordered pairs of slots,
level 3 on all unordered triples. A k-set is valid when every member is a valid object.
The local neighbourhood of a k-set is every valid k-set that shares k-1 members with it
(for k = 1: every other valid object): the edges of its level's graph. Each level applies
`layers_per_level` layers of

    f <- relu(f W1 + b + max_{g in N_L(s)} f(g) W2)

(`neighbour_max`); an empty neighbourhood contributes 0. Aggregation
"segment" computes every max as a `jraph.GraphNetwork` with `jraph.segment_max` over the
level's edges (`nerp_jax.graph.max_message_passing`), one scene at a time; "faces" (the
default, several times faster) computes the same values through the (k-1)-faces the
neighbours share (`face_max`), on a batch of scenes at once.

The "faces" encoder keeps every level k-set-major, f[M, B, D] (B scenes), so each static
gather moves whole rows of B*D floats, and it applies the first layer of the pair and
triple levels in parts: their input [max, mean, geometry] times a kernel is
max W_max + mean W_mean + geometry W_geometry, and the mean of the members' (or
sub-pairs') embeddings times W_mean is the mean of the members' h W_mean, computed once
per member instead of once per k-set (the max part stays: a max does not commute with a
linear map). Same parameters, same values up to float rounding. Its gathers and maxes
over the static k-set tables go through `nerp_jax.static_rows`, whose gradients are
gathers too (no scatter-add): the same values, a cheaper backward pass.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax.numpy as jnp
import jraph
import numpy as np

from nerp_jax import static_rows
from nerp_jax.graph import (SceneGraph, empty_max_to_zero, kset_index, masked_segment_max,
                            max_message_passing)

AGGREGATIONS = ("faces", "segment")  # ways `neighbour_max` and `member_max` compute a max


def level_faces(num_nodes: int, arity: int) -> tuple[np.ndarray, np.ndarray]:
    """Static face tables of the k-set level (k = arity in 1, 2, 3) of N slots.

    A face of a k-set is one of its (k-1)-subsets (the empty set for k = 1); two k-sets
    are neighbours on their level exactly when they share a face.

    Returns:
      (holding int32[F, N-k+1]: the k-sets holding each face, faces int32[M, k]: the
      faces of each k-set), indices into the level's nodes and into the F faces
      (k = 2: the faces are the slots; k = 3: the pairs of `nerp_jax.graph.kset_index`).
    """
    index = kset_index(num_nodes)
    if arity == 1:
        return (np.arange(num_nodes, dtype=np.int32)[None],
                np.zeros((num_nodes, 1), np.int32))
    if arity == 2:
        return index.pairs_of_slot, index.pairs
    if arity == 3:
        return index.triples_of_pair, index.triple_subpairs
    raise ValueError(f"arity must be 1, 2 or 3, got {arity!r}")


def _table(num_nodes: int, name: str, arity: int) -> tuple:
    """The `nerp_jax.static_rows` key of a static table of the k-set level (k = arity):
    "holding" and "faces" (`level_faces`), "slots" (the k-sets holding each slot, k = 2,
    3) and "members" (the rows of the level below each k-set pools, k = 2, 3)."""
    key = (num_nodes, name, arity)
    _register(key)
    return key


@functools.lru_cache(maxsize=None)
def _register(key: tuple) -> None:
    num_nodes, name, arity = key
    index = kset_index(num_nodes)
    sizes = (num_nodes, len(index.pairs), len(index.triples))  # k-sets per level
    below = (1,) + sizes
    if name == "holding":
        table, rows = level_faces(num_nodes, arity)[0], sizes[arity - 1]
    elif name == "faces":
        table, rows = level_faces(num_nodes, arity)[1], below[arity - 1]
    elif name == "slots":
        table = index.pairs_of_slot if arity == 2 else index.triples_of_slot
        rows = sizes[arity - 1]
    else:  # "members"
        table = index.pairs if arity == 2 else index.triple_subpairs
        rows = sizes[arity - 2]
    static_rows.register_table(key, table, rows)


def neighbour_max(level: jraph.GraphsTuple, values: jnp.ndarray, num_nodes: int,
                  aggregation: str = "faces") -> jnp.ndarray:
    """Max of `values` over each k-set's valid neighbours on a `SceneGraph` level.

    Equal to `max_message_passing(level, values)` (aggregation "segment", which runs it):
    0 where a k-set has no valid neighbour or is itself invalid. "faces" never forms the
    E edge messages (`face_max`).

    Args:
      level: one level of a SceneGraph of N = num_nodes slots (nodes["mask"] bool[M];
        nodes["members"] int[M, k] except on the object level, k = 1).
      values: f[M, D].
      aggregation: "faces" or "segment".

    Returns:
      f[M, D].
    """
    if aggregation == "segment":
        return max_message_passing(level, values)
    if aggregation != "faces":
        raise ValueError(f"aggregation must be one of {AGGREGATIONS}, got {aggregation!r}")
    members = level.nodes.get("members")
    return face_max(values, level.nodes["mask"], num_nodes,
                    1 if members is None else members.shape[-1])


def _valid(valid: jnp.ndarray, values: jnp.ndarray) -> jnp.ndarray:
    """valid bool[M, ...] broadcast against values f[M, ..., D]."""
    return valid.reshape(valid.shape + (1,) * (values.ndim - valid.ndim))


def face_max(values: jnp.ndarray, valid: jnp.ndarray, num_nodes: int,
             arity: int) -> jnp.ndarray:
    """Neighbourhood max on the k-set level (k = arity) of N = num_nodes slots, by faces.

    Per face (see `level_faces`) it keeps the largest and second largest value of the
    valid k-sets holding it, and each k-set reads, per face, the largest of the others
    (the second where its own value is the largest). At N = 12 that is 660 rows per
    triple level instead of the 5940 edge messages, and no scatter in the forward pass.

    Args:
      values: f[M, ..., D], the level's k-sets first (any axes between, e.g. scenes).
      valid: bool[M, ...], values' shape without D.

    Returns:
      f[M, ..., D]: the max over each valid k-set's valid neighbours; 0 where there is
      none and on invalid k-sets.
    """
    keep = _valid(valid, values)
    if values.shape[0] == 0:
        return values
    masked = jnp.where(keep, values, jnp.array(-jnp.inf, values.dtype))
    pooled = static_rows.exclusive_max(_table(num_nodes, "holding", arity),
                                       _table(num_nodes, "faces", arity), masked)
    return empty_max_to_zero(jnp.where(keep, pooled, -jnp.inf))


def slot_max(values: jnp.ndarray, valid: jnp.ndarray, num_nodes: int,
             arity: int) -> jnp.ndarray:
    """f[N, ..., D]: per slot, the max of values f[M, ..., D] over the valid k-sets
    (valid bool[M, ...], k = arity in 2, 3) holding it; 0 where there is none."""
    masked = jnp.where(_valid(valid, values), values, jnp.array(-jnp.inf, values.dtype))
    return empty_max_to_zero(static_rows.group_max(_table(num_nodes, "slots", arity), masked))


def member_max(level: jraph.GraphsTuple, values: jnp.ndarray, num_nodes: int,
               aggregation: str = "faces") -> jnp.ndarray:
    """f[N, D]: per slot, the max of `values` f[M, D] over the valid k-sets holding it.

    0 where there is none. "segment": a segment max over the membership edges
    (k-set -> member slot, from level.nodes["members"] int[M, k]); "faces": a gather of
    the static table of the k-sets holding each slot (`nerp_jax.graph.KSetIndex`), then a max.
    """
    members, valid = level.nodes["members"], level.nodes["mask"]
    if aggregation == "segment":
        arity = members.shape[-1]
        set_of_edge = jnp.repeat(jnp.arange(members.shape[0]), arity)
        return masked_segment_max(values[set_of_edge], members.reshape(-1),
                                  valid[set_of_edge], num_nodes)
    if aggregation != "faces":
        raise ValueError(f"aggregation must be one of {AGGREGATIONS}, got {aggregation!r}")
    return slot_max(values, valid, num_nodes, members.shape[-1])


class KSetLayer(nn.Module):
    """One local k-GNN layer: relu(f W1 + b + max_{neighbours} f W2), zero on invalid sets."""

    features: int  # output width
    num_slots: int  # N, object slots of the scene graph
    aggregation: str = "faces"  # how the neighbourhood max is computed (`neighbour_max`)

    @nn.compact
    def __call__(self, level: jraph.GraphsTuple, h: jnp.ndarray) -> jnp.ndarray:
        """level: one level of a SceneGraph (nodes["mask"] bool[M]); h f32[M, D] -> f32[M, features]."""
        own = nn.Dense(self.features, name="self")(h)
        message = nn.Dense(self.features, use_bias=False, name="neighbour")(h)
        pooled = neighbour_max(level, message, self.num_slots, self.aggregation)
        return jnp.where(level.nodes["mask"][:, None], nn.relu(own + pooled), 0.0)


class _Linear(nn.Module):
    """The parameters of an `nn.Dense` (same names, shapes and initialisers), unapplied."""

    features: int  # output width
    use_bias: bool = True

    @nn.compact
    def __call__(self, in_features: int) -> tuple[jnp.ndarray, jnp.ndarray | None]:
        """-> (kernel f32[in_features, features], bias f32[features] or None)."""
        kernel = self.param("kernel", nn.initializers.lecun_normal(),
                            (in_features, self.features), jnp.float32)
        bias = (self.param("bias", nn.initializers.zeros_init(), (self.features,),
                           jnp.float32) if self.use_bias else None)
        return kernel, bias


class KSetWeights(nn.Module):
    """The parameters of a `KSetLayer` ("self": kernel and bias, "neighbour": kernel)."""

    features: int  # output width

    @nn.compact
    def __call__(self, in_features: int) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
        """-> (W1 f32[in_features, features], b f32[features], W2 f32[in_features, features])."""
        w_self, bias = _Linear(self.features, name="self")(in_features)
        w_neighbour, _ = _Linear(self.features, use_bias=False, name="neighbour")(in_features)
        return w_self, bias, w_neighbour


def _kset_layer(own: jnp.ndarray, message: jnp.ndarray, valid: jnp.ndarray,
                num_slots: int, arity: int) -> jnp.ndarray:
    """relu(own + face max of message), zero on invalid k-sets.

    own, message f32[M, B, F] (own with its bias), valid bool[M, B] -> f32[M, B, F].
    """
    pooled = face_max(message, valid, num_slots, arity)
    return jnp.where(valid[..., None], nn.relu(own + pooled), 0.0)


class KGNNEncoder(nn.Module):
    """f_Theta: per-object embeddings z from the aligned scene graph.

    Levels: k = 1 on objects, k = 2 on pairs, k = 3 on triples (see module docstring).
    Initial k-set features (Morris et al.'s hierarchical variant, with geometry in place
    of the isomorphism type, which is constant on a complete graph):
      pair {a,b}:     [max(h1_a, h1_b), mean(h1_a, h1_b), pair geometry (10)]
      triple {a,b,c}: [max, mean of h2 over its three 2-subsets, triple geometry (6)]
    Flow back to the objects (the paper is silent; this is our choice):
      z_i = relu(W [h1_i, max_{valid pairs P with i in P} h2_P,
                     max_{valid triples T with i in T} h3_T] + b)
    so each z_i sees the pair and triple embeddings it takes part in; max keeps it
    permutation equivariant, and an empty set of pairs/triples contributes 0. z of a
    padding slot is 0 and padding never reaches a valid output.

    Both aggregations have the same parameters and give the same values (to float
    rounding). "faces" also takes a batch of scenes (every SceneGraph array with a
    leading axis B, e.g. `jax.vmap(scene_graph_from_nodes)`), which is much faster than
    a jax.vmap over one-scene calls; "segment" takes one scene.
    """

    hidden: int  # width of every level's embeddings and of z
    layers_per_level: int = 2  # k-GNN layers at each level k = 1, 2, 3
    aggregation: str = "faces"  # how every max is computed: "faces" or "segment"

    @nn.compact
    def __call__(self, graph: SceneGraph) -> jnp.ndarray:
        """graph: SceneGraph of N slots -> z f32[N, hidden] (f32[B, N, hidden] for a batch)."""
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(f"aggregation must be one of {AGGREGATIONS}, "
                             f"got {self.aggregation!r}")
        if self.aggregation == "segment":
            if graph.objects.nodes["mask"].ndim != 1:
                raise ValueError("aggregation 'segment' encodes one scene; jax.vmap it over "
                                 "a batch")
            return self._segment(graph)
        return self._faces(graph)

    def _faces(self, graph: SceneGraph) -> jnp.ndarray:
        """The "faces" encoder, k-set-major: every level's arrays are [M, B, ...]."""
        mask = graph.objects.nodes["mask"]
        batched = mask.ndim == 2

        def major(x):  # [B, M, ...] (or [M, ...] for one scene) -> [M, B, ...]
            return jnp.swapaxes(x, 0, 1) if batched else x[:, None]

        n = graph.num_slots
        index = kset_index(n)
        valid1, valid2, valid3 = (major(level.nodes["mask"])
                                  for level in (graph.objects, graph.pairs, graph.triples))
        h = jnp.where(valid1[..., None], major(graph.objects.nodes["features"]), 0.0)

        def layer(name, x, valid, arity):  # one KSetLayer on x f32[M, B, D]
            w_self, bias, w_neighbour = KSetWeights(self.hidden, name=name)(x.shape[-1])
            return _kset_layer(x @ w_self + bias, x @ w_neighbour, valid, n, arity)

        def first_layer(name, below, members, geometry, valid, arity):
            """Layer 0 of the pair (arity 2) or triple (arity 3) level, in parts.

            below f32[Mb, B, D]: the level below's embeddings; members int[M, arity]:
            the rows of `below` each k-set pools ([max, mean] of them); geometry
            f32[M, B, g]. The pre-activations are max(below[members]) W_max + the mean
            of (below W_mean)[members] + geometry W_geometry, for W = W1 and W2, when
            the level has more k-sets than the level below has rows (else, at a few
            slots, the concatenated input times W: fewer, larger ops).
            """
            d = below.shape[-1]
            w_self, bias, w_neighbour = KSetWeights(self.hidden, name=name)(
                2 * d + geometry.shape[-1])
            key = _table(n, "members", arity)
            pooled = static_rows.group_max(key, below)
            if members.shape[0] <= below.shape[0]:  # few k-sets (small N): one matmul each
                mean = static_rows.take_sum(key, below) / members.shape[1]
                x = jnp.concatenate([pooled, mean, geometry], axis=-1)
                return _kset_layer(x @ w_self + bias, x @ w_neighbour, valid, n, arity)

            def part(w):
                mean = static_rows.take_sum(key, below @ w[d:2 * d]) / members.shape[1]
                return pooled @ w[:d] + mean + geometry @ w[2 * d:]

            return _kset_layer(part(w_self) + bias, part(w_neighbour), valid, n, arity)

        def run_level(name, h, valid, arity, start=0):
            for i in range(start, self.layers_per_level):
                h = layer(f"{name}_{i}", h, valid, arity)
            return h

        h1 = run_level("node", h, valid1, 1)
        h2 = run_level("pair", first_layer("pair_0", h1, index.pairs,
                                           major(graph.pairs.nodes["geometry"]), valid2, 2),
                       valid2, 2, start=1)
        h3 = run_level("triple", first_layer("triple_0", h2, index.triple_subpairs,
                                             major(graph.triples.nodes["geometry"]),
                                             valid3, 3),
                       valid3, 3, start=1)
        readout = jnp.concatenate(
            [h1, slot_max(h2, valid2, n, 2), slot_max(h3, valid3, n, 3)], axis=-1)
        z = nn.relu(nn.Dense(self.hidden, name="readout")(readout))
        z = jnp.where(valid1[..., None], z, 0.0)  # [N, B, hidden]
        return jnp.swapaxes(z, 0, 1) if batched else z[:, 0]

    def _segment(self, graph: SceneGraph) -> jnp.ndarray:
        """The "segment" encoder on one scene (the reference the "faces" one equals)."""
        objects, pairs, triples = graph.objects, graph.pairs, graph.triples
        n = graph.num_slots

        def run_level(level, h, name):
            h = jnp.where(level.nodes["mask"][:, None], h, 0.0)
            for layer in range(self.layers_per_level):
                h = KSetLayer(self.hidden, n, self.aggregation,
                              name=f"{name}_{layer}")(level, h)
            return h

        h1 = run_level(objects, objects.nodes["features"], "node")
        members = h1[pairs.nodes["members"]]
        h2 = run_level(pairs, jnp.concatenate(
            [members.max(axis=1), members.mean(axis=1), pairs.nodes["geometry"]], axis=-1),
            "pair")
        subsets = h2[triples.nodes["subsets"]]
        h3 = run_level(triples, jnp.concatenate(
            [subsets.max(axis=1), subsets.mean(axis=1), triples.nodes["geometry"]], axis=-1),
            "triple")

        readout = jnp.concatenate(
            [h1, member_max(pairs, h2, n, self.aggregation),
             member_max(triples, h3, n, self.aggregation)], axis=-1)
        z = nn.relu(nn.Dense(self.hidden, name="readout")(readout))
        return jnp.where(objects.nodes["mask"][:, None], z, 0.0)
