"""The suite tables in one command: `eval.rollout` runs side by side, recorded for the docs.

    python -m eval.loop.suite_runs --out results/suites --plan gpu --problems 50 --seeds 0 1 2

starts one `eval.rollout` process per run of `--runs` (suite, objects, planners, model), at
most `--jobs` at a time (each with its share of the GPU's memory when there is one), stops
each at the `--budget-s` deadline, and turns each run's episodes into a results file of
docs/results/ (`record_run`): the metrics of every planner, its move classes
(`eval.loop.moves`), the device, the command, the date and the commit, from whatever episodes
finished (a run stopped early keeps the problems it completed, in problem order).
`python -m eval.report` then renders them.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from envs import cli
from eval.loop import metrics, moves

# suite, objects, planners, model tag ("shipped": the default model, else a checkpoint dir)
DEFAULT_RUNS = (
    "dense:8:nerp,random,heuristic:shipped",
    "small:3:nerp,random,heuristic:shipped",
    "paper:8:nerp,random:shipped",
    "paper:5:nerp,random:shipped",
    "crowd:12:nerp,random:shipped",
    "lookalike:6:nerp,heuristic:shipped",
)


@dataclasses.dataclass(frozen=True)
class SuiteRunsConfig:
    """What `python -m eval.loop.suite_runs` runs."""

    out: str = "results/suites"  # one subdirectory per run, named like its results file
    runs: tuple[str, ...] = DEFAULT_RUNS  # "SUITE:OBJECTS:PLANNER,...:MODEL" (MODEL: shipped or a checkpoint dir)
    plan: str = "cpu"  # planner preset of every run (nerp_jax.config.PRESETS)
    problems: int = 8  # problems per seed
    seeds: tuple[int, ...] = (0, 1)  # evaluation seeds
    camera: str = "128x96"  # eval.rollout --camera
    rollout_flags: str = ""  # more eval.rollout flags for every run, one string (e.g. "--plan-batch 8")
    jobs: int = 1  # runs at a time
    budget_s: float = 3600.0  # s; every run still going then is stopped (its finished problems kept)
    record_to: str = "docs/results"  # where the results files go ("": not recorded)
    tag: str = ""  # results files are named suite_<suite><objects>_<planners>_<model>_<plan>[_<tag>]
    notes: str = ""  # added to every results file's notes (e.g. the machine's load)
    commit: str = ""  # the commit recorded ("": git rev-parse HEAD, where there is a .git)

    def __post_init__(self):
        for spec in self.runs:
            parse_run(spec)
        if self.problems < 1 or self.jobs < 1 or not self.seeds:
            raise ValueError("--problems and --jobs must be >= 1 and --seeds non-empty")
        if not self.budget_s > 0:
            raise ValueError(f"--budget-s must be > 0, got {self.budget_s}")


def parse_run(spec: str) -> tuple[str, int, tuple[str, ...], str]:
    """"dense:8:nerp,random:shipped" -> ("dense", 8, ("nerp", "random"), "shipped")."""
    from envs.world import suites
    from eval.loop import planners as planner_names

    parts = spec.split(":")
    if len(parts) != 4:
        raise ValueError(f"--runs entry {spec!r}: want SUITE:OBJECTS:PLANNER,...:MODEL")
    suite, count, names, model = parts
    suites.get_suite(suite)  # raises naming the suite
    if not count.isdigit() or int(count) < 1:
        raise ValueError(f"--runs entry {spec!r}: objects must be a positive integer")
    planners = tuple(n for n in names.split(",") if n)
    planner_names.check_planners(planners)
    if model != "shipped" and not Path(model).is_dir():
        raise ValueError(f"--runs entry {spec!r}: model {model!r} is neither 'shipped' nor "
                         f"a directory")
    return suite, int(count), planners, model


def run_name(config: SuiteRunsConfig, spec: str) -> str:
    """The run's directory and results-file name."""
    suite, n, planners, model = parse_run(spec)
    model_tag = "shipped" if model == "shipped" else Path(model).name
    return "_".join(x for x in ("suite", f"{suite}{n}", "-".join(planners), model_tag,
                                config.plan, config.tag) if x)


def rollout_command(config: SuiteRunsConfig, spec: str, out_dir: Path) -> list[str]:
    """The `eval.rollout` command line of one run."""
    suite, n, planners, model = parse_run(spec)
    command = [sys.executable, "-m", "eval.rollout", "--suite", suite, "--objects", str(n),
               "--planners", ",".join(planners), "--problems", str(config.problems),
               "--seeds", *map(str, config.seeds), "--plan", config.plan,
               "--camera", config.camera, "--strips", "0", "--no-progress",
               "--chunk", "8", "--out", str(out_dir)]
    return (command + shlex.split(config.rollout_flags)
            + ([] if model == "shipped" else ["--checkpoint", model]))


