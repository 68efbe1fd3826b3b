"""NeRP's networks as pure Flax modules: f_Theta, h_Phi, pi_Omega, r_Psi and u_xi.

`NeRPCore` holds the graph encoder and the three heads; each is a method usable through
`NeRPCore(config).apply(variables, ..., method=...)`. The encoder takes the scene graph
(`nerp_jax.graph.SceneGraph`) and returns its object level as a `jraph.GraphsTuple`
whose nodes carry the embeddings z; the heads are node functions on those embeddings
(any leading axes), so a caller can score every node or B candidates of one node. Heads
return logits: the paper's sigmoids are `jax.nn.sigmoid(logits)` at the caller.
`CollisionNet` is the PointNet++ collision checker, trained separately. Every module
works on one scene / one pair; batch with jax.vmap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import jraph

from nerp_jax.graph import NODE_FEATURE_DIM, SceneGraph, scene_graph_from_nodes
from nerp_jax.kgnn import KGNNEncoder
from nerp_jax.pointnet import GlobalSetAbstraction, SetAbstraction, farthest_point_sampling

POINTS_PER_OBJECT = 256  # P of the Observation contract, used to build example inputs


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of NeRP's networks (defaults follow the paper's Model Architectures)."""

    hidden: int = 512  # width of z and of the heads' first layer (paper: 512)
    dropout_rate: float = 0.5  # pi_Omega dropout probability, kept on at planning time
    max_objects: int = 12  # N callers pad to; init_params builds example inputs with it
    gnn_layers_per_level: int = 2  # k-GNN layers at each level k = 1, 2, 3 (paper: 2)
    collision_points: int = 128  # points sampled per object for u_xi (joint cloud: 2x)
    sa1_ratio: float = 0.5  # SA1 sampling ratio (paper: 0.5)
    sa1_radius: float = 0.4  # SA1 ball radius, in joint bounding-sphere radii (paper: 0.4)
    sa1_widths: tuple[int, ...] = (32, 32, 64)  # SA1 MLP widths on its 1+3 input (paper)
    sa2_ratio: float = 0.25  # SA2 sampling ratio (paper: 0.25)
    sa2_radius: float = 0.6  # SA2 ball radius, in joint bounding-sphere radii (paper: 0.6)
    sa2_widths: tuple[int, ...] = (128, 128)  # SA2 MLP widths on its 64+3 input (paper)
    global_widths: tuple[int, ...] = (256, 512)  # GlobalSA MLP widths on its 128+3 input
    collision_fc_widths: tuple[int, ...] = (256, 128)  # FC layers before the logit (paper)
    ball_query_k: int = 64  # max neighbours per ball group (PointNet++/PyG default 64)

    def __post_init__(self):
        for name in ("hidden", "max_objects", "gnn_layers_per_level", "collision_points",
                     "ball_query_k"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"ModelConfig.{name} must be a positive int, got {value!r}")
        if self.hidden % 4:
            raise ValueError(f"ModelConfig.hidden must be divisible by 4, got {self.hidden}")
        if not 0.0 <= self.dropout_rate < 1.0:
            raise ValueError(f"ModelConfig.dropout_rate must be in [0, 1), got {self.dropout_rate}")
        for name in ("sa1_ratio", "sa2_ratio"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"ModelConfig.{name} must be in (0, 1], got {getattr(self, name)}")
        for name in ("sa1_radius", "sa2_radius"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ModelConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("sa1_widths", "sa2_widths", "global_widths", "collision_fc_widths"):
            widths = getattr(self, name)
            if (not isinstance(widths, tuple) or not widths
                    or any(not isinstance(w, int) or w < 1 for w in widths)):
                raise ValueError(
                    f"ModelConfig.{name} must be a non-empty tuple of positive ints "
                    f"(hashable, so the config can be a static jit argument), got {widths!r}"
                )


class MLPHead(nn.Module):
    """Dense -> ReLU for each hidden width, then a linear output layer."""

    widths: Sequence[int]  # hidden widths, then the output width last
    dropout_rate: float = 0.0  # dropout after each of the first `dropout_layers` layers
    dropout_layers: int = 0  # how many leading hidden layers are followed by dropout
    dtype: Any = jnp.float32  # compute dtype of the layers (parameters stay float32)

    @nn.compact
    def __call__(self, x: jnp.ndarray, deterministic: bool = True) -> jnp.ndarray:
        """x f[..., D] -> dtype[..., widths[-1]]."""
        for i, width in enumerate(self.widths[:-1]):
            x = nn.relu(nn.Dense(width, dtype=self.dtype, name=f"dense_{i}")(x))
            if i < self.dropout_layers:
                x = nn.Dropout(self.dropout_rate)(x, deterministic=deterministic)
        return nn.Dense(self.widths[-1], dtype=self.dtype, name=f"dense_{len(self.widths) - 1}")(x)


def _check_embedding(z: jnp.ndarray, hidden: int, name: str = "z") -> None:
    if z.ndim < 1 or z.shape[-1] != hidden:
        raise ValueError(f"{name} must have shape [..., {hidden}], got {z.shape}")


class NeRPCore(nn.Module):
    """Graph encoder f_Theta with the selector h_Phi, proposal pi_Omega and goal r_Psi."""

    config: ModelConfig  # network sizes
    aggregation: str = "faces"  # how f_Theta computes its maxes: "faces" or "segment" (`nerp_jax.kgnn`)

    def setup(self):
        c = self.config
        h = c.hidden
        self.encoder = KGNNEncoder(hidden=h, layers_per_level=c.gnn_layers_per_level,
                                   aggregation=self.aggregation)
        # FC(512,512)-ReLU-FC(512,256)-ReLU-FC(256,1)
        self.selector = MLPHead(widths=(h, h // 2, 1))
        # 512-512-384-256-128-3, Dropout after the first three layers
        self.proposal = MLPHead(
            widths=(h, 3 * h // 4, h // 2, h // 4, 3),
            dropout_rate=c.dropout_rate,
            dropout_layers=3,
        )
        # the selector's structure on [z, delta]
        self.goal = MLPHead(widths=(h, h // 2, 1))

    def encode(self, graph: SceneGraph) -> jraph.GraphsTuple:
        """f_Theta on a SceneGraph of N slots (see `scene_graph_from_nodes`).

        Returns graph.objects with nodes {"features", "mask", "embedding": z f32[N,hidden]}.
        Padding slots give z = 0 and never change valid slots' z. Equivariant under any
        reordering of the slots. With aggregation "faces" the graph may also be a batch
        of B scenes (every array with a leading axis B, as `jax.vmap(scene_graph_from_nodes)`
        builds it): z is then f32[B,N,hidden], faster than a jax.vmap over scenes.
        """
        if not isinstance(graph, SceneGraph):
            raise ValueError(f"graph must be a SceneGraph, got {type(graph).__name__}")
        z = self.encoder(graph)
        return graph.objects._replace(nodes={**graph.objects.nodes, "embedding": z})

    def select_logits(self, z: jnp.ndarray) -> jnp.ndarray:
        """h_Phi before its sigmoid. z f32[..., hidden] -> f32[...].

        A padding slot (z = 0) still gets a logit: mask it at the caller.
        """
        _check_embedding(z, self.config.hidden)
        return self.selector(z)[..., 0]

    def propose(self, z: jnp.ndarray, deterministic: bool) -> jnp.ndarray:
        """pi_Omega. z f32[..., hidden] -> delta f32[..., 3] (m).

        With deterministic=False dropout is on (NeRP's stochastic proposals) and apply
        needs rngs={"dropout": key}; every row of z draws its own dropout masks, so B
        replicas of z_i give B different deltas. deterministic=True switches dropout off.
        """
        _check_embedding(z, self.config.hidden)
        return self.proposal(z, deterministic=deterministic)

    def goal_logits(self, z: jnp.ndarray, delta: jnp.ndarray) -> jnp.ndarray:
        """r_Psi before its sigmoid. z f32[..., hidden], delta f32[..., 3] (m) -> f32[...].

        Leading axes broadcast (e.g. z [hidden] with delta [B, 3]).
        """
        z, delta = jnp.asarray(z), jnp.asarray(delta)
        _check_embedding(z, self.config.hidden)
        if delta.ndim < 1 or delta.shape[-1] != 3:
            raise ValueError(f"delta must have shape [..., 3], got {delta.shape}")
        try:
            lead = jnp.broadcast_shapes(z.shape[:-1], delta.shape[:-1])
        except ValueError as err:
            raise ValueError(
                f"z {z.shape} and delta {delta.shape} leading axes do not broadcast"
            ) from err
        z = jnp.broadcast_to(z, lead + z.shape[-1:])
        delta = jnp.broadcast_to(delta, lead + (3,)).astype(z.dtype)
        return self.goal(jnp.concatenate([z, delta], axis=-1))[..., 0]

    def __call__(self, graph: SceneGraph, deterministic: bool = True) -> jraph.GraphsTuple:
        """Runs all four networks on one graph (used by init).

        Returns the encoded object graph (see `encode`) whose nodes also hold
        select_logits f32[N], delta f32[N,3] (each slot's proposal) and goal_logits f32[N]
        (each slot's goal score for its own proposal).
        """
        encoded = self.encode(graph)
        z = encoded.nodes["embedding"]
        delta = self.propose(z, deterministic=deterministic)
        return encoded._replace(nodes={
            **encoded.nodes,
            "select_logits": self.select_logits(z),
            "delta": delta,
            "goal_logits": self.goal_logits(z, delta),
        })


def normalize_pair_cloud(points: jnp.ndarray) -> jnp.ndarray:
    """Maps a joint cloud f32[M,3] (m) into its unit bounding sphere.

    Centre = bounding-box centre, scale = largest distance of a point from it (floored at
    1e-6 m so a degenerate cloud stays finite). Intersection of two sets is invariant to
    translation and uniform scaling, so this loses nothing the collision label depends on.
    """
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    centred = points - centre
    radius = jnp.sqrt(jnp.max(jnp.sum(centred * centred, axis=-1)))
    return centred / jnp.maximum(radius, 1e-6)


def _subsample(points: jnp.ndarray, num: int, key) -> jnp.ndarray:
    """num points of a cloud: farthest point sampling, or a keyed choice without replacement."""
    if points.shape[0] == num:
        return points
    if key is None:
        return points[farthest_point_sampling(points, num)]
    return points[jax.random.choice(key, points.shape[0], (num,), replace=False)]


class CollisionNet(nn.Module):
    """u_xi: PointNet++ collision checker on two object clouds (paper's Model Architectures).

    Each cloud is reduced to `collision_points` points (FPS when key is None, else a keyed
    random choice), labelled 0 (a) / 1 (b) as a 4th feature, and the joint cloud is
    mapped into its unit bounding sphere (`normalize_pair_cloud`). The paper's radii 0.4
    and 0.6 are then used as they are, i.e. 0.4 and 0.6 bounding-sphere radii of the
    joint cloud in metres: collision is invariant to similarity transforms, so this makes
    the net independent of object size and of the table's coordinates, and uses the
    radii in the normalised units the paper's PointNet++ setting assumes.
    SA(0.5, 0.4, [4,32,32,64]) -> SA(0.25, 0.6, [64+3,128,128]) -> GlobalSA([128+3,256,512])
    -> FC 512-256-128-1 (logit). All MLP layers are Dense + ReLU (no batch norm, so the
    module stays a pure function of one pair). `dtype` is the layers' compute dtype
    (e.g. bfloat16 on a GPU); subsampling, normalisation, sampling and grouping stay in
    float32, and the logit is float32. `aggregation` picks how each set abstraction
    max-pools its ball-query graph ("dense" or "segment", equal results: see
    `nerp_jax.pointnet.neighbourhood_max`).
    """

    config: ModelConfig  # network sizes
    dtype: Any = jnp.float32  # compute dtype of every Dense layer (parameters stay float32)
    aggregation: str = "dense"  # ball max pooling of SA1/SA2

    @nn.compact
    def __call__(self, points_a: jnp.ndarray, points_b: jnp.ndarray, key=None) -> jnp.ndarray:
        """points_a, points_b f32[P,3] (m, any frame, same for both); key optional PRNG key.

        Returns the collision logit f32[] (sigmoid > epsilon means "collides").
        """
        c = self.config
        points_a, points_b = jnp.asarray(points_a), jnp.asarray(points_b)
        for name, pts in (("points_a", points_a), ("points_b", points_b)):
            if pts.ndim != 2 or pts.shape[-1] != 3:
                raise ValueError(f"{name} must have shape [P, 3], got {pts.shape}")
            if pts.shape[0] < c.collision_points:
                raise ValueError(
                    f"{name} has {pts.shape[0]} points, fewer than "
                    f"config.collision_points={c.collision_points}"
                )
        key_a = key_b = None
        if key is not None:
            key_a, key_b = jax.random.split(key)
        sub_a = _subsample(points_a.astype(jnp.float32), c.collision_points, key_a)
        sub_b = _subsample(points_b.astype(jnp.float32), c.collision_points, key_b)
        pos = normalize_pair_cloud(jnp.concatenate([sub_a, sub_b], axis=0))
        labels = jnp.concatenate(
            [jnp.zeros((c.collision_points, 1)), jnp.ones((c.collision_points, 1))], axis=0
        )
        pos, feats = SetAbstraction(
            c.sa1_ratio, c.sa1_radius, c.ball_query_k, c.sa1_widths, self.dtype,
            self.aggregation, name="sa1"
        )(pos, labels)
        pos, feats = SetAbstraction(
            c.sa2_ratio, c.sa2_radius, c.ball_query_k, c.sa2_widths, self.dtype,
            self.aggregation, name="sa2"
        )(pos, feats)
        pooled = GlobalSetAbstraction(c.global_widths, self.dtype, name="global_sa")(pos, feats)
        head = MLPHead(widths=tuple(c.collision_fc_widths) + (1,), dtype=self.dtype, name="fc")
        return head(pooled)[0].astype(jnp.float32)


def init_params(key: jax.Array, config: ModelConfig = ModelConfig()) -> dict:
    """Initial variables of both networks.

    Returns {"core": variables of NeRPCore, "collision": variables of CollisionNet}, each
    a {"params": ...} dict to pass to `.apply` as is. Built with example inputs of
    N = config.max_objects slots and P = 256 points (the parameters depend on neither).
    """
    if not isinstance(config, ModelConfig):
        raise ValueError(f"config must be a ModelConfig, got {type(config).__name__}")
    key_core, key_collision = jax.random.split(key)
    n = config.max_objects
    p = max(POINTS_PER_OBJECT, config.collision_points)
    graph = scene_graph_from_nodes(jnp.zeros((n, NODE_FEATURE_DIM)), jnp.ones((n,), bool))
    core = jax.jit(NeRPCore(config).init)(key_core, graph)
    cloud = jnp.zeros((p, 3))
    collision = jax.jit(CollisionNet(config).init)(key_collision, cloud, cloud + 1.0)
    return {"core": core, "collision": collision}
