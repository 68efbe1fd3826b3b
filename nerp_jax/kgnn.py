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
level's edges (`nerp_jax.graph.max_message_passing`); "faces" (the default, several
times faster) computes the same values through the (k-1)-faces the neighbours share.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp
import jraph
import numpy as np

from nerp_jax.graph import (SceneGraph, empty_max_to_zero, kset_index, mask_messages,
                            masked_segment_max, max_message_passing)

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


def neighbour_max(level: jraph.GraphsTuple, values: jnp.ndarray, num_nodes: int,
                  aggregation: str = "faces") -> jnp.ndarray:
    """Max of `values` over each k-set's valid neighbours on a `SceneGraph` level.

    Equal to `max_message_passing(level, values)` (aggregation "segment", which runs it):
    0 where a k-set has no valid neighbour or is itself invalid. "faces" never forms the
    E edge messages: per face (see `level_faces`) it keeps the largest and second largest value of the
    valid k-sets holding it, and each k-set reads, per face, the largest of the others
    (the second where its own value is the largest). At N = 12 that is 660 rows per
    triple level instead of 5940, and no scatter in the forward or backward pass.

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
    holding, faces = level_faces(num_nodes, 1 if members is None else members.shape[-1])
    masked = mask_messages(values, level.nodes["mask"])
    grouped = masked[holding]  # [F, c, D]
    first = jnp.max(grouped, axis=1, initial=-jnp.inf)
    is_first = grouped == first[:, None]
    rest = jnp.max(jnp.where(is_first, -jnp.inf, grouped), axis=1, initial=-jnp.inf)
    second = jnp.where(is_first.sum(axis=1) > 1, first, rest)
    others = jnp.where(masked[:, None] >= first[faces], second[faces], first[faces])
    pooled = jnp.max(others, axis=1, initial=-jnp.inf)
    return empty_max_to_zero(jnp.where(level.nodes["mask"][:, None], pooled, -jnp.inf))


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
    index = kset_index(num_nodes)
    holding = index.pairs_of_slot if members.shape[-1] == 2 else index.triples_of_slot
    masked = mask_messages(values, valid)
    return empty_max_to_zero(jnp.max(masked[holding], axis=1, initial=-jnp.inf))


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
    """

    hidden: int  # width of every level's embeddings and of z
    layers_per_level: int = 2  # k-GNN layers at each level k = 1, 2, 3
    aggregation: str = "faces"  # how every max is computed: "faces" or "segment"

    @nn.compact
    def __call__(self, graph: SceneGraph) -> jnp.ndarray:
        """graph: SceneGraph of N slots -> z f32[N, hidden]."""
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(f"aggregation must be one of {AGGREGATIONS}, "
                             f"got {self.aggregation!r}")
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