def summarize_dir(results_dir: Path) -> dict:
    """{"planner/objects": metrics and move classes} from a run's episodes.jsonl and
    traces.jsonl, counting only the problems of each seed finished in order (a run
    stopped early leaves a prefix of each seed's problems)."""
    from eval.loop.evaluate import _done_settings

    groups = _done_settings(results_dir / "episodes.jsonl")
    kept = {(e.planner, e.num_objects, e.seed, e.problem_id)
            for episodes in groups.values() for e in episodes}
    classes = moves.classify_dir(results_dir, select=lambda key: key in kept)
    summary = {}
    for planner, n in sorted({(p, n) for p, n, _ in groups}):
        episodes = [e for (p, m, _), es in groups.items() if (p, m) == (planner, n) for e in es]
        summary[f"{planner}/{n}"] = {**metrics.summarize(episodes),
                                     "moves": classes.get(f"{planner}/{n}",
                                                          moves.count_classes([]))}
    return summary


def record_run(results_dir: Path, name: str, command: Sequence[str], device: str,
               notes: str, record_to: Path, commit: str = "", summary: dict | None = None
               ) -> Path:
    """Writes <record_to>/<name>.json for one finished (or stopped) run (`summary`: its
    `summarize_dir`, computed here when None)."""
    summary = summarize_dir(results_dir) if summary is None else summary
    if not summary:
        raise ValueError(f"{results_dir}: no finished episode to record")
    if not commit:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip()
    data = {"measured_on": datetime.date.today().isoformat(), "device": device,
            "command": " ".join(["python", *command[1:]]),
            "commit": commit or "unknown", "notes": notes, "summary": summary}
    from eval.loop.evaluate import _jsonable  # NaN (no success to average) as null

    record_to.mkdir(parents=True, exist_ok=True)
    path = record_to / f"{name}.json"
    path.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    return path


def device_name() -> str:
    """The accelerator or the CPU this machine evaluates on, in words."""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=20).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        out = ""
    cores = os.cpu_count()
    return f"one {out.splitlines()[0]}, {cores} CPU cores" if out else f"{cores}-core CPU"


def run_all(config: SuiteRunsConfig) -> list[Path]:
    """Runs every run of `config` (at most `jobs` at once, until `budget_s`) and records
    each; returns the results files written."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    device = device_name()
    env = dict(os.environ)
    if "GPU" in device.upper() or "NVIDIA" in device.upper():
        env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{0.9 / config.jobs:.2f}")
        env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    pending = list(config.runs)
    live: dict = {}
    deadline = time.monotonic() + config.budget_s
    commands = {}
    while pending or live:
        while pending and len(live) < config.jobs:
            spec = pending.pop(0)
            run_dir = out / run_name(config, spec)
            commands[spec] = rollout_command(config, spec, run_dir)
            log = open(out / f"{run_name(config, spec)}.log", "w")
            live[spec] = (subprocess.Popen(commands[spec], stdout=log, stderr=subprocess.STDOUT,
                                           env=env), log)
            print(f"[suite_runs] started {spec}", flush=True)
        for spec, (proc, log) in list(live.items()):
            if proc.poll() is not None or time.monotonic() > deadline:
                if proc.poll() is None:
                    proc.kill()
                    print(f"[suite_runs] stopped {spec} at the budget", flush=True)
                proc.wait()
                log.close()
                del live[spec]
                print(f"[suite_runs] {spec}: exit {proc.returncode}", flush=True)
        time.sleep(2.0)
    written = []
    for spec in config.runs:
        name = run_name(config, spec)
        try:
            summary = summarize_dir(out / name)
            if config.record_to:
                written.append(record_run(out / name, name, commands[spec], device,
                                          config.notes, Path(config.record_to),
                                          config.commit, summary))
            print(moves.format_moves({k: v["moves"] for k, v in summary.items()},
                                     f"Moves: {name}"))
        except (ValueError, FileNotFoundError) as err:
            print(f"[suite_runs] {name}: not recorded ({err})", flush=True)
    return written


def main(argv=None) -> int:
    config = cli.parse(SuiteRunsConfig, argv, prog="python -m eval.loop.suite_runs",
                       description=__doc__.split("\n\n")[0])
    for path in run_all(config):
        print(f"[suite_runs] wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
