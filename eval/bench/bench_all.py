"""`python -m eval.bench_all`: the whole benchmark card in one run, within a time budget.

    python -m eval.bench_all                       # the card (at smoke size where JAX sees no GPU)
    python -m eval.bench_all --budget-s 300 --out results/card
    python -m eval.bench_all --parts settle,demos  # some parts, in this order
    python -m eval.bench_all --smoke               # tiny sizes, a few minutes on 2 cores

The parts, most important first (`PARTS`; each writes `card_<part>.json`):
  plan         `nerp_jax.plan` latency and compile time of the `gpu` preset (`cpu` on a
               CPU) at 5 and 8 objects beside the Python-loop reference, `plan_batch` per
               problem, and the first call of fresh processes (eval.bench.bench_plan,
               eval.bench.bench_first_call);
  settle       placements verified per second at batches 1024 and 4096, 8 objects, 200
               steps: C MuJoCo on every core and MJX with merged mesh pairs and culling,
               batch by batch, then plain MJX; each MJX verdict compared with C's
               (eval.bench.bench_settle);
  demos        problems per minute of lockstep demonstrations (train.data.generate_demos)
               on MJX and on C;
  closed_loop  NeRP in the closed loop, 5 objects, 50 problems, teleport and the Panda,
               `--physics auto`: seconds per episode (eval.loop.evaluate);
  gpu_tests    the pass/fail summary of `python -m pytest -m gpu`.

Every part runs in a process of its own with a time limit: its share of what is left of
the budget (`SHARES`), at least its minimum (`MIN_SECONDS`); a part whose minimum no longer
fits is skipped. A part writes its file as soon as a row exists and again after each row,
always atomically (a temporary file, then a rename), so a run cut short keeps every row
it finished. A part that crashes (an exception, an out-of-memory abort) or runs past its
limit is recorded as failed or timed out with its error, and the next part runs.
`bench_all_run.json` indexes the run's parts: status, seconds, limit and a detail line
each. The part files are tables that `eval.report` renders (docs/benchmarks.md, "The whole
card on one GPU"), its summary from the part files present, so that the files of several
runs (e.g. `--parts settle` after a run that ran out of time there) can stand together.

The size: full on a GPU or TPU; smoke (`SMOKE_SIZES`: tiny batches, 2 problems, a few
steps; MJX rows are not run on a CPU, where its mesh programs compile for minutes) where
JAX sees none, unless `--full`. The parts run one at a time; each process gets
XLA_PYTHON_CLIENT_MEM_FRACTION (`--mem-fraction`; the plan part halves it with the fresh
processes it starts beside it) and one persistent compilation cache directory, new for the
run unless `--cache-dir` names one.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import shlex
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Sequence

from envs import cli
from eval.bench.card_device import checkout_commit, describe_device, is_accelerator, probe_device
from eval.bench.card_files import status_table, write_json
from eval.bench.watched_process import run_echoed

# nerp_jax.config.PRESETS, spelled out: this process never imports jax (its parts do)
PLAN_PRESETS = ("cpu", "gpu", "dense", "paper")

ROOT = Path(__file__).resolve().parents[2]  # the repository root (the parts run there)
PARTS = ("plan", "settle", "demos", "closed_loop", "gpu_tests")  # every part, most important first
INDEX_FILE = "bench_all_run.json"  # the run's index of its parts (the docs read the part files)
SHARES = {  # weights of the parts in what is left of the budget, by size
    "full": {"plan": 2.5, "settle": 3.5, "demos": 1.5, "closed_loop": 2.0, "gpu_tests": 1.0},
    # on a CPU, compiling the planner (plan, closed_loop) is most of the smoke run
    "smoke": {"plan": 4.0, "settle": 1.0, "demos": 1.0, "closed_loop": 3.0, "gpu_tests": 1.0},
}
MIN_SECONDS = {  # the least time a part is started with, by size
    "full": {"plan": 60, "settle": 60, "demos": 60, "closed_loop": 60, "gpu_tests": 30},
    "smoke": {"plan": 45, "settle": 10, "demos": 20, "closed_loop": 30, "gpu_tests": 15},
}
SMOKE_SIZES = {  # CardConfig fields replaced at smoke size
    "plan_objects": (3,), "plan_repeats": 1, "plan_batch": 2, "first_call_objects": (3,),
    "settle_batches": (4, 8), "settle_steps": 10, "demo_problems": 2, "demo_objects": 3,
    "loop_problems": 2, "loop_objects": 3,
}
STOP_GRACE_S = 5.0  # after its limit a part gets SIGTERM, and SIGKILL this much later


def part_file(part: str) -> str:
    """The file name of a part's results."""
    return f"card_{part}.json"


