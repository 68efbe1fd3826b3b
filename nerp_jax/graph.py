"""Current-target aligned scene graph (NeRP's GraphGen) with its 1-2-3 k-set levels.

Vertex i of the graph is the aligned object pair i: its features are
[observed centroid now (3), observed centroid at target (3)] in metres, world frame.
The object graph is fully connected over valid objects. The local 1-2-3-GNN f_Theta
(nerp_jax.kgnn) also works on the higher levels of the same scene: every unordered pair
and triple of slots is a node of its level's graph, joined to the k-sets that share k-1
of its members. `SceneGraph` holds the three levels as `jraph.GraphsTuple`s.

Shapes are static: every level covers all k-subsets of the N slots and carries node and
edge masks, so padding never changes the structure and everything jits and vmaps. The
index lists depend on N only; they are built once per N on the host (cached numpy
constants), so building the graph inside jitted code is a few gathers. The same tables
let `nerp_jax.kgnn.neighbour_max` compute a level's neighbourhood max through the (k-1)-faces that
neighbours share, without forming the edge messages.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import Callable

import jax.numpy as jnp
import jraph
import numpy as np
from flax import struct

from nerp_jax.types import Observation

NODE_FEATURE_DIM = 6
PAIR_GEOMETRY_DIM = 10
TRIPLE_GEOMETRY_DIM = 6


@functools.lru_cache(maxsize=None)
def fully_connected_edges(num_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Static edge list of the complete directed graph without self loops.

    Args:
      num_nodes: N, number of node slots (>= 1).

    Returns:
      (senders, receivers): int32[N*(N-1)] each, every ordered pair (s, r) with s != r,
      grouped by receiver. Read-only numpy arrays (host constants for jitted code).
    """
    _check_num_nodes(num_nodes)
    receivers, senders = np.nonzero(~np.eye(num_nodes, dtype=bool))
    return _read_only(senders), _read_only(receivers)


@dataclass(frozen=True)
class KSetIndex:
    """Static index lists of the 2- and 3-set levels for N slots (read-only numpy int32)."""

    pairs: np.ndarray  # [M2, 2] members (a < b) of every unordered pair
    pair_senders: np.ndarray  # [E2] pair sending along a one-shared-member edge
    pair_receivers: np.ndarray  # [E2] pair receiving, grouped by receiver
    triples: np.ndarray  # [M3, 3] members (a < b < c) of every unordered triple
    triple_subpairs: np.ndarray  # [M3, 3] index into `pairs` of each 2-subset
    triple_senders: np.ndarray  # [E3] triple sending along a two-shared-members edge
    triple_receivers: np.ndarray  # [E3] triple receiving, grouped by receiver
    pairs_of_slot: np.ndarray  # [N, N-1] the pairs holding each slot (into `pairs`)
    triples_of_slot: np.ndarray  # [N, (N-1)(N-2)/2] the triples holding each slot
    triples_of_pair: np.ndarray  # [M2, N-2] the triples holding each pair


def _check_num_nodes(num_nodes) -> None:
    if int(num_nodes) != num_nodes or num_nodes < 1:
        raise ValueError(f"num_nodes must be a positive integer, got {num_nodes!r}")


def _read_only(values, shape=(-1,)) -> np.ndarray:
    out = np.asarray(values, np.int32).reshape(shape)
    out.setflags(write=False)
    return out


def _share_edges(sets: list[tuple[int, ...]], shared: int) -> tuple[np.ndarray, np.ndarray]:
    """Ordered (sender, receiver) pairs of distinct sets sharing exactly `shared` members."""
    senders, receivers = [], []
    member_sets = [frozenset(s) for s in sets]
    for r, sr in enumerate(member_sets):
        for s, ss in enumerate(member_sets):
            if s != r and len(sr & ss) == shared:
                senders.append(s)
                receivers.append(r)
    return _read_only(senders), _read_only(receivers)


def _holding(sets: list[tuple[int, ...]], faces: list[tuple[int, ...]]) -> list[list[int]]:
    """Per face, the indices of the sets containing it (increasing)."""
    return [[i for i, s in enumerate(sets) if set(f) <= set(s)] for f in faces]


