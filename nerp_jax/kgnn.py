"""Local 1-2-3-GNN graph encoder f_Theta (Morris et al. 2019) with max aggregation.

Level 1 works on the N object slots of the fully connected scene graph, level 2 on all
unordered pairs of slots, level 3 on all unordered triples. A k-set is valid when every
member is a valid object. The local neighbourhood of a k-set is every valid k-set that
shares k-1 members with it (for k = 1: every other valid object). Each level applies
`layers_per_level` layers of

    f <- relu(f W1 + b + max_{g in N_L(s)} f(g) W2)

with the max taken by `jraph.segment_max` over a static edge list; an empty
neighbourhood contributes 0. All index structures depend on N only and are built once
on the host (cached numpy constants), so jitted code only gathers and scatters.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import flax.linen as nn
import jax.numpy as jnp
import jraph
import numpy as np

from nerp_jax.graph import fully_connected_edges

PAIR_GEOMETRY_DIM = 10
TRIPLE_GEOMETRY_DIM = 6


@dataclass(frozen=True)
class KSetStructure:
    """Static index lists of the 1-, 2- and 3-set hierarchy for N slots (numpy int32)."""

    num_nodes: int  # N, number of object slots
    node_senders: np.ndarray  # [E1] neighbour slot of each level-1 edge
    node_receivers: np.ndarray  # [E1] receiving slot of each level-1 edge
    pairs: np.ndarray  # [M2, 2] members (a < b) of every unordered pair
    pair_senders: np.ndarray  # [E2] pair sending along a shared-member edge
    pair_receivers: np.ndarray  # [E2] pair receiving
    triples: np.ndarray  # [M3, 3] members (a < b < c) of every unordered triple
    triple_subpairs: np.ndarray  # [M3, 3] index into `pairs` of each 2-subset
    triple_senders: np.ndarray  # [E3] triple sending along a two-shared-members edge
    triple_receivers: np.ndarray  # [E3] triple receiving
    pair_member_of: np.ndarray  # [2*M2] (set, node) incidence: set index ...
    pair_member_node: np.ndarray  # [2*M2] ... and the member node
    triple_member_of: np.ndarray  # [3*M3] (set, node) incidence: set index ...
    triple_member_node: np.ndarray  # [3*M3] ... and the member node


def _share_edges(sets: list[tuple[int, ...]], shared: int) -> tuple[np.ndarray, np.ndarray]:
    """Ordered (sender, receiver) pairs of distinct sets sharing exactly `shared` members."""
    senders, receivers = [], []
    member_sets = [frozenset(s) for s in sets]
    for r, sr in enumerate(member_sets):
        for s, ss in enumerate(member_sets):
            if s != r and len(sr & ss) == shared:
                senders.append(s)
                receivers.append(r)
    return np.asarray(senders, np.int32), np.asarray(receivers, np.int32)


@functools.lru_cache(maxsize=None)
def kset_structure(num_nodes: int) -> KSetStructure:
    """Builds (once per N, host side) the static 2-/3-set index lists for N slots."""
    if int(num_nodes) != num_nodes or num_nodes < 1:
        raise ValueError(f"num_nodes must be a positive integer, got {num_nodes!r}")
    n = int(num_nodes)
    pairs = list(itertools.combinations(range(n), 2))
    triples = list(itertools.combinations(range(n), 3))
    pair_index = {p: i for i, p in enumerate(pairs)}
    subpairs = [[pair_index[q] for q in itertools.combinations(t, 2)] for t in triples]
    node_s, node_r = fully_connected_edges(n)
    pair_s, pair_r = _share_edges(pairs, 1)
    triple_s, triple_r = _share_edges(triples, 2)
    return KSetStructure(
        num_nodes=n,
        node_senders=node_s,
        node_receivers=node_r,
        pairs=np.asarray(pairs, np.int32).reshape(-1, 2),
        pair_senders=pair_s,
        pair_receivers=pair_r,
        triples=np.asarray(triples, np.int32).reshape(-1, 3),
        triple_subpairs=np.asarray(subpairs, np.int32).reshape(-1, 3),
        triple_senders=triple_s,
        triple_receivers=triple_r,
        pair_member_of=np.repeat(np.arange(len(pairs), dtype=np.int32), 2),
        pair_member_node=np.asarray(pairs, np.int32).reshape(-1),
        triple_member_of=np.repeat(np.arange(len(triples), dtype=np.int32), 3),
        triple_member_node=np.asarray(triples, np.int32).reshape(-1),
    )


def masked_segment_max(
    data: jnp.ndarray, segment_ids: np.ndarray, valid: jnp.ndarray, num_segments: int
) -> jnp.ndarray:
    """Max of `data` rows per segment over rows with `valid`; 0 for segments with none.

    Args:
      data: f32[E, D] one row per edge.
      segment_ids: int[E] receiving segment of each row (static or traced).
      valid: bool[E] rows that take part.
      num_segments: S, static.

    Returns:
      f32[S, D], finite whenever `data` is.
    """
    if data.shape[0] == 0:
        return jnp.zeros((num_segments,) + data.shape[1:], data.dtype)
    masked = jnp.where(valid[:, None], data, -jnp.inf)
    out = jraph.segment_max(masked, jnp.asarray(segment_ids), num_segments)
    has_any = jraph.segment_max(valid.astype(jnp.int32), jnp.asarray(segment_ids), num_segments)
    return jnp.where(has_any[:, None] > 0, out, 0.0)


class KSetLayer(nn.Module):
    """One local k-GNN layer: relu(f W1 + b + max_{neighbours} f W2), zero on invalid sets."""

    features: int  # output width

    @nn.compact
    def __call__(self, h, valid, senders, receivers):
        """h f32[M,D], valid bool[M], senders/receivers int[E] -> f32[M, features]."""
        own = nn.Dense(self.features, name="self")(h)
        message = nn.Dense(self.features, use_bias=False, name="neighbour")(h)
        edge_valid = valid[senders] & valid[receivers]
        pooled = masked_segment_max(message[senders], receivers, edge_valid, h.shape[0])
        return jnp.where(valid[:, None], nn.relu(own + pooled), 0.0)


def _pair_geometry(nodes: jnp.ndarray, pairs: np.ndarray) -> jnp.ndarray:
    """f32[M2, 10] symmetric geometry of each pair {a, b} from [now, target] centroids.

    |now_a - now_b| (3), |tgt_a - tgt_b| (3), their norms (2), and the min and max of the
    cross distances |now_a - tgt_b|, |now_b - tgt_a| (2: "my goal is where you are").
    """
    now, tgt = nodes[:, :3], nodes[:, 3:]
    a, b = pairs[:, 0], pairs[:, 1]
    d_now = jnp.abs(now[a] - now[b])
    d_tgt = jnp.abs(tgt[a] - tgt[b])
    cross_ab = _safe_norm(now[a] - tgt[b])
    cross_ba = _safe_norm(now[b] - tgt[a])
    return jnp.concatenate(
        [
            d_now,
            d_tgt,
            _safe_norm(d_now)[:, None],
            _safe_norm(d_tgt)[:, None],
            jnp.minimum(cross_ab, cross_ba)[:, None],
            jnp.maximum(cross_ab, cross_ba)[:, None],
        ],
        axis=-1,
    )


def _triple_geometry(pair_geometry: jnp.ndarray, subpairs: np.ndarray) -> jnp.ndarray:
    """f32[M3, 6]: sorted member distances now (3) and at target (3) of each triple."""
    d_now = jnp.sort(pair_geometry[subpairs, 6], axis=-1)
    d_tgt = jnp.sort(pair_geometry[subpairs, 7], axis=-1)
    return jnp.concatenate([d_now, d_tgt], axis=-1)


def _safe_norm(x: jnp.ndarray) -> jnp.ndarray:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    sq = jnp.sum(x * x, axis=-1)
    safe = jnp.where(sq > 0.0, sq, 1.0)
    return jnp.where(sq > 0.0, jnp.sqrt(safe), 0.0)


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

    @nn.compact
    def __call__(self, nodes: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
        """nodes f32[N,6] (m), mask bool[N] -> z f32[N, hidden]."""
        n = nodes.shape[0]
        st = kset_structure(n)
        nodes = jnp.where(mask[:, None], nodes, 0.0)

        h1 = nodes
        for layer in range(self.layers_per_level):
            h1 = KSetLayer(self.hidden, name=f"node_{layer}")(
                h1, mask, st.node_senders, st.node_receivers
            )

        pair_valid = mask[st.pairs[:, 0]] & mask[st.pairs[:, 1]]
        pair_geom = _pair_geometry(nodes, st.pairs)
        members = h1[st.pairs]
        h2 = jnp.concatenate([members.max(axis=1), members.mean(axis=1), pair_geom], axis=-1)
        h2 = jnp.where(pair_valid[:, None], h2, 0.0)
        for layer in range(self.layers_per_level):
            h2 = KSetLayer(self.hidden, name=f"pair_{layer}")(
                h2, pair_valid, st.pair_senders, st.pair_receivers
            )

        triple_valid = mask[st.triples].all(axis=1)
        subsets = h2[st.triple_subpairs]
        h3 = jnp.concatenate(
            [
                subsets.max(axis=1),
                subsets.mean(axis=1),
                _triple_geometry(pair_geom, st.triple_subpairs),
            ],
            axis=-1,
        )
        h3 = jnp.where(triple_valid[:, None], h3, 0.0)
        for layer in range(self.layers_per_level):
            h3 = KSetLayer(self.hidden, name=f"triple_{layer}")(
                h3, triple_valid, st.triple_senders, st.triple_receivers
            )

        pair_to_node = masked_segment_max(
            h2[st.pair_member_of], st.pair_member_node, pair_valid[st.pair_member_of], n
        )
        triple_to_node = masked_segment_max(
            h3[st.triple_member_of], st.triple_member_node, triple_valid[st.triple_member_of], n
        )
        readout = jnp.concatenate([h1, pair_to_node, triple_to_node], axis=-1)
        z = nn.relu(nn.Dense(self.hidden, name="readout")(readout))
        return jnp.where(mask[:, None], z, 0.0)