@dataclasses.dataclass(frozen=True)
class CardConfig:
    """The whole benchmark card in one run: plan, settle, demos, closed loop, the gpu tests."""

    budget_s: float = 540.0  # wall seconds of the whole run; a part whose minimum no longer fits is skipped
    out: str | None = None  # directory of the JSON files (None: docs/results; smoke: results/card_smoke)
    parts: cli.Names = PARTS  # parts to run, in this order (of plan, settle, demos, closed_loop, gpu_tests)
    smoke: bool = False  # tiny sizes (SMOKE_SIZES) even on a GPU
    full: bool = False  # full sizes even where JAX sees no GPU (default there: smoke)
    mem_fraction: float = 0.85  # XLA_PYTHON_CLIENT_MEM_FRACTION of a part's process (plan: half each for it and its children)
    cache_dir: str | None = None  # the parts' persistent compilation cache (None: a new one per run)
    plan_preset: str | None = None  # PlanConfig preset of plan and closed loop (None: gpu on a GPU, else cpu)
    plan_objects: cli.Ints = (5, 8)  # plan part: object counts of the latency rows
    plan_points: int = 256  # plan part: points per object cloud
    plan_repeats: int = 10  # plan part: timed calls per latency row (the median)
    plan_batch: int = 8  # plan part: problems of the batched-planning rows (0: none)
    first_call_objects: cli.Ints = (8,)  # plan part: object counts of the fresh-process rows
    settle_objects: int = 8  # settle part: objects per scene
    settle_batches: cli.Ints = (1024, 4096)  # settle part: candidates per settle call
    settle_steps: int = 200  # settle part: physics steps per candidate
    settle_variants: cli.Names = ("c", "mjx_merged", "mjx")  # settle part, per batch in order, plain mjx after all batches
    cull_pairs: int = 8  # settle part, mjx_merged: narrowphase for this many closest pairs per type
    fast_compile: bool = True  # settle part: MJX with low XLA optimisation (compiles ~4x faster)
    demo_problems: int = 64  # demos part: problems per timed run (one lockstep shard)
    demo_objects: int = 5  # demos part: objects per problem
    demo_physics: cli.Names = ("c", "mjx")  # demos part: settle backends, one row each, in order
    loop_objects: int = 5  # closed-loop part: objects per problem
    loop_problems: int = 50  # closed-loop part: problems per executor
    loop_executors: cli.Names = ("teleport", "panda")  # closed-loop part: executors, one row each
    loop_physics: str = "auto"  # closed-loop part: --physics of the loop (auto, mjx, c)
    tests_marker: str = "gpu"  # gpu_tests part: the pytest -m expression
    tests_args: cli.Names = ()  # gpu_tests part: more pytest arguments (e.g. a test file)

    def __post_init__(self):
        unknown = [p for p in self.parts if p not in PARTS]
        if unknown:
            raise ValueError(f"--parts: unknown parts {', '.join(map(repr, unknown))}; the "
                             f"parts are {', '.join(PARTS)}")
        if not self.parts or len(set(self.parts)) != len(self.parts):
            raise ValueError(f"--parts needs each part at most once and at least one, got "
                             f"{','.join(self.parts)}")
        if not self.plan_objects:
            raise ValueError("--plan-objects needs at least one object count")
        if not self.budget_s > 0:
            raise ValueError(f"--budget-s must be positive, got {self.budget_s}")
        if self.smoke and self.full:
            raise ValueError("--smoke and --full exclude each other")
        if not 0 < self.mem_fraction <= 1:
            raise ValueError(f"--mem-fraction must be in (0, 1], got {self.mem_fraction}")
        if self.plan_preset not in (None, *PLAN_PRESETS):
            raise ValueError(f"--plan-preset must be one of {', '.join(PLAN_PRESETS)}, "
                             f"got {self.plan_preset!r}")
        unknown = [v for v in self.settle_variants if v not in ("c", "mjx_merged", "mjx")]
        if unknown:
            raise ValueError(f"--settle-variants: unknown {unknown}; choose from c, mjx_merged, "
                             f"mjx")
        unknown = [p for p in self.demo_physics if p not in ("mjx", "c")]
        if unknown:
            raise ValueError(f"--demo-physics: unknown {unknown}; choose from mjx, c")
        unknown = [e for e in self.loop_executors if e not in ("teleport", "panda")]
        if unknown:
            raise ValueError(f"--loop-executors: unknown {unknown}; choose from teleport, panda")
        if self.loop_physics not in ("auto", "mjx", "c"):
            raise ValueError(f"--loop-physics must be auto, mjx or c, got {self.loop_physics!r}")
        sizes = {"plan_points": self.plan_points, "plan_repeats": self.plan_repeats,
                 "settle_objects": self.settle_objects - 1, "settle_steps": self.settle_steps,
                 "cull_pairs": self.cull_pairs, "demo_problems": self.demo_problems,
                 "demo_objects": self.demo_objects - 1, "loop_objects": self.loop_objects - 1,
                 "loop_problems": self.loop_problems}
        small = ["--" + k.replace("_", "-") for k, v in sizes.items() if v < 1]
        counts = (*self.plan_objects, *self.first_call_objects, *self.settle_batches)
        if small or self.plan_batch < 0 or not self.settle_batches or min(counts) < 1:
            raise ValueError(f"sizes must be positive (objects >= 2 where a scene needs two): "
                             f"{', '.join(small) or '--plan-batch, objects or --settle-batches'}")

    def sized(self, smoke: bool) -> "CardConfig":
        """This config at smoke size (SMOKE_SIZES replaced), or as it is."""
        return dataclasses.replace(self, **SMOKE_SIZES) if smoke else self


