"""Settle throughput: placements verified per second, MJX vs C MuJoCo backends.

    python -m eval.bench_settle [--objects 8] [--batches 1 64 1024] [--steps 200]

Each candidate moves one object of an n-object problem to a random table spot; every
candidate is simulated for exactly `--steps` steps (no early exit, so batches are
comparable), plus the reachability IK. Compile time is the first call's extra cost;
"next scene" times the same batch for another problem with the same object count, which
reuses the compiled MJX program (envs.mjx_stack). "why invalid" counts the reasons.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from envs.problems import generate_problem
from envs.scene import build_scene
from envs.settle import REASON_NAMES, SettleConfig, settle_placements


def random_candidates(problem, batch: int, rng: np.random.Generator) -> np.ndarray:
    """f64[batch, n, 3]: object (b mod n) moved to a uniform random spot on the table."""
    n = problem.num_objects
    cands = np.repeat(problem.start_pos[None], batch, axis=0)
    spots = rng.uniform(problem.table_center - 0.8 * problem.table_half_extents,
                        problem.table_center + 0.8 * problem.table_half_extents, size=(batch, 2))
    cands[np.arange(batch), np.arange(batch) % n, :2] = spots
    return cands


def bench(scenes, backend: str, batch: int, steps: int, seed: int, fast_compile: bool) -> dict:
    """Times one backend at one batch size on scenes[0] (twice) and scenes[1] (once):
    compile, run and next-scene seconds, rate, valid fraction and invalid reasons."""
    config = SettleConfig(backend=backend, max_steps=steps, min_steps=steps,
                          check_every=min(25, steps), fast_compile=fast_compile)
    rng = np.random.default_rng(seed)
    cands = [random_candidates(s.problem, batch, rng) for s in scenes[:2]]
    t0 = time.perf_counter()
    jax.block_until_ready(settle_placements(scenes[0], cands[0], config).positions)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = settle_placements(scenes[0], cands[0], config)
    jax.block_until_ready(result.positions)
    run = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(settle_placements(scenes[1], cands[1], config).positions)
    other = time.perf_counter() - t0
    reasons = np.asarray(result.reason)
    why = {REASON_NAMES[r]: int(np.sum(reasons == r)) for r in np.unique(reasons) if r}
    return {"compile_s": max(first - run, 0.0), "run_s": run, "next_scene_s": other,
            "per_s": batch / run, "valid": float(np.mean(np.asarray(result.valid))),
            "why": " ".join(f"{k}:{v}" for k, v in why.items()) or "-"}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=8, help="objects per scene")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--steps", type=int, default=200, help="physics steps per candidate")
    parser.add_argument("--backends", nargs="+", default=["mjx", "c"], choices=["mjx", "c"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fast-compile", action="store_true",
                        help="MJX: low XLA optimisation (faster compile, slower steps)")
    args = parser.parse_args(argv)
    if args.steps < 1 or min(args.batches) < 1 or args.objects < 1:
        raise ValueError("--steps, --batches and --objects must be >= 1")
    scenes = [build_scene(generate_problem(args.seed + k, args.objects)) for k in range(2)]
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), "
          f"{args.objects} objects, {args.steps} steps of {scenes[0].mj_model.opt.timestep} s")
    print(f"{'backend':>7} {'batch':>6} {'compile s':>10} {'run s':>8} {'next scene s':>13} "
          f"{'placements/s':>13} {'valid':>6}  why invalid")
    for backend in args.backends:
        for batch in args.batches:
            r = bench(scenes, backend, batch, args.steps, args.seed, args.fast_compile)
            print(f"{backend:>7} {batch:>6} {r['compile_s']:>10.1f} {r['run_s']:>8.2f} "
                  f"{r['next_scene_s']:>13.2f} {r['per_s']:>13.1f} {r['valid']:>6.2f}  "
                  f"{r['why']}", flush=True)


if __name__ == "__main__":
    main()
