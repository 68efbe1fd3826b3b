"""PointNet++ building blocks in JAX: farthest point sampling, ball query, set abstraction.

All functions work on one cloud (no batch axis) and vmap outside. Sampling runs as a
`lax.fori_loop` over the samples and ball query as vectorised distances, a cumulative
count and one scatter; there is no Python loop over points. Set abstraction is message
passing over the ball-query graph (`ball_query_graph`): each centre receives from the
points in its ball and max-pools the messages.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import jraph

from nerp_jax.graph import empty_max_to_zero, masked_messages, max_message_passing

AGGREGATIONS = ("dense", "segment")  # see `neighbourhood_max`


def _check_cloud(points: jnp.ndarray, name: str) -> None:
    if points.ndim != 2 or points.shape[-1] != 3 or points.shape[0] < 1:
        raise ValueError(f"{name} must have shape [M, 3] with M >= 1, got {points.shape}")


def farthest_point_sampling(points: jnp.ndarray, num_samples: int) -> jnp.ndarray:
    """Iterative farthest point sampling, starting from point 0.

    Sample i is the point whose squared distance to the nearest already chosen sample is
    largest (first index on ties), as in PointNet++.

    Args:
      points: f32[M, 3].
      num_samples: S, static, 1 <= S <= M.

    Returns:
      int32[S] indices into `points`, distinct while the cloud has S distinct points.
    """
    points = jnp.asarray(points)
    _check_cloud(points, "points")
    m = points.shape[0]
    if int(num_samples) != num_samples or not 1 <= num_samples <= m:
        raise ValueError(f"num_samples must be an integer in [1, {m}], got {num_samples!r}")

    def body(i, state):
        chosen, nearest_sq = state
        last = points[chosen[i - 1]]
        nearest_sq = jnp.minimum(nearest_sq, jnp.sum((points - last) ** 2, axis=-1))
        return chosen.at[i].set(jnp.argmax(nearest_sq).astype(jnp.int32)), nearest_sq

    chosen = jnp.zeros((num_samples,), jnp.int32)
    nearest_sq = jnp.full((m,), jnp.inf, points.dtype)
    chosen, _ = jax.lax.fori_loop(1, num_samples, body, (chosen, nearest_sq))
    return chosen


def ball_query(
    points: jnp.ndarray, centroids: jnp.ndarray, radius: float, max_neighbours: int
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The first `max_neighbours` points (in index order) within `radius` of each centroid.

    Args:
      points: f32[M, 3].
      centroids: f32[S, 3].
      radius: ball radius (same units as the points), > 0; inclusive (d <= radius).
      max_neighbours: K, static, >= 1 (at most M can be found).

    Returns:
      (idx int32[S, K], valid bool[S, K]): neighbour indices in increasing order; slots
      past the neighbours found are invalid and repeat the first neighbour (index 0 when
      there is none), so gathers stay in range.
    """
    points, centroids = jnp.asarray(points), jnp.asarray(centroids)
    _check_cloud(points, "points")
    _check_cloud(centroids, "centroids")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius!r}")
    if int(max_neighbours) != max_neighbours or max_neighbours < 1:
        raise ValueError(f"max_neighbours must be a positive integer, got {max_neighbours!r}")
    m, s = points.shape[0], centroids.shape[0]
    k = int(max_neighbours)
    sq = jnp.sum((centroids[:, None, :] - points[None, :, :]) ** 2, axis=-1)
    inside = sq <= radius * radius
    # The r-th point inside a ball (in index order) goes to slot r; slots >= K drop out.
    rank = jnp.cumsum(inside, axis=1, dtype=jnp.int32) - 1
    slot = jnp.where(inside & (rank < k), rank, k)
    rows = jnp.broadcast_to(jnp.arange(s, dtype=jnp.int32)[:, None], (s, m))
    cols = jnp.broadcast_to(jnp.arange(m, dtype=jnp.int32)[None, :], (s, m))
    idx = jnp.full((s, k), m, jnp.int32).at[rows, slot].set(cols, mode="drop")
    valid = idx < m
    first = jnp.where(valid[:, :1], idx[:, :1], 0)
    idx = jnp.where(valid, idx, first)
    return idx, valid


def ball_query_graph(
    points: jnp.ndarray, centroids: jnp.ndarray, radius: float, max_neighbours: int
) -> jraph.GraphsTuple:
    """The ball-query groups of `ball_query` as a bipartite jraph graph.

    Nodes are the M points followed by the S centroids, nodes = {"position": f32[M+S,3]}.
    Edge s*K + r goes from the r-th neighbour slot of centroid s (sender, a point index)
    to that centroid (receiver M + s): receiver-major, exactly K edges per centroid, so
    the graph has a fixed in-degree. Unfilled slots are masked, edges = {"mask": bool[S*K]}.
    """
    idx, valid = ball_query(points, centroids, radius, max_neighbours)
    m, (s, k) = points.shape[0], idx.shape
    return jraph.GraphsTuple(
        nodes={"position": jnp.concatenate([points, centroids], axis=0)},
        edges={"mask": valid.reshape(-1)},
        senders=idx.reshape(-1),
        receivers=jnp.repeat(jnp.arange(m, m + s, dtype=jnp.int32), k),
        n_node=jnp.array([m + s], jnp.int32),
        n_edge=jnp.array([s * k], jnp.int32),
        globals=None,
    )