@functools.lru_cache(maxsize=None)
def kset_index(num_nodes: int) -> KSetIndex:
    """Builds (once per N, host side) the static 2-/3-set index lists for N slots."""
    _check_num_nodes(num_nodes)
    n = int(num_nodes)
    pairs = list(itertools.combinations(range(n), 2))
    triples = list(itertools.combinations(range(n), 3))
    pair_index = {p: i for i, p in enumerate(pairs)}
    subpairs = [[pair_index[q] for q in itertools.combinations(t, 2)] for t in triples]
    pair_senders, pair_receivers = _share_edges(pairs, 1)
    triple_senders, triple_receivers = _share_edges(triples, 2)
    return KSetIndex(
        pairs=_read_only(pairs, (-1, 2)),
        pair_senders=pair_senders,
        pair_receivers=pair_receivers,
        triples=_read_only(triples, (-1, 3)),
        triple_subpairs=_read_only(subpairs, (-1, 3)),
        triple_senders=triple_senders,
        triple_receivers=triple_receivers,
        pairs_of_slot=_read_only(_holding(pairs, [(a,) for a in range(n)]), (n, n - 1)),
        triples_of_slot=_read_only(_holding(triples, [(a,) for a in range(n)]),
                                   (n, (n - 1) * (n - 2) // 2)),
        triples_of_pair=_read_only(_holding(triples, pairs), (len(pairs), max(n - 2, 0))),
    )


@struct.dataclass
class SceneGraph:
    """The aligned scene graph, level by level (a pytree; see `scene_graph_from_nodes`).

    objects: level 1, N nodes {"features": f32[N,6] ([centroid now, at target], m, zero on
      padding), "mask": bool[N]}; an edge for every ordered pair of distinct slots.
    pairs: level 2, M2 = N(N-1)/2 nodes {"members": int32[M2,2] (object slots),
      "geometry": f32[M2,10] (see `pair_geometry`), "mask": bool[M2]}; an edge between
      every two pairs sharing one member.
    triples: level 3, M3 = N(N-1)(N-2)/6 nodes {"members": int32[M3,3], "subsets":
      int32[M3,3] (its three pairs, indices into the pair level), "geometry": f32[M3,6]
      (see `triple_geometry`), "mask": bool[M3]}; an edge between every two triples
      sharing two members.
    A k-set is valid when all its members are; every level has edges {"mask": bool[E]},
    True when both ends are valid. Edges are grouped by receiver; n_node/n_edge are [M]/[E].
    """

    objects: jraph.GraphsTuple
    pairs: jraph.GraphsTuple
    triples: jraph.GraphsTuple

    @property
    def num_slots(self) -> int:
        return self.objects.nodes["mask"].shape[-1]


def _level(nodes: dict, senders: np.ndarray, receivers: np.ndarray) -> jraph.GraphsTuple:
    """One level's GraphsTuple: edge mask from the node mask, static counts."""
    senders, receivers = jnp.asarray(senders), jnp.asarray(receivers)
    valid = nodes["mask"]
    return jraph.GraphsTuple(
        nodes=nodes,
        edges={"mask": valid[senders] & valid[receivers]},
        senders=senders,
        receivers=receivers,
        n_node=jnp.array([valid.shape[0]], jnp.int32),
        n_edge=jnp.array([senders.shape[0]], jnp.int32),
        globals=None,
    )


def scene_graph_from_nodes(features: jnp.ndarray, mask: jnp.ndarray) -> SceneGraph:
    """The scene graph of N object slots from their vertex features.

    Args:
      features: f32[N,6], [centroid now, centroid at target] (m) per slot; padding rows
        may hold anything (they are zeroed).
      mask: bool[N], valid slots.

    Returns:
      SceneGraph. Cheap inside jit: the structure is cached per N; only the masks and the
      pair/triple geometry are computed.
    """
    features, mask = jnp.asarray(features), jnp.asarray(mask)
    if features.ndim != 2 or features.shape[-1] != NODE_FEATURE_DIM:
        raise ValueError(f"nodes must have shape [N, {NODE_FEATURE_DIM}], got {features.shape}")
    if mask.shape != features.shape[:1]:
        raise ValueError(f"mask must have shape [{features.shape[0]}], got {mask.shape}")
    if mask.dtype != jnp.bool_:
        raise ValueError(f"mask must be bool, got {mask.dtype}")
    n = features.shape[0]
    index = kset_index(n)
    features = jnp.where(mask[:, None], features, 0.0).astype(jnp.float32)
    pair_geom = pair_geometry(features, index.pairs)
    pairs, triples = jnp.asarray(index.pairs), jnp.asarray(index.triples)
    subsets = jnp.asarray(index.triple_subpairs)
    return SceneGraph(
        objects=_level({"features": features, "mask": mask}, *fully_connected_edges(n)),
        pairs=_level({"members": pairs, "geometry": pair_geom, "mask": mask[pairs].all(-1)},
                     index.pair_senders, index.pair_receivers),
        triples=_level({"members": triples, "subsets": subsets,
                        "geometry": triple_geometry(pair_geom, subsets),
                        "mask": mask[triples].all(-1)},
                       index.triple_senders, index.triple_receivers),
    )


def pair_geometry(features: jnp.ndarray, pairs: jnp.ndarray) -> jnp.ndarray:
    """f32[M2, 10] symmetric geometry of each pair {a, b} from [now, target] centroids.

    |now_a - now_b| (3), |tgt_a - tgt_b| (3), their norms (2), and the min and max of the
    cross distances |now_a - tgt_b|, |now_b - tgt_a| (2: "my goal is where you are"), m.
    """
    now, tgt = features[:, :3], features[:, 3:]
    a, b = pairs[:, 0], pairs[:, 1]
    d_now = jnp.abs(now[a] - now[b])
    d_tgt = jnp.abs(tgt[a] - tgt[b])
    cross_ab = _safe_norm(now[a] - tgt[b])
    cross_ba = _safe_norm(now[b] - tgt[a])
    return jnp.concatenate(
        [d_now, d_tgt, _safe_norm(d_now)[:, None], _safe_norm(d_tgt)[:, None],
         jnp.minimum(cross_ab, cross_ba)[:, None], jnp.maximum(cross_ab, cross_ba)[:, None]],
        axis=-1,
    )


def triple_geometry(pair_geom: jnp.ndarray, subsets: jnp.ndarray) -> jnp.ndarray:
    """f32[M3, 6]: sorted member distances now (3) and at target (3) of each triple, m."""
    d_now = jnp.sort(pair_geom[subsets, 6], axis=-1)
    d_tgt = jnp.sort(pair_geom[subsets, 7], axis=-1)
    return jnp.concatenate([d_now, d_tgt], axis=-1)


def _safe_norm(x: jnp.ndarray) -> jnp.ndarray:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    sq = jnp.sum(x * x, axis=-1)
    safe = jnp.where(sq > 0.0, sq, 1.0)
    return jnp.where(sq > 0.0, jnp.sqrt(safe), 0.0)


def masked_messages(graph: jraph.GraphsTuple, node_values: jnp.ndarray,
                    edge_fn: Callable | None = None) -> jnp.ndarray:
    """Edge messages edge_fn(sender values, receiver values) f[E, D], -inf on masked edges.

    node_values f[num_nodes, D]; edge_fn defaults to the sender's value; edges must be
    {"mask": bool[E]}.
    """
    edge_fn = _sender_value if edge_fn is None else edge_fn
    messages = edge_fn(node_values[graph.senders], node_values[graph.receivers])
    return mask_messages(messages, graph.edges["mask"])


def max_message_passing(graph: jraph.GraphsTuple, node_values: jnp.ndarray,
                        edge_fn: Callable | None = None) -> jnp.ndarray:
    """Max over each node's valid incoming edges of their messages; 0 where there is none.

    A `jraph.GraphNetwork` whose edge update is edge_fn(sender values, receiver values)
    (default: the sender's value), masked by graph.edges["mask"] (bool[E]), and whose
    nodes aggregate with `jraph.segment_max`.

    Args:
      graph: GraphsTuple with edges {"mask": bool[E]} (its nodes are not read).
      node_values: f[num_nodes, D].
      edge_fn: (f[E, D], f[E, D]) -> f[E, D'].

    Returns:
      f[num_nodes, D'].
    """
    edge_fn = _sender_value if edge_fn is None else edge_fn
    network = jraph.GraphNetwork(
        update_edge_fn=lambda edges, sent, received, _: mask_messages(
            edge_fn(sent, received), edges["mask"]),
        update_node_fn=lambda nodes, sent, received, _: empty_max_to_zero(received),
        aggregate_edges_for_nodes_fn=jraph.segment_max,
    )
    return network(graph._replace(nodes=node_values)).nodes


def masked_segment_max(data: jnp.ndarray, segment_ids: jnp.ndarray, valid: jnp.ndarray,
                       num_segments: int) -> jnp.ndarray:
    """Max of `data` f[E, D] rows per segment (int[E]) over rows with `valid` (bool[E]).

    Returns f[num_segments, D], 0 for segments without a valid row.
    """
    return empty_max_to_zero(
        jraph.segment_max(mask_messages(data, valid), segment_ids, num_segments))


def empty_max_to_zero(pooled: jnp.ndarray) -> jnp.ndarray:
    """Replaces the -inf a max over no (valid) messages gives by 0."""
    return jnp.where(pooled > -jnp.inf, pooled, jnp.zeros((), pooled.dtype))


def mask_messages(messages: jnp.ndarray, valid: jnp.ndarray) -> jnp.ndarray:
    return jnp.where(valid[:, None], messages, jnp.array(-jnp.inf, messages.dtype))


def _sender_value(sent: jnp.ndarray, received: jnp.ndarray) -> jnp.ndarray:
    del received
    return sent


def check_observation(obs: Observation, name: str) -> None:
    """Raises ValueError unless `obs` is one unbatched scene: points/colors [N,P,3], mask [N]."""
    if not isinstance(obs, Observation):
        raise ValueError(f"{name} must be an Observation, got {type(obs).__name__}")
    points, colors, mask = obs.points, obs.colors, obs.mask
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"{name}.points must have shape [N, P, 3], got {points.shape}")
    if colors.shape != points.shape:
        raise ValueError(
            f"{name}.colors must match {name}.points shape {points.shape}, got {colors.shape}"
        )
    if mask.shape != points.shape[:1]:
        raise ValueError(f"{name}.mask must have shape [{points.shape[0]}], got {mask.shape}")
    if mask.dtype != jnp.bool_:
        raise ValueError(f"{name}.mask must be bool, got {mask.dtype}")
    if points.shape[0] < 1 or points.shape[1] < 1:
        raise ValueError(f"{name} needs at least one slot and one point, got {points.shape}")


def check_pair(current: Observation, target: Observation) -> None:
    """Validates both observations and that they have the same number of slots N."""
    check_observation(current, "current")
    check_observation(target, "target")
    if current.num_slots != target.num_slots:
        raise ValueError(
            f"current and target must have the same number of slots N, got "
            f"{current.num_slots} and {target.num_slots}"
        )


def node_features(current: Observation, target: Observation) -> jnp.ndarray:
    """Vertex features of the aligned graph.

    Args:
      current: Observation now, N slots.
      target: Observation of the goal, aligned so slot k is the same object as current's.

    Returns:
      f32[N, 6]: [centroid now, centroid at target] (m); zeros where either slot is padding.
    """
    check_pair(current, target)
    valid = current.mask & target.mask
    feats = jnp.concatenate([current.centroids(), target.centroids()], axis=-1)
    return jnp.where(valid[:, None], feats, 0.0).astype(jnp.float32)


def scene_graph(current: Observation, target: Observation) -> SceneGraph:
    """The current-target aligned scene graph G = (V, E) with its k-set levels.

    Args:
      current, target: aligned Observations with N slots (see `node_features`).

    Returns:
      `scene_graph_from_nodes(node_features(current, target), current.mask & target.mask)`.
    """
    return scene_graph_from_nodes(node_features(current, target), current.mask & target.mask)