def config_to_json(config: CardConfig) -> str:
    """`config` as a JSON object (the part processes get it so)."""
    return json.dumps(dataclasses.asdict(config))


def config_from_json(text: str) -> CardConfig:
    """The CardConfig of `config_to_json` (lists back to tuples)."""
    fields = json.loads(text)
    return CardConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


# ----------------------------------------------------------------------------- one part


@dataclasses.dataclass(frozen=True)
class PartOutcome:
    """How one part's process ended."""

    status: str  # "ok", "failed", "timed out" or "skipped"
    seconds: float  # wall seconds it ran
    limit_s: float  # its time limit (0: skipped)
    detail: str  # one line: the error, what was cut short or why it was skipped


def _last_error(lines: Sequence[str]) -> str:
    """The most telling line of a crashed process's stderr (an exception line, else the last)."""
    lines = [ln.strip() for ln in lines if ln.strip()]
    for line in reversed(lines):
        if "Error" in line or "Exception" in line or "error:" in line:
            return line[:500]
    return lines[-1][:500] if lines else "no error output"

def run_part(part: str, config: CardConfig, path: Path, meta: dict, accelerator: bool,
             limit_s: float, env: dict) -> PartOutcome:
    """Runs one part in a new process (eval.bench.card_parts) for at most `limit_s` seconds and
    leaves its results file at `path` in its final state: the part's own (status "ok",
    or "failed" with its exception), or, when the process was killed or crashed, the rows
    it wrote with status "timed out" or "failed" and the error."""
    start = time.monotonic()
    cmd = [sys.executable, "-m", "eval.bench.card_parts", "--part", part, "--config",
           config_to_json(config), "--out", str(path), "--meta", json.dumps(meta),
           "--deadline", str(time.time() + limit_s)]
    cmd.append("--accelerator" if accelerator else "--no-accelerator")

    def interrupted():  # Ctrl-C or SIGTERM: the part was stopped too; say so in its file
        _finish(path, _read(path), part, meta, "failed", "the run was interrupted",
                time.monotonic() - start, limit_s)

    run = run_echoed(cmd, limit_s, stream="stderr", echo=sys.stderr, group=True,
                     grace_s=STOP_GRACE_S, join_s=STOP_GRACE_S, keep_lines=60,
                     interrupted=interrupted, cwd=ROOT, env=env)
    seconds = time.monotonic() - start
    data = _read(path)
    if run.timed_out:
        rows = len(data["rows"]) if data and data.get("status") == "running" else 0
        detail = f"stopped at its limit of {limit_s:.0f} s" + (
            f" after {rows} row{'s' if rows > 1 else ''}" if rows else "")
        _finish(path, data, part, meta, "timed out", detail, seconds, limit_s)
        return PartOutcome("timed out", seconds, limit_s, detail)
    if data and data.get("status") in ("ok", "failed", "timed out"):
        detail = data.get("error") or data.get("detail") or ""
        _finish(path, data, part, meta, data["status"], detail, seconds, limit_s)
        return PartOutcome(data["status"], seconds, limit_s, detail)
    code = run.returncode
    why = (f"killed by {signal.Signals(-code).name}" if code < 0 else f"exited with {code}")
    detail = f"the process {why}: {_last_error(run.lines)}"
    _finish(path, data, part, meta, "failed", detail, seconds, limit_s)
    return PartOutcome("failed", seconds, limit_s, detail)


