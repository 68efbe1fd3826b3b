"""Forward time and FLOPs of NeRP's networks on whatever device jax has.

    python -m eval.bench.bench_networks            # full run
    python -m eval.bench.bench_networks --quick    # CPU: fewer repetitions

Rows: alignment, f_Theta (encode), h_Phi (select), pi_Omega (B proposals, dropout on),
r_Psi (B goal scores), the whole core, and u_xi on 1, 1k and 10k pairs of 256-point
clouds (pairs run through `lax.map` in chunks to bound memory). FLOPs are XLA's
`cost_analysis()` of the compiled call (collision rows: pairs x one pair's, because XLA
counts a loop body once); times are the median of timed calls after one
warm-up call.
"""

from __future__ import annotations

import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs import cli
from nerp_jax.alignment import align
from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.models import CollisionNet, ModelConfig, NeRPCore, init_params
from nerp_jax.types import Observation


def compile_and_time(fn, *args, reps: int) -> tuple[float, float, float]:
    """(compile seconds, FLOPs per call, median seconds of `reps` calls after a warm-up).

    FLOPs come from XLA's cost analysis of the compiled call (nan if it gives none).
    """
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    cost = compiled.cost_analysis()
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else {}
    flops = float((cost or {}).get("flops", float("nan")))
    jax.block_until_ready(compiled(*args))
    samples = []
    for _ in range(reps):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        samples.append(time.perf_counter() - start)
    return compile_s, flops, statistics.median(samples)


def random_scene(key, n: int, p: int) -> Observation:
    """n objects of p points scattered over a 0.8 m x 0.8 m table, random colours."""
    k_pos, k_pts, k_col = jax.random.split(key, 3)
    centres = jax.random.uniform(k_pos, (n, 1, 3), minval=jnp.array([0.2, -0.4, 0.0]),
                                 maxval=jnp.array([1.0, 0.4, 0.0]))
    points = centres + 0.04 * jax.random.uniform(k_pts, (n, p, 3), minval=-1.0)
    colors = jnp.broadcast_to(jax.random.uniform(k_col, (n, 1, 3)), (n, p, 3))
    return Observation(points=points, colors=colors, mask=jnp.ones((n,), bool))


