"""Local 1-2-3-GNN graph encoder f_Theta (Morris et al. 2019) with max aggregation.

It reads the three levels of `nerp_jax.graph.SceneGraph`: level 1 works on the N object
slots of the fully connected scene graph, level 2 on all unordered pairs of slots,
level 3 on all unordered triples. A k-set is valid when every member is a valid object.
The local neighbourhood of a k-set is every valid k-set that shares k-1 members with it
(for k = 1: every other valid object): the edges of its level's graph. Each level applies
`layers_per_level` layers of

    f <- relu(f W1 + b + max_{g in N_L(s)} f(g) W2)

(`nerp_jax.graph.neighbour_max`); an empty neighbourhood contributes 0. Aggregation
"segment" computes every max as a `jraph.GraphNetwork` with `jraph.segment_max` over the
level's edges (`nerp_jax.graph.max_message_passing`); "faces" (the default, several
times faster) computes the same values through the (k-1)-faces the neighbours share.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp
import jraph

from nerp_jax.graph import AGGREGATIONS, SceneGraph, member_max, neighbour_max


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
