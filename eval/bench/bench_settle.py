"""Settle throughput: placements verified per second, MJX beside C MuJoCo in one run.

    python -m eval.bench.bench_settle [--objects 8] [--batches 1 64 1024] [--steps 200]
        [--physics mjx c] [--threads 16] [--max-geom-pairs 8] [--merge-mesh-pairs]
        [--cache-dir DIR --second-process]

Each candidate moves one object of an n-object problem to a random table spot; every
candidate is simulated for exactly `--steps` steps (no early end, so batches are
comparable), plus the reachability IK. Per (backend, batch): "compile s" is the first
call's extra time (tracing and XLA; ~0 for C), "run s" a second call, "placements/s" and
"steps/s" (candidate-steps per second) its rates, "next scene s" the same batch for
another problem with the same object count (it reuses the compiled MJX program,
envs.physics.mjx_stack), "valid" and "why invalid" the verdicts. C runs its rows on
`--threads` threads (MuJoCo releases the GIL while stepping). With `--cache-dir` the MJX
programs go to JAX's persistent compilation cache (nerp_jax.compile_cache) there, and
`--second-process` then times a fresh process's first call of the largest batch, which
loads the program from that cache.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from typing import Annotated

import jax
import numpy as np

from envs import cli
from envs.physics.backend import check_physics, resolve_physics
from envs.physics.settle import REASON_NAMES, SettleConfig, settle_placements
from envs.world.problems import generate_problem
from envs.world.scene import build_scene


def random_candidates(problem, batch: int, rng: np.random.Generator) -> np.ndarray:
    """f64[batch, n, 3]: object (b mod n) moved to a uniform random spot on the table."""
    n = problem.num_objects
    cands = np.repeat(problem.start_pos[None], batch, axis=0)
    spots = rng.uniform(problem.table_center - 0.8 * problem.table_half_extents,
                        problem.table_center + 0.8 * problem.table_half_extents, size=(batch, 2))
    cands[np.arange(batch), np.arange(batch) % n, :2] = spots
    return cands


def settle_config(args: "SettleBench", backend: str) -> SettleConfig:
    """The benchmark's settle: exactly `args.steps` steps per candidate."""
    return SettleConfig(backend=backend, max_steps=args.steps, min_steps=args.steps,
                        check_every=min(25, args.steps), fast_compile=args.fast_compile,
                        threads=args.threads, max_geom_pairs=args.max_geom_pairs,
                        merge_mesh_pairs=args.merge_mesh_pairs, timestep=args.timestep)


def bench(scenes, config: SettleConfig, batch: int, seed: int) -> dict:
    """Times one backend at one batch size on scenes[0] (twice) and scenes[1] (once):
    compile, run and next-scene seconds, rates, valid fraction and invalid reasons."""
    rng = np.random.default_rng(seed)
    cands = [random_candidates(s.problem, batch, rng) for s in scenes[:2]]
    timed = []
    for scene, cand in ((scenes[0], cands[0]), (scenes[0], cands[0]), (scenes[1], cands[1])):
        t0 = time.perf_counter()
        result = settle_placements(scene, cand, config)
        jax.block_until_ready(result.positions)
        timed.append((time.perf_counter() - t0, result))
    (first, _), (run, result), (other, _) = timed
    reasons = np.asarray(result.reason)
    why = {REASON_NAMES[r]: int(np.sum(reasons == r)) for r in np.unique(reasons) if r}
    return {"first_s": first, "compile_s": max(first - run, 0.0), "run_s": run,
            "next_scene_s": other, "per_s": batch / run,
            "steps_per_s": batch * config.max_steps / run,
            "valid": float(np.mean(np.asarray(result.valid))), "reasons": reasons,
            "why": " ".join(f"{k}:{v}" for k, v in why.items()) or "-"}


