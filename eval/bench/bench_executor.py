"""Panda executor accuracy and cost on the expert's moves of unseen test problems.

    python -m eval.bench.bench_executor [--problems 100] [--objects 5] [--physics auto|c|mjx]

For each test-split problem of evaluation seed `--seed` (envs.world.suites.make_problems),
the model-based expert solves it with the teleport-and-settle protocol; every one of its
moves (state before, moved object, settled placement) is then executed by the simulated
Panda from that same state (moves are independent: an executor failure does not change
the next move's start). Reported: executed actions ending within 1 cm (and 5 mm) of the
planned placement, failures by reason, placement error, seconds per action. The "c"
backend runs the moves one by one; "mjx" runs `--batch` moves (of several problems, one
compiled program for all, envs.physics.mjx_stack) in one vmapped rollout (GPU). Seconds per
action are each batch's wall time over its moves, the first batch's compile included.
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from envs import cli
from envs.robot import executor
from envs.expert import solver as expert
from envs.world import scene as scene_lib
from envs.physics import settle
from envs.physics.backend import DEFAULT_PHYSICS, check_physics, resolve_physics
from envs.world.suites import make_problems


def expert_moves(problem, scene) -> list[tuple[np.ndarray, int, np.ndarray]]:
    """(positions before f64[n,3], object, settled placement f64[3]) of each expert move."""
    verify = expert.settle_verifier(scene, settle.SettleConfig(backend="c"))
    result = expert.solve(problem, verify, expert.ExpertConfig())
    return [(result.positions[t], int(result.moved[t]), result.positions[t + 1, result.moved[t]])
            for t in range(result.num_steps)]


def run(problems: int, objects: int, seed: int, config: executor.ExecutorConfig,
        progress: bool = True, batch: int = 64) -> dict:
    """Executes every expert move of `problems` test problems, `batch` moves per call;
    returns the statistics."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    moves = []  # (problem index, scene, positions before, object, placement)
    expert_seconds = 0.0
    for index, problem in enumerate(make_problems(seed, problems, objects)):
        scene = scene_lib.build_scene(problem)
        t0 = time.perf_counter()
        moves += [(index, scene) + m for m in expert_moves(problem, scene)]
        expert_seconds += time.perf_counter() - t0
    rows = []
    for first in range(0, len(moves), batch):
        chunk = moves[first:first + batch]
        t0 = time.perf_counter()
        results = executor.execute_many([m[1] for m in chunk], [m[2] for m in chunk],
                                        [m[3] for m in chunk], [m[4][None] for m in chunk],
                                        config=config)
        per_action = (time.perf_counter() - t0) / len(chunk)
        for m, r in zip(chunk, results):
            rows.append(dict(problem=m[0], object=m[3], reason=r.reason_name,
                             error=r.error, seconds=per_action))
        if progress:
            ok = sum(r.reason == executor.OK for r in results)
            print(f"moves {first}-{first + len(chunk) - 1}: {ok}/{len(results)} ok, "
                  f"{per_action:.2f} s per action", flush=True)
    return summarize(rows, expert_seconds)


def summarize(rows: list[dict], expert_seconds: float = 0.0) -> dict:
    """Fractions within 1 cm / 5 mm, failures by reason, errors and time per action."""
    errors = np.array([r["error"] for r in rows], np.float64)
    executed = np.isfinite(errors)
    counts = {name: sum(r["reason"] == name for r in rows) for name in executor.REASON_NAMES}
    frac = lambda x: float(np.mean(x)) if len(x) else float("nan")  # noqa: E731
    return {
        "actions": len(rows),
        "executed": int(executed.sum()),
        "within_1cm_of_executed": frac(errors[executed] < 0.01),
        "within_1cm_of_all": frac(np.where(executed, errors, np.inf) < 0.01),
        "within_5mm_of_executed": frac(errors[executed] < 0.005),
        "ok_within_1cm": frac((errors < 0.01) & np.array([r["reason"] == "ok" for r in rows])),
        "median_error_m": float(np.median(errors[executed])) if executed.any() else float("nan"),
        "reasons": counts,
        "seconds_per_action": frac([r["seconds"] for r in rows]),
        "expert_seconds": expert_seconds,
    }


def format_table(stats: dict, title: str) -> str:
    """A markdown table of `run`'s statistics."""
    pct = lambda x: f"{100 * x:.1f} %"  # noqa: E731
    lines = [f"### {title}", "", "| metric | value |", "|---|---|",
             f"| actions (expert moves) | {stats['actions']} |",
             f"| executed (a path was found) | {stats['executed']} |",
             f"| within 1 cm of the placement, of executed "
             f"| {pct(stats['within_1cm_of_executed'])} |",
             f"| within 1 cm, of all actions | {pct(stats['within_1cm_of_all'])} |",
             f"| within 5 mm, of executed | {pct(stats['within_5mm_of_executed'])} |",
             f"| reason ok and within 1 cm, of all | {pct(stats['ok_within_1cm'])} |",
             f"| median placement error (executed) | {1000 * stats['median_error_m']:.1f} mm |",
             f"| seconds per action | {stats['seconds_per_action']:.2f} |"]
    lines += [f"| failures: {name} | {count} |" for name, count in stats["reasons"].items()
              if name != "ok"]
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class ExecutorBench:
    """Panda executor accuracy and cost on the expert's moves of unseen test problems."""

    problems: int = 100  # test problems
    objects: int = 5  # objects per problem
    seed: int = 0  # evaluation seed of the problem set
    batch: int = 64  # moves per executor call (and the executor's min_rows)
    executor_config: executor.ExecutorConfig = executor.ExecutorConfig()  # the executor's settings
    physics: str = "auto"  # physics of the executions: "auto" (MJX on a GPU/TPU, else C), "mjx" or "c" (the only physics flag)
    json: str | None = None  # also write the statistics to this file (None: print only)
    progress: bool = True  # show a progress bar

    def __post_init__(self):
        check_physics(self.physics, "--physics")
        if self.executor_config.backend != DEFAULT_PHYSICS:
            raise ValueError("--executor-config.backend is not used: set the physics with "
                             f"--physics, got {self.executor_config.backend!r}")
        for name in ("problems", "objects", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")


def run_bench(bench: ExecutorBench) -> dict:
    """Statistics of `bench` (see `run`); prints the table and writes `bench.json`."""
    config = dataclasses.replace(bench.executor_config, min_rows=bench.batch,
                                 backend=resolve_physics(bench.physics))
    stats = run(bench.problems, bench.objects, bench.seed, config, progress=bench.progress,
                batch=bench.batch)
    print(format_table(stats, f"Panda executor, {bench.problems} test problems x "
                              f"{bench.objects} objects, backend {config.backend}"))
    if bench.json:
        with open(bench.json, "w") as f:
            json.dump(stats, f, indent=2)
    return stats


def parse_args(argv=None) -> ExecutorBench:
    """The ExecutorBench of a `python -m eval.bench.bench_executor` command line."""
    return cli.parse(ExecutorBench, argv, prog="python -m eval.bench.bench_executor")


def main(argv=None) -> dict:
    """Command line entry point (`python -m eval.bench.bench_executor --help`)."""
    return run_bench(parse_args(argv))


if __name__ == "__main__":
    main()
