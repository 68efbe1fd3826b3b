"""What a newcomer waits for: the first `nerp_jax.plan` call of a fresh process.

    python -m eval.bench.bench_first_call                 # cpu preset, 8 objects
    python -m eval.bench.bench_first_call --preset gpu --objects 5 8

Each row starts two fresh Python processes that share one new, empty persistent
compilation cache directory: the first compiles (cold), the second loads the compiled
planner from the cache (warm). Each process loads the shipped model and times its first
`plan` call (tracing, compiling or loading, and the plan itself) and a second call (the
plan alone). Scenes are `eval.bench.bench_plan.synthetic_scene`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile

from envs import cli
from nerp_jax.config import PRESETS

_CHILD = """
import json, sys, time
start = time.perf_counter()
import jax
import nerp_jax
from eval.bench.bench_plan import synthetic_scene
from nerp_jax.checkpoint import load_model
params, model = load_model()
config = getattr(nerp_jax.PlanConfig, sys.argv[1])(model=model)
current, target = synthetic_scene(int(sys.argv[2]), 256)
loaded = time.perf_counter()
jax.block_until_ready(nerp_jax.plan(params, current, target, jax.random.key(0), config))
first = time.perf_counter()
jax.block_until_ready(nerp_jax.plan(params, current, target, jax.random.key(1), config))
second = time.perf_counter()
print(json.dumps({"import_load_s": loaded - start, "first_plan_s": first - loaded,
                  "second_plan_s": second - first}))
"""


def first_call(preset: str, num_objects: int, cache_dir: str) -> dict:
    """Times one fresh process (see module docstring); returns its JSON record (s)."""
    env = dict(os.environ, NERP_JAX_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", _CHILD, preset, str(num_objects)], env=env,
                         capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"first-call process failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


@dataclasses.dataclass(frozen=True)
class FirstCallBench:
    """The first nerp_jax.plan call of fresh processes, cold and warm compilation cache."""

    preset: str = "cpu"  # PlanConfig preset (nerp_jax.config.PRESETS)
    objects: tuple[int, ...] = (8,)  # object counts, one pair of processes each

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"--preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        if any(n < 1 for n in self.objects):
            raise ValueError(f"objects must be positive, got {self.objects}")


def run(args: FirstCallBench) -> list[dict]:
    """Prints one row per object count and cache state; returns the rows (s)."""
    print(f"{'objects':>7} {'cache':>5} {'import+load s':>13} {'first plan s':>12} "
          f"{'second plan s':>13}")
    rows = []
    for n in args.objects:
        with tempfile.TemporaryDirectory() as cache:
            for state in ("cold", "warm"):
                row = {"objects": n, "cache": state, **first_call(args.preset, n, cache)}
                rows.append(row)
                print(f"{n:>7} {state:>5} {row['import_load_s']:>13.1f} "
                      f"{row['first_plan_s']:>12.1f} {row['second_plan_s']:>13.2f}", flush=True)
    return rows


def main(argv=None) -> list[dict]:
    """Command line entry point (`python -m eval.bench.bench_first_call --help`)."""
    return run(cli.parse(FirstCallBench, argv, prog="python -m eval.bench.bench_first_call"))


if __name__ == "__main__":
    main()
