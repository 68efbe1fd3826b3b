"""Current-target aligned scene graph (NeRP's GraphGen).

Vertex i of the graph is the aligned object pair i: its features are
[observed centroid now (3), observed centroid at target (3)] in metres, world frame.
The graph is fully connected over valid objects. Shapes are static: the edge list covers
every ordered pair of the N slots and carries an edge mask, so padding never changes the
structure and everything jits and vmaps.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import jraph
import numpy as np

from nerp_jax.types import Observation

NODE_FEATURE_DIM = 6


@functools.lru_cache(maxsize=None)
def fully_connected_edges(num_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Static edge list of the complete directed graph without self loops.

    Args:
      num_nodes: N, number of node slots (>= 1).

    Returns:
      (senders, receivers): int32[N*(N-1)] each, every ordered pair (s, r) with s != r,
      grouped by receiver. Read-only numpy arrays (host constants for jitted code).
    """
    if int(num_nodes) != num_nodes or num_nodes < 1:
        raise ValueError(f"num_nodes must be a positive integer, got {num_nodes!r}")
    receivers, senders = np.nonzero(~np.eye(num_nodes, dtype=bool))
    senders = senders.astype(np.int32)
    receivers = receivers.astype(np.int32)
    senders.setflags(write=False)
    receivers.setflags(write=False)
    return senders, receivers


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


def scene_graph(current: Observation, target: Observation) -> jraph.GraphsTuple:
    """The current-target aligned scene graph G = (V, E) as one jraph graph.

    Args:
      current, target: aligned Observations with N slots (see `node_features`).

    Returns:
      GraphsTuple with nodes = {"features": f32[N,6], "mask": bool[N]},
      edges = {"mask": bool[N*(N-1)]} (True when both ends are valid objects),
      static senders/receivers int32[N*(N-1)] of the complete graph, n_node = [N],
      n_edge = [N*(N-1)], globals None. Invalid nodes/edges are masked, not removed,
      so shapes depend on N only.
    """
    feats = node_features(current, target)
    valid = current.mask & target.mask
    senders, receivers = fully_connected_edges(current.num_slots)
    senders = jnp.asarray(senders)
    receivers = jnp.asarray(receivers)
    edge_mask = valid[senders] & valid[receivers]
    return jraph.GraphsTuple(
        nodes={"features": feats, "mask": valid},
        edges={"mask": edge_mask},
        senders=senders,
        receivers=receivers,
        n_node=jnp.array([current.num_slots], dtype=jnp.int32),
        n_edge=jnp.array([senders.shape[0]], dtype=jnp.int32),
        globals=None,
    )