def _read(path: Path) -> dict | None:
    """The part's results file as last written, None when there is none (or it is unreadable)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("rows") else None


def _finish(path: Path, data: dict | None, part: str, meta: dict, status: str, detail: str,
            seconds: float, limit_s: float) -> None:
    """Writes the part's file in its final state (keeping the rows it wrote, if any) and
    removes temporary files a killed write left behind."""
    for stale in Path(path).parent.glob(f".{Path(path).name}.*.tmp"):
        stale.unlink(missing_ok=True)
    if data is None or data.get("columns") == ["part", "status", "detail"]:
        data = status_table(part, status, detail)
    head = dict(meta, part=part, status=status, seconds=round(seconds, 1),
                limit_s=round(limit_s, 1), **({} if status == "ok" else {"error": detail}))
    rest = {k: v for k, v in data.items() if k not in head and k != "error"}
    write_json(path, dict(head, **rest))


# ----------------------------------------------------------------------------- the run


def plan_limits(remaining: float, todo: Sequence[str], size: str) -> tuple[float, float]:
    """(minimum, limit) seconds of todo[0] when `remaining` seconds are left for the parts
    `todo`: its share of them (SHARES), at least its minimum, at most what is left less the
    time a stop takes."""
    need = MIN_SECONDS[size][todo[0]]
    shares = SHARES[size]
    share = remaining * shares[todo[0]] / sum(shares[p] for p in todo)
    return need, min(remaining - STOP_GRACE_S, max(need, share))


def run_card(config: CardConfig, command: str = "python -m eval.bench_all") -> dict:
    """Runs the parts of `config` in order within its budget; returns the run's index (INDEX_FILE).

    Prints one line as each part starts and ends, and the skipped parts at the end. A
    SIGTERM or Ctrl-C stops the running part, records it as failed and ends the run."""
    start = time.monotonic()
    if threading.current_thread() is not threading.main_thread():
        return _run_card(config, command, start)  # signal handlers belong to the main thread
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        return _run_card(config, command, start)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _terminated(signum, frame):
    """SIGTERM ends the run as Ctrl-C does: the running part is stopped and recorded."""
    raise KeyboardInterrupt(f"signal {signum}")


def _run_card(config: CardConfig, command: str, start: float) -> dict:
    info = probe_device(ROOT)
    accelerator = is_accelerator(info)
    smoke = config.smoke or (not config.full and not accelerator)
    size = "smoke" if smoke else "full"
    sized = config.sized(smoke)
    if sized.plan_preset is None:
        sized = dataclasses.replace(sized, plan_preset="gpu" if accelerator else "cpu")
    out = Path(config.out or ("results/card_smoke" if smoke else "docs/results"))
    out.mkdir(parents=True, exist_ok=True)
    cache = config.cache_dir or tempfile.mkdtemp(prefix="nerp_card_cache_")
    env = dict(os.environ, XLA_PYTHON_CLIENT_MEM_FRACTION=str(config.mem_fraction),
               NERP_JAX_CACHE_DIR=cache, PYTHONUNBUFFERED="1")
    card = (info.get("nvidia_smi", "").split(",")[0] or info["device_kind"]) if accelerator \
        else f"no GPU ({info['cpus']}-core CPU)"
    meta = {"measured_on": datetime.date.today().isoformat(), "device": describe_device(info),
            "card": card, "command": command, "source": "measured by eval.bench_all",
            "size": size}
    commit = checkout_commit(ROOT)
    if commit:
        meta["commit"] = commit
    print(f"[bench_all] {card}; {meta['device']}; {size} size; budget {config.budget_s:.0f} s; "
          f"parts {', '.join(config.parts)}; results in {out}" +
          (f"; device probe: {info['error']}" if "error" in info else ""), flush=True)
    outcomes: dict[str, PartOutcome] = {}

    def write_index():
        rows = []
        for p in config.parts:
            o = outcomes.get(p)
            rows.append([p, o.status if o else "pending",
                         f"{o.seconds:.0f}" if o and o.status != "skipped" else "",
                         f"{o.limit_s:.0f}" if o and o.limit_s else "", part_file(p),
                         (o.detail if o else "") or "-"])
        write_json(out / INDEX_FILE, dict(
            meta, budget_s=config.budget_s, parts=list(config.parts),
            seconds=round(time.monotonic() - start, 1),
            columns=["part", "status", "seconds", "limit s", "file", "detail"], rows=rows))

    write_index()
    try:
        for i, part in enumerate(config.parts):
            remaining = config.budget_s - (time.monotonic() - start)
            need, limit = plan_limits(remaining, config.parts[i:], size)
            path = out / part_file(part)
            if limit < need:
                detail = f"needs {need} s, {max(remaining, 0):.0f} s of the budget left"
                outcomes[part] = PartOutcome("skipped", 0.0, 0.0, detail)
                _finish(path, None, part, meta, "skipped", detail, 0.0, 0.0)
                print(f"[bench_all] {part}: skipped ({detail})", flush=True)
                write_index()
                continue
            print(f"[bench_all] {part} ({i + 1}/{len(config.parts)}): running, limit "
                  f"{limit:.0f} s of {remaining:.0f} s left", flush=True)
            try:
                outcomes[part] = run_part(part, sized, path, meta, accelerator, limit, env)
            except BaseException:
                outcomes[part] = PartOutcome("failed", 0.0, limit, "the run was interrupted")
                write_index()
                raise
            o = outcomes[part]
            print(f"[bench_all] {part}: {o.status} in {o.seconds:.0f} s -> {path}"
                  + (f" ({o.detail})" if o.detail else ""), flush=True)
            write_index()
    finally:
        if config.cache_dir is None:
            import shutil

            shutil.rmtree(cache, ignore_errors=True)
    skipped = [p for p, o in outcomes.items() if o.status == "skipped"]
    failed = [p for p, o in outcomes.items() if o.status in ("failed", "timed out")]
    print(f"[bench_all] done in {time.monotonic() - start:.0f} s; skipped parts: "
          f"{', '.join(skipped) or 'none'}; failed or timed out: {', '.join(failed) or 'none'}",
          flush=True)
    return json.loads((out / INDEX_FILE).read_text())


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (`python -m eval.bench_all --help`); exit status 1 when a
    part failed or timed out, 130 when the run was interrupted."""
    prog = "python -m eval.bench_all"
    config = cli.parse(CardConfig, argv, prog=prog)
    if config.out and os.path.exists(config.out) and not os.path.isdir(config.out):
        cli.fail(prog, f"--out: {config.out!r} is a file, not a folder")
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        index = run_card(config, " ".join(["python -m eval.bench_all", *map(shlex.quote, args)]))
    except KeyboardInterrupt:
        print("[bench_all] interrupted; the files written so far stand", file=sys.stderr)
        return 130
    return int(any(row[1] in ("failed", "timed out") for row in index["rows"]))


if __name__ == "__main__":
    sys.exit(main())
