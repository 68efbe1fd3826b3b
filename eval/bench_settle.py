"""Settle throughput: placements verified per second, MJX vs C MuJoCo backends.

    python -m eval.bench_settle [--objects 8] [--batches 1 64 1024] [--steps 200]

Each candidate moves one object of an n-object problem to a random table spot; every
candidate is simulated for exactly `--steps` steps (no early exit, so batches are
comparable), plus the reachability IK. Compile time is the first call's extra cost;
"next scene" times the same batch for another problem with the same object count, which
reuses the compiled MJX program (envs.physics.mjx_stack). "why invalid" counts the reasons.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from envs import cli
from envs.world.problems import generate_problem
from envs.world.scene import build_scene
from envs.physics.settle import REASON_NAMES, SettleConfig, settle_placements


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


@dataclasses.dataclass(frozen=True)
class SettleBench:
    """Settle throughput: placements verified per second, MJX vs C MuJoCo backends."""

    objects: int = 8  # objects per scene
    batches: tuple[int, ...] = (1, 64, 1024)  # candidates per settle call, one row each
    steps: int = 200  # physics steps per candidate
    backends: tuple[str, ...] = ("mjx", "c")  # settle backends timed ("mjx", "c")
    seed: int = 0  # problem seed of the two scenes (seed, seed + 1) and of the candidates
    fast_compile: bool = False  # MJX: low XLA optimisation (faster compile, slower steps)

    def __post_init__(self):
        if self.steps < 1 or not self.batches or min(self.batches) < 1 or self.objects < 1:
            raise ValueError("steps, batches and objects must be >= 1")
        if not self.backends or set(self.backends) - {"mjx", "c"}:
            raise ValueError(f"backends must be some of mjx, c, got {self.backends!r}")


def run(args: SettleBench) -> None:
    """Prints one row per (backend, batch)."""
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


def main(argv=None) -> None:
    """Command line entry point (`python -m eval.bench_settle --help`)."""
    run(cli.parse(SettleBench, argv, prog="python -m eval.bench_settle"))


if __name__ == "__main__":
    main()