def collision_batch(key, pairs: int, p: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """pairs x two 256-point box clouds of 4 cm half size, 0 to 12 cm apart."""
    k_a, k_b, k_off = jax.random.split(key, 3)
    a = 0.04 * jax.random.uniform(k_a, (pairs, p, 3), minval=-1.0)
    offset = jax.random.uniform(k_off, (pairs, 1, 3), maxval=0.12)
    b = 0.04 * jax.random.uniform(k_b, (pairs, p, 3), minval=-1.0) + offset
    return a, b


@dataclasses.dataclass(frozen=True)
class NetworksBench:
    """Forward time and FLOPs of NeRP's networks on whatever device jax has."""

    quick: bool = False  # few repetitions (for CPU)
    objects: int = 12  # N object slots
    candidates: int = 64  # B proposals per object
    pairs: cli.Ints = (1, 1000, 10000)  # collision batch sizes
    chunk: int | None = None  # pairs per lax.map chunk (None: 32 on CPU, 2048 otherwise)
    reps: int | None = None  # timed calls per row (None: 2 with quick, else 20)

    def __post_init__(self):
        if self.objects < 1 or self.candidates < 1 or (self.chunk is not None
                                                       and self.chunk < 1):
            raise ValueError("objects, candidates and chunk must be positive")
        if not self.pairs or min(self.pairs) < 1:
            raise ValueError(f"pairs must list positive integers, got {self.pairs!r}")
        if self.reps is not None and self.reps < 1:
            raise ValueError(f"--reps must be None or >= 1, got {self.reps}")


def run(args: NetworksBench) -> None:
    """Prints one row per network: compile s, median ms, GFLOP per call, GFLOP/s."""
    # Large vmapped chunks are memory bound on CPU (measured: 512 pairs per chunk ran
    # 4x slower per pair than 1); accelerators want wide batches.
    chunk_size = args.chunk or (32 if jax.default_backend() == "cpu" else 2048)
    pair_counts = list(args.pairs)
    reps = args.reps if args.reps is not None else (2 if args.quick else 20)
    collision_reps = 1 if args.quick else 5

    config = ModelConfig(max_objects=args.objects)
    p = 256
    key = jax.random.PRNGKey(0)
    params = init_params(key, config)
    core, collision = NeRPCore(config), CollisionNet(config)
    current = random_scene(jax.random.fold_in(key, 1), args.objects, p)
    target = random_scene(jax.random.fold_in(key, 2), args.objects, p)
    nodes = jnp.concatenate([current.centroids(), target.centroids()], axis=-1)
    mask = current.mask
    z = core.apply(params["core"], scene_graph_from_nodes(nodes, mask),
                   method=NeRPCore.encode).nodes["embedding"]
    z_rep = jnp.broadcast_to(z[0], (args.candidates, config.hidden))
    deltas = 0.1 * jax.random.normal(jax.random.fold_in(key, 3), (args.candidates, 3))
    dropout_key = jax.random.fold_in(key, 4)

    rows = [
        ("alignment (N=%d)" % args.objects, lambda c, t: align(c, t), (current, target),
         reps, None),
        ("f_Theta encode (N=%d)" % args.objects,
         lambda pr, x, m: core.apply(pr, scene_graph_from_nodes(x, m), method=NeRPCore.encode),
         (params["core"], nodes, mask), reps, None),
        ("h_Phi select (N=%d)" % args.objects,
         lambda pr, zz: core.apply(pr, zz, method=NeRPCore.select_logits),
         (params["core"], z), reps, None),
        ("pi_Omega propose (B=%d, dropout)" % args.candidates,
         lambda pr, zz, k: core.apply(pr, zz, False, method=NeRPCore.propose,
                                      rngs={"dropout": k}),
         (params["core"], z_rep, dropout_key), reps, None),
        ("r_Psi goal (B=%d)" % args.candidates,
         lambda pr, zz, d: core.apply(pr, zz, d, method=NeRPCore.goal_logits),
         (params["core"], z_rep, deltas), reps, None),
        ("core all heads (N=%d)" % args.objects,
         lambda pr, x, m: core.apply(pr, scene_graph_from_nodes(x, m)),
         (params["core"], nodes, mask), reps, None),
    ]
    for pairs in pair_counts:
        a, b = collision_batch(jax.random.fold_in(key, 10 + pairs), pairs, p)
        chunk = min(chunk_size, pairs)

        def batched(pr, xa, xb, chunk=chunk):
            one = lambda ab: collision.apply(pr, ab[0], ab[1])
            return jax.lax.map(one, (xa, xb), batch_size=chunk)

        rows.append((f"u_xi collision ({pairs} pairs)", batched,
                     (params["collision"], a, b), collision_reps, pairs))

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}  jax {jax.__version__}  "
          f"hidden={config.hidden} collision_points={config.collision_points} "
          f"ball_query_k={config.ball_query_k} chunk={chunk_size}")
    print(f"{'network':<34} {'compile s':>9} {'median ms':>11} {'GFLOP/call':>11} "
          f"{'GFLOP/s':>9}")
    # XLA's cost analysis counts a loop body once, so a lax.map row's FLOPs are taken as
    # pairs x the FLOPs of one pair's compiled call.
    one_pair = lambda pr, xa, xb: collision.apply(pr, xa, xb)
    a1, b1 = collision_batch(key, 1, p)
    pair_flops = compile_and_time(one_pair, params["collision"], a1[0], b1[0], reps=1)[1]
    for name, fn, fn_args, row_reps, pairs in rows:
        compile_s, flops, median = compile_and_time(fn, *fn_args, reps=row_reps)
        if pairs is not None:
            flops = pairs * pair_flops
        rate = flops / median / 1e9 if median > 0 else float("nan")
        print(f"{name:<34} {compile_s:>9.2f} {median * 1e3:>11.3f} {flops / 1e9:>11.4f} "
              f"{rate:>9.1f}", flush=True)
    count = lambda tree: sum(int(np.prod(x.shape)) for x in jax.tree.leaves(tree))
    print(f"parameters: core {count(params['core'])}, collision {count(params['collision'])}")


def main(argv=None) -> None:
    """Command line entry point (`python -m eval.bench.bench_networks --help`)."""
    run(cli.parse(NetworksBench, argv, prog="python -m eval.bench.bench_networks"))


if __name__ == "__main__":
    main()
