"""Benchmark of `nerp_jax.plan`: compile time and latency per object count, beside the
Python-loop reference (`eval.bench.reference_plan`) in the same run, plus decision agreement of
the fidelity-trading options (sphere culling, bfloat16 u_xi) against dense float32.

    python -m eval.bench.bench_plan            # PlanConfig.gpu() (10 rollouts x 64, trimmed u_xi)
    python -m eval.bench.bench_plan --preset dense   # the same with dense float32 u_xi
    python -m eval.bench.bench_plan --quick    # CPU-sized PlanConfig.cpu(), fewer repeats
    python -m eval.bench.bench_plan --quick --options --objects 5 8   # latency of each plan option

Scenes are synthetic (box-like clouds of P points on a grid, goals a cyclic shift of the
starts so every goal is blocked); params are untrained, which does not change the cost.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs import cli
from eval.bench.reference_plan import reference_plan
from nerp_jax import planner
from nerp_jax.models import ModelConfig, init_params
from nerp_jax.horizon import horizon_steps
from nerp_jax.config import PRESETS, PlanConfig, Rules
from nerp_jax.planner import plan
from nerp_jax.types import make_observation


def synthetic_scene(num_objects: int, points: int, seed: int = 0):
    """(current, target) Observations of `num_objects` boxes, goals cyclically shifted."""
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(num_objects)))
    grid = np.array([[0.3 + 0.14 * (k // cols), -0.3 + 0.14 * (k % cols), 0.04]
                     for k in range(num_objects)])
    half = rng.uniform(0.02, 0.04, (num_objects, 1, 3))
    shape = rng.uniform(-1.0, 1.0, (num_objects, points, 3)) * half
    colors = np.broadcast_to(rng.uniform(0, 1, (num_objects, 1, 3)), shape.shape)
    current = make_observation(grid[:, None] + shape, colors)
    target = make_observation(np.roll(grid, 1, axis=0)[:, None] + shape, colors)
    return current, target


def _time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def bench_one(params, config: PlanConfig, num_objects: int, points: int, repeats: int,
              with_reference: bool) -> dict:
    """Compile time (s), plan latency (s) and reference latency (s) at one object count."""
    current, target = synthetic_scene(num_objects, points)
    key = jax.random.key(0)
    horizon = jnp.int32(0)
    avoid = jnp.zeros(num_objects, bool)
    start = time.perf_counter()
    workspace = None  # the observed extent, as `plan` without a table
    compiled = planner._plan_jit.lower(params, current, target, key, horizon, avoid,
                                       workspace, config=config, checked=False).compile()
    compile_s = time.perf_counter() - start
    run = lambda: compiled(params, current, target, key, horizon, avoid, workspace)  # noqa: E731
    jax.block_until_ready(run())
    latency = _time(run, repeats)
    row = {"objects": num_objects, "compile_s": compile_s, "plan_s": latency,
           "steps": horizon_steps(config.sizes.horizon_mode, num_objects)}
    if with_reference:
        dense = config.with_settings({"collision.pair_budget": None})
        reference_plan(params, current, target, key, dense)  # compiles its networks
        row["reference_s"] = _time(lambda: reference_plan(params, current, target, key, dense),
                                   1)
    return row


def bench_batch(params, config: PlanConfig, num_objects: int, points: int, batch: int,
                repeats: int) -> dict:
    """Per-problem latency (s) of M = `batch` problems planned three ways: `plan` one at a
    time, `jax.vmap(plan)` (every problem runs all steps: its lax.cond is a select) and
    `plan_batch` (lockstep: a step is skipped once no problem has an active rollout).

    Every problem gets horizon N of the 2N steps the N slots allow, as a replan halfway
    through an episode does."""
    scenes = [synthetic_scene(num_objects, points, seed=m) for m in range(batch)]
    stack = lambda obs: jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *obs)  # noqa: E731
    current, target = stack([c for c, _ in scenes]), stack([t for _, t in scenes])
    keys = jax.random.split(jax.random.key(0), batch)
    horizon = num_objects
    vmapped = jax.jit(jax.vmap(lambda c, t, k: plan(params, c, t, k, config, horizon=horizon)))
    runs = {
        "single": lambda: [plan(params, c, t, keys[m], config, horizon=horizon)
                           for m, (c, t) in enumerate(scenes)],
        "vmap": lambda: vmapped(current, target, keys),
        "lockstep": lambda: planner.plan_batch(params, current, target, keys, config,
                                               horizon=horizon),
    }
    row = {"objects": num_objects, "batch": batch, "horizon": horizon}
    for name, fn in runs.items():
        jax.block_until_ready(fn())  # compile
        row[f"{name}_s"] = _time(fn, repeats) / batch
    return row


def agreement(params, config: PlanConfig, variant: PlanConfig, num_objects: int, points: int,
              trials: int) -> float:
    """Fraction of keys for which `variant` picks the same object and delta as `config`."""
    current, target = synthetic_scene(num_objects, points, seed=1)
    same = 0
    for seed in range(trials):
        key = jax.random.key(100 + seed)
        a, b = plan(params, current, target, key, config), plan(params, current, target, key,
                                                                 variant)
        same += int(a.object) == int(b.object) and np.allclose(a.delta, b.delta, atol=1e-5)
    return same / trials


@dataclasses.dataclass(frozen=True)
class PlanBench:
    """Benchmark of nerp_jax.plan beside the Python-loop reference, and decision agreement."""

    quick: bool = False  # CPU-sized config (the cpu preset), few repeats
    preset: str | None = None  # PlanConfig preset: cpu, gpu, dense or paper (None: gpu, or cpu with quick)
    objects: tuple[int, ...] = (3, 5, 8, 12)  # object counts, one row each
    points: int = 256  # points per object P
    repeats: int | None = None  # timed plan calls per row (None: 3 with quick, else 10)
    reference: bool = True  # also time the Python-loop reference (eval.bench.reference_plan)
    agreement_trials: int | None = None  # keys per agreement row (None: 2 with quick, else 10)
    batch: int = 8  # problems per batched-planning row, at the largest object count (0: none)
    storage_samples: int | None = None  # PlanConfig.storage.samples (None: the default, B // 4; 0: paper)
    hand_check: bool = Rules.hand_check  # PlanConfig.rules.hand_check: the open fingers' check (False: u_xi only, the paper)
    options: bool = False  # instead of the rows above: latency with and without storage and the finger check

    def __post_init__(self):
        if self.preset not in (None, *PRESETS):
            raise ValueError(f"--preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        if self.batch < 0:
            raise ValueError(f"batch must be >= 0, got {self.batch}")
        if self.storage_samples is not None and self.storage_samples < 0:
            raise ValueError(f"storage_samples must be None or >= 0, got {self.storage_samples}")
        if not self.objects or min(self.objects) < 1 or self.points < 1:
            raise ValueError(f"--objects and --points must be >= 1, got "
                             f"{list(self.objects)} and {self.points}")
        for name in ("repeats", "agreement_trials"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be None or >= 1, got "
                                 f"{getattr(self, name)}")


OPTION_VARIANTS = {  # name: PlanConfig settings (dotted paths)
    "paper (no storage, objects)": {"storage.samples": 0, "rules.hand_check": False},
    "storage": {"storage.samples": None, "rules.hand_check": False},
    "fingers": {"storage.samples": 0, "rules.hand_check": True},
    "storage + fingers (default)": {"storage.samples": None, "rules.hand_check": True},
}


def run_options(params, config: PlanConfig, args: PlanBench, repeats: int) -> None:
    """Prints compile time and plan latency of each `OPTION_VARIANTS` entry per object
    count (the same scenes, keys and preset)."""
    print(f"{'objects':>7}  {'variant':<28} {'compile s':>9} {'plan ms':>9}")
    for n in args.objects:
        for name, overrides in OPTION_VARIANTS.items():
            variant = config.with_settings(overrides)
            row = bench_one(params, variant, n, args.points, repeats, with_reference=False)
            print(f"{n:>7}  {name:<28} {row['compile_s']:>9.1f} {1e3 * row['plan_s']:>9.1f}",
                  flush=True)


def run(args: PlanBench) -> None:
    """Prints the latency rows and the agreement lines."""
    model = ModelConfig()
    preset = args.preset or ("cpu" if args.quick else "gpu")
    config = getattr(PlanConfig, preset)(model=model).with_settings(
        {"storage.samples": args.storage_samples, "rules.hand_check": args.hand_check})
    repeats = args.repeats or (3 if args.quick else 10)
    trials = args.agreement_trials if args.agreement_trials is not None else (
        2 if args.quick else 10)
    params = init_params(jax.random.key(0), model)
    jax.config.update("jax_enable_compilation_cache", False)  # time real compiles
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax "
          f"{jax.__version__}")
    sizes = config.sizes
    print(f"config: {preset} preset, n_rollouts={sizes.n_rollouts} B={sizes.num_candidates} "
          f"pair_budget={config.collision.pair_budget} horizon={sizes.horizon_mode} "
          f"P={args.points} storage S={config.num_storage} "
          f"hand_check={config.rules.hand_check}")
    if args.options:
        run_options(params, config, args, repeats)
        return
    print(f"{'objects':>7} {'steps':>5} {'compile s':>9} {'plan ms':>9} {'reference s':>11} "
          f"{'speedup':>8}")
    for n in args.objects:
        row = bench_one(params, config, n, args.points, repeats, args.reference)
        ref = row.get("reference_s")
        print(f"{n:>7} {row['steps']:>5} {row['compile_s']:>9.1f} {1e3 * row['plan_s']:>9.1f} "
              + (f"{ref:>11.2f} {ref / row['plan_s']:>7.1f}x" if ref else f"{'-':>11} {'-':>8}"),
              flush=True)
    if args.batch:
        row = bench_batch(params, config, max(args.objects), args.points, args.batch, repeats)
        print(f"batched planning, {row['objects']} objects, M={row['batch']}, horizon "
              f"{row['horizon']} of {2 * row['objects']}: ms per problem: one plan at a time "
              f"{1e3 * row['single_s']:.1f}, jax.vmap(plan) {1e3 * row['vmap_s']:.1f}, "
              f"plan_batch {1e3 * row['lockstep_s']:.1f}", flush=True)
    if trials:
        n = 8 if 8 in args.objects else args.objects[0]
        dense = config.with_settings({"collision.pair_budget": None, "collision.dtype": "float32",
                                      "collision.points": None})
        for name, variant in (
            (f"{preset} preset vs dense float32", config),
            ("pair_budget=2B (sphere culling) vs dense", dense.with_settings(
                {"collision.pair_budget": 2 * config.sizes.num_candidates})),
            ("bfloat16 u_xi vs float32", dense.with_settings({"collision.dtype": "bfloat16"})),
        ):
            frac = agreement(params, dense, variant, n, args.points, trials)
            print(f"same decision, {name}, {n} objects: {frac:.2f} of {trials} keys")


def main(argv=None):
    """Command line entry point (`python -m eval.bench.bench_plan --help`)."""
    run(cli.parse(PlanBench, argv, prog="python -m eval.bench.bench_plan"))


if __name__ == "__main__":
    main()