@dataclasses.dataclass(frozen=True)
class SettleBench:
    """Settle throughput: placements verified per second, MJX beside C MuJoCo."""

    objects: int = 8  # objects per scene
    batches: cli.Ints = (1, 64, 1024)  # candidates per settle call, one row each
    steps: int = 200  # physics steps per candidate
    backends: Annotated[cli.Names, cli.flag("--physics")] = ("mjx", "c")  # physics timed, in order (auto, mjx, c)
    seed: int = 0  # problem seed of the two scenes (seed, seed + 1) and of the candidates
    fast_compile: bool = False  # MJX: low XLA optimisation (faster compile, slower steps)
    threads: int = os.cpu_count() or 1  # C: rows stepped in parallel threads
    max_geom_pairs: int = -1  # MJX: narrowphase only for this many closest geom pairs per pair type (-1: all)
    merge_mesh_pairs: bool = False  # MJX: one collision call per geom-type pair, not per mesh pair
    timestep: float = 0.0  # settle physics step (s; 0: the scene's)
    cache_dir: str | None = None  # JAX persistent compilation cache directory (None: as nerp_jax sets it)
    second_process: bool = False  # with cache_dir: time a fresh process's first MJX call (largest batch)

    def __post_init__(self):
        if self.steps < 1 or not self.batches or min(self.batches) < 1 or self.objects < 2:
            raise ValueError("steps and batches must be >= 1, objects >= 2")
        if not self.backends:
            raise ValueError("--physics needs at least one of auto, mjx, c")
        for name in self.backends:
            check_physics(name, "--physics (backends)")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        if self.second_process and not self.cache_dir:
            raise ValueError("--second-process needs --cache-dir (the cache it loads from)")
        SettleConfig(max_geom_pairs=self.max_geom_pairs, timestep=self.timestep)


def _second_process(args: SettleBench) -> float:
    """A fresh process's first-call seconds of the largest MJX batch (from the cache)."""
    flags = ["--objects", str(args.objects), "--batches", str(max(args.batches)), "--steps",
             str(args.steps), "--physics", "mjx", "--seed", str(args.seed), "--threads",
             str(args.threads), "--max-geom-pairs", str(args.max_geom_pairs), "--timestep",
             str(args.timestep), "--cache-dir", args.cache_dir]
    flags += ["--fast-compile"] if args.fast_compile else []
    flags += ["--merge-mesh-pairs"] if args.merge_mesh_pairs else []
    out = subprocess.run([sys.executable, "-m", "eval.bench.bench_settle", *flags],
                         capture_output=True, text=True, check=True).stdout
    line = [ln for ln in out.splitlines() if ln.split()[:1] == ["mjx"]][-1]
    return float(line.split()[2])  # its "first s" column


def run(args: SettleBench) -> list[dict]:
    """Prints one row per (backend, batch), and the MJX-vs-C verdict agreement."""
    if args.cache_dir:
        from nerp_jax.compile_cache import enable_compilation_cache

        enable_compilation_cache(args.cache_dir, min_compile_seconds=0.0)
    scenes = [build_scene(generate_problem(args.seed + k, args.objects)) for k in range(2)]
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), "
          f"{os.cpu_count()} CPU cores, {args.objects} objects, {args.steps} steps of "
          f"{args.timestep or scenes[0].mj_model.opt.timestep} s, C threads {args.threads}, "
          f"max_geom_pairs {args.max_geom_pairs}, merged mesh pairs {args.merge_mesh_pairs}")
    print(f"{'backend':>7} {'batch':>6} {'first s':>8} {'compile s':>10} {'run s':>8} "
          f"{'next scene s':>13} {'placements/s':>13} {'steps/s':>10} {'valid':>6}  why invalid")
    rows = []
    for name in args.backends:
        backend = resolve_physics(name)
        for batch in args.batches:
            r = bench(scenes, settle_config(args, backend), batch, args.seed)
            rows.append(dict(r, backend=backend, batch=batch))
            print(f"{backend:>7} {batch:>6} {r['first_s']:>8.1f} {r['compile_s']:>10.1f} "
                  f"{r['run_s']:>8.2f} {r['next_scene_s']:>13.2f} {r['per_s']:>13.1f} "
                  f"{r['steps_per_s']:>10.0f} {r['valid']:>6.2f}  {r['why']}", flush=True)
    for batch in args.batches:
        pair = {r["backend"]: r for r in rows if r["batch"] == batch}
        if len(pair) == 2:
            same = float(np.mean(pair["mjx"]["reasons"] == pair["c"]["reasons"]))
            speed = pair["mjx"]["per_s"] / pair["c"]["per_s"]
            print(f"batch {batch}: MJX/C placements/s {speed:.2f}x, same verdict and reason "
                  f"{100 * same:.1f} %")
    if args.second_process and "mjx" in {r["backend"] for r in rows}:
        seconds = _second_process(args)
        print(f"second process, persistent cache: first MJX call of batch "
              f"{max(args.batches)} took {seconds:.1f} s")
    return rows


def main(argv=None) -> None:
    """Command line entry point (`python -m eval.bench.bench_settle --help`)."""
    run(cli.parse(SettleBench, argv, prog="python -m eval.bench.bench_settle"))


if __name__ == "__main__":
    main()