def neighbourhood_max(graph: jraph.GraphsTuple, node_values: jnp.ndarray, edge_fn: Callable,
                      num_centroids: int, aggregation: str = "dense") -> jnp.ndarray:
    """Max over each centroid's ball of edge_fn(neighbour values, centroid values).

    Args:
      graph: a `ball_query_graph` with its S = num_centroids centroids last.
      node_values: f[M+S, D] per node.
      edge_fn: (f[E, D], f[E, D]) -> f[E, D'], the message of one (neighbour, centroid) edge.
      aggregation: "segment": `jraph.GraphNetwork` with `jraph.segment_max` over the
        receivers (any graph); "dense": the same messages reshaped to [S, K, D'] and
        maxed over K, which relies on the ball-query graph's receiver-major fixed degree.

    Returns:
      f[S, D'], 0 for a centroid with an empty ball.
    """
    if aggregation == "segment":
        return max_message_passing(graph, node_values, edge_fn)[-num_centroids:]
    if aggregation == "dense":
        messages = masked_messages(graph, node_values, edge_fn)
        grouped = messages.reshape((num_centroids, -1) + messages.shape[1:])
        return empty_max_to_zero(grouped.max(axis=1))
    raise ValueError(f"aggregation must be one of {AGGREGATIONS}, got {aggregation!r}")


class PointMLP(nn.Module):
    """Shared per-point MLP: Dense -> ReLU for every width."""

    widths: Sequence[int]  # output width of each layer
    dtype: Any = jnp.float32  # compute dtype of the layers (parameters stay float32)

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        """x f[..., D] -> dtype[..., widths[-1]]."""
        for i, width in enumerate(self.widths):
            x = nn.relu(nn.Dense(width, dtype=self.dtype, name=f"dense_{i}")(x))
        return x


class SetAbstraction(nn.Module):
    """PointNet++ SA(ratio, radius, MLP): FPS centroids, ball groups, MLP, max pool.

    Message passing over the `ball_query_graph`: the message of neighbour j to centroid c
    is MLP([features_j, pos_j - pos_c]), as in PointNet++ (and PyG's PointNetConv), and c
    keeps the max. The MLP's first (linear) layer is evaluated once per node,
    features_j W_f + b + pos_j W_p for points and pos_c W_p for centroids, so an edge
    only subtracts the two: the same map at a fraction of the cost of applying it to
    every (centroid, neighbour).
    """

    ratio: float  # fraction of the input points kept as centroids
    radius: float  # ball query radius (units of `pos`)
    max_neighbours: int  # K, ball query group size
    widths: Sequence[int]  # MLP widths after the input layer
    dtype: Any = jnp.float32  # compute dtype of the MLP; sampling and grouping use pos's
    aggregation: str = "dense"  # max over each ball: "dense" or "segment" (`neighbourhood_max`)

    @nn.compact
    def __call__(self, pos: jnp.ndarray, features: jnp.ndarray):
        """pos f32[M,3], features f[M,C] -> (pos f32[S,3], features dtype[S,widths[-1]])."""
        pos, features = jnp.asarray(pos), jnp.asarray(features)
        num_centroids = max(1, int(round(self.ratio * pos.shape[0])))
        centres = pos[farthest_point_sampling(pos, num_centroids)]
        graph = ball_query_graph(pos, centres, self.radius, self.max_neighbours)
        first_width = self.widths[0]
        offset_layer = nn.Dense(first_width, use_bias=False, dtype=self.dtype, name="input_offset")
        per_point = (nn.Dense(first_width, dtype=self.dtype, name="input_features")(features)
                     + offset_layer(pos))
        node_values = jnp.concatenate([per_point, offset_layer(centres)], axis=0)
        mlp = PointMLP(tuple(self.widths[1:]), self.dtype, name="mlp")
        pooled = neighbourhood_max(
            graph, node_values, lambda neighbour, centre: mlp(nn.relu(neighbour - centre)),
            num_centroids, self.aggregation)
        return centres, pooled


class GlobalSetAbstraction(nn.Module):
    """PointNet++ GlobalSA(MLP): MLP on [features, pos] of every point, then max pool."""

    widths: Sequence[int]  # MLP widths
    dtype: Any = jnp.float32  # compute dtype of the MLP

    @nn.compact
    def __call__(self, pos: jnp.ndarray, features: jnp.ndarray) -> jnp.ndarray:
        """pos f32[M,3], features f[M,C] -> dtype[widths[-1]]."""
        pos, features = jnp.asarray(pos), jnp.asarray(features)
        joint = jnp.concatenate([features.astype(self.dtype), pos.astype(self.dtype)], axis=-1)
        encoded = PointMLP(self.widths, self.dtype, name="mlp")(joint)
        return jnp.max(encoded, axis=0)
