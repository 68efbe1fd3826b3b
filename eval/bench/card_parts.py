"""The parts of `eval.bench_all`'s card, each run in a process of its own.

`eval.bench_all` starts `python -m eval.bench.card_parts --part NAME ...` for every part; the
process imports what its part needs, runs it and writes the part's table after every row
(`Emitter`, atomically), then once more with status "ok", or "failed" and the exception.
Each part function takes the sized CardConfig, the `PartJob` and the emitter, and
measures with the benchmarks' own library functions (eval.bench.bench_plan,
eval.bench.bench_first_call, eval.bench.bench_settle, train.data.generate_demos,
eval.loop.evaluate).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import sys
import tempfile
import time
import traceback

from envs import cli
from eval.bench.bench_all import PARTS, CardConfig, config_from_json
from eval.bench.card_files import status_table, write_json
from eval.bench.pytest_counts import COLLECTED, parse_pytest
from eval.bench.watched_process import run_echoed

MJX_ON_CPU = "not run: MJX mesh programs compile for minutes on a CPU"


@dataclasses.dataclass(frozen=True)
class PartJob:
    """One part of eval.bench_all's card (eval.bench_all starts this process)."""

    part: str  # which part (eval.bench.bench_all.PARTS)
    config: str  # the sized eval.bench.bench_all.CardConfig, as JSON
    out: str  # the part's results file
    meta: str = "{}"  # JSON object of fields every write carries (date, device, command, size)
    accelerator: bool = False  # JAX sees a GPU or TPU (probed once by eval.bench_all)
    deadline: float = 0.0  # time.time() by which the part is stopped (0: none)

    def __post_init__(self):
        if self.part not in PARTS:
            raise ValueError(f"--part: unknown part {self.part!r}; the parts are "
                             f"{', '.join(PARTS)}")


class PartTimeout(Exception):
    """The part stopped its own work at its deadline (its rows so far stand)."""


class Emitter:
    """Writes the part's table after every row: `emit(columns, rows, **fields)`."""

    def __init__(self, job: PartJob):
        self.path, self.part = job.out, job.part
        self.meta = json.loads(job.meta)
        self.last: dict = {}

    def __call__(self, columns, rows, **fields) -> None:
        self.last = dict(fields, columns=list(columns), rows=[list(r) for r in rows])
        self.write("running")

    def write(self, status: str, **fields) -> None:
        data = self.last if self.last.get("rows") else status_table(self.part, status,
                                                                    fields.get("error", ""))
        head = dict(self.meta, part=self.part, status=status, **fields)
        write_json(self.path, dict(head, **{k: v for k, v in data.items() if k not in head}))


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.1f} ms"


# ----------------------------------------------------------------------------- plan


PLAN_COLUMNS = ["measurement", "objects", "compile s", "time", "reference s", "speedup"]


def plan_part(config: CardConfig, job: PartJob, emit: Emitter) -> None:
    """`nerp_jax.plan` latency beside the Python-loop reference, per-problem batched
    planning, and the first call of fresh processes (cold and warm compilation cache)."""
    # This process and the fresh ones it starts hold the GPU together: half each (set
    # before JAX starts its backend, inherited by the fresh processes).
    fraction = os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION")
    if fraction:
        os.environ["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{float(fraction) / 2:.3f}"
    import jax

    from eval.bench import bench_first_call, bench_plan
    from nerp_jax.models import ModelConfig, init_params
    from nerp_jax.config import PlanConfig

    model = ModelConfig()
    preset = config.plan_preset
    plan_config = getattr(PlanConfig, preset)(model=model)
    params = init_params(jax.random.key(0), model)
    jax.config.update("jax_enable_compilation_cache", False)  # time real compiles
    rows, records = [], []
    sizes = plan_config.sizes
    notes = (f"{preset} preset ({sizes.n_rollouts} rollouts x {sizes.num_candidates} "
             f"candidates, pair budget {plan_config.collision.pair_budget}), "
             f"untrained networks, synthetic box scenes of {config.plan_points} points per "
             f"object; time: the median of {config.plan_repeats} plan calls after compile; "
             "batched rows: ms per problem of M problems with half their horizon left; "
             "first-call rows: a fresh process with the shipped model, its first plan call "
             "(tracing, compiling or loading, planning)")
    for n in config.plan_objects:
        r = bench_plan.bench_one(params, plan_config, n, config.plan_points,
                                 config.plan_repeats, with_reference=True)
        records.append(dict(r, kind="plan", preset=preset))
        rows.append([f"plan ({preset} preset)", str(n), f"{r['compile_s']:.1f}",
                     _ms(r["plan_s"]), f"{r['reference_s']:.2f}",
                     f"{r['reference_s'] / r['plan_s']:.1f}x"])
        emit(PLAN_COLUMNS, rows, notes=notes, records=records)
    if config.plan_batch:
        n = max(config.plan_objects)
        r = bench_plan.bench_batch(params, plan_config, n, config.plan_points,
                                   config.plan_batch, config.plan_repeats)
        records.append(dict(r, kind="batch", preset=preset))
        for key, label in (("single", "one plan call at a time"), ("vmap", "jax.vmap(plan)"),
                           ("lockstep", "plan_batch (lockstep)")):
            rows.append([f"{label}, M = {r['batch']}, per problem", str(n), "",
                         _ms(r[f"{key}_s"]), "", ""])
        emit(PLAN_COLUMNS, rows, notes=notes, records=records)
    for n in config.first_call_objects:
        with tempfile.TemporaryDirectory() as cache:
            for state in ("cold", "warm"):
                r = bench_first_call.first_call(preset, n, cache)
                records.append(dict(r, kind="first_call", cache=state, objects=n,
                                    preset=preset))
                rows.append([f"first plan call of a fresh process, {state} cache "
                             f"(import + load {r['import_load_s']:.1f} s, second call "
                             f"{_ms(r['second_plan_s'])})", str(n), "",
                             f"{r['first_plan_s']:.1f} s", "", ""])
                emit(PLAN_COLUMNS, rows, notes=notes, records=records)


# ----------------------------------------------------------------------------- settle


SETTLE_COLUMNS = ["backend", "batch", "compile s", "run s", "placements/s", "next scene s",
                  "valid", "same verdict as C"]
SETTLE_LABELS = {"c": "C MuJoCo, {threads} threads", "mjx": "MJX",
                 "mjx_merged": "MJX, merged mesh pairs + culling to {cull} pairs"}


def settle_order(variants, batches) -> list[tuple[str, int]]:
    """(variant, batch) in the order they run: batch by batch, each batch's variants in
    the given order, except plain MJX (measured before, the slowest to compile), whose rows
    come after every batch of the others."""
    first = [(v, b) for b in batches for v in variants if v != "mjx"]
    return first + [("mjx", b) for b in batches if "mjx" in variants]


def settle_part(config: CardConfig, job: PartJob, emit: Emitter) -> None:
    """Placements verified per second per variant and batch (`settle_order`); an MJX row
    names the fraction of its candidates given the same verdict and reason as C, filled in
    once the C row of its batch exists."""
    import numpy as np

    from envs.world.problems import generate_problem
    from envs.world.scene import build_scene
    from eval.bench import bench_settle

    threads = os.cpu_count() or 1
    scenes = [build_scene(generate_problem(k, config.settle_objects)) for k in range(2)]
    rows, records, reasons = [], [], {}  # reasons: (variant, batch) -> int[batch]
    notes = (f"{config.settle_objects} objects, {config.settle_steps} steps per candidate (no "
             f"early end), one object teleported per candidate (the same candidates for "
             f"every backend of a batch); MJX fast compile {config.fast_compile}; compile s: "
             "the first call less a second; run s: the second call; next scene s: the same "
             "batch for another problem; same verdict: the fraction of candidates MJX gives "
             "the same verdict and reason as C")

    def agreement():  # fills the "same verdict as C" cells of every MJX row that has its C row
        for row, record in zip(rows, records):
            key, c_key = (record["variant"], record["batch"]), ("c", record["batch"])
            if key[0] != "c" and key in reasons and c_key in reasons:
                same = float(np.mean(reasons[key] == reasons[c_key]))
                record["same_as_c"] = same
                row[-1] = f"{100 * same:.1f} %"

    for variant, batch in settle_order(config.settle_variants, config.settle_batches):
        label = SETTLE_LABELS[variant].format(threads=threads, cull=config.cull_pairs)
        if variant != "c" and not job.accelerator:
            rows.append([label, str(batch), MJX_ON_CPU, "", "", "", "", ""])
            records.append({"variant": variant, "batch": batch, "run": False})
            emit(SETTLE_COLUMNS, rows, notes=notes, records=records)
            continue
        backend = "c" if variant == "c" else "mjx"
        merged = variant == "mjx_merged"
        args = bench_settle.SettleBench(
            objects=config.settle_objects, batches=(batch,), steps=config.settle_steps,
            backends=(backend,), fast_compile=config.fast_compile, threads=threads,
            max_geom_pairs=config.cull_pairs if merged else -1, merge_mesh_pairs=merged)
        r = bench_settle.bench(scenes, bench_settle.settle_config(args, backend), batch, 0)
        reasons[(variant, batch)] = np.asarray(r.pop("reasons"))
        records.append(dict(r, variant=variant, batch=batch, same_as_c=None))
        rows.append([label, str(batch), f"{r['compile_s']:.1f}", f"{r['run_s']:.2f}",
                     f"{r['per_s']:.1f}", f"{r['next_scene_s']:.2f}", f"{r['valid']:.2f}",
                     "" if variant == "c" else "no C row"])
        agreement()
        emit(SETTLE_COLUMNS, rows, notes=notes, records=records)


# ----------------------------------------------------------------------------- demos


DEMO_COLUMNS = ["physics", "problems", "first run s", "second run s", "problems/min",
                "7,000 problems, min", "expert success"]


def demos_part(config: CardConfig, job: PartJob, emit: Emitter) -> None:
    """Lockstep demonstrations (one shard) per physics backend: a first run (compiles) and
    a second on the next problems (compiled); the rate is the second run's."""
    from envs.physics.settle import SettleConfig
    from train.data.demos import DemoConfig, generate_demos

    n = config.demo_problems
    threads = os.cpu_count() or 1
    rows, records = [], []
    notes = (f"train.data.generate_demos, {config.demo_objects} objects, {n} problems per run "
             f"solved in lockstep in one shard, C settles on {threads} threads; second run: "
             "the next problems in the same process")
    for physics in config.demo_physics:
        label = "MJX" if physics == "mjx" else f"C MuJoCo, {threads} threads"
        if physics == "mjx" and not job.accelerator:
            rows.append([label, str(n), MJX_ON_CPU, "", "", "", ""])
            emit(DEMO_COLUMNS, rows, notes=notes, records=records)
            continue
        demo = DemoConfig(num_objects=config.demo_objects, physics=physics,
                          settle=SettleConfig(threads=threads))
        times, metas = [], []
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(2):
                start = time.perf_counter()
                metas.append(generate_demos(os.path.join(tmp, str(k)),
                                            dataclasses.replace(demo, seed=k * n), n,
                                            problems_per_shard=n, progress=False))
                times.append(time.perf_counter() - start)
        rate = 60.0 * n / times[1]
        success = metas[1]["summary"]["expert_success_rate"]
        records.append({"physics": physics, "problems": n, "first_s": times[0],
                        "second_s": times[1], "problems_per_min": rate,
                        "samples": metas[1]["num_samples"], "expert_success": success})
        rows.append([label, str(n), f"{times[0]:.1f}", f"{times[1]:.1f}", f"{rate:.0f}",
                     f"{7000 / rate:.1f}", f"{100 * success:.0f} %"])
        emit(DEMO_COLUMNS, rows, notes=notes, records=records)


# ----------------------------------------------------------------------------- closed loop


LOOP_COLUMNS = ["executor", "physics", "problems", "success 5 mm", "steps (successes)",
                "wall s", "s per episode", "plan s per step"]


def closed_loop_part(config: CardConfig, job: PartJob, emit: Emitter) -> None:
    """NeRP in the closed loop per executor: wall seconds per episode of one evaluation
    (its compiles included)."""
    from envs.physics.backend import resolve_physics
    from eval.loop.loop_config import ClosedLoopConfig
    from eval.loop.evaluate import EvalConfig, evaluate

    n, count = config.loop_objects, config.loop_problems
    rows, records = [], []
    notes = (f"eval.loop.evaluate: NeRP ({config.plan_preset} preset, shipped model), {n} objects, "
             f"{count} unseen problems of seed 0 in lockstep, --physics {config.loop_physics}; "
             "wall s: the whole evaluation, compiles included")
    for executor in config.loop_executors:
        with tempfile.TemporaryDirectory() as tmp:
            eval_config = EvalConfig(
                object_counts=(n,), planners=("nerp",), problems=count, seeds=(0,),
                plan=config.plan_preset, out_dir=tmp, strips=0, chunk=count, progress=False,
                loop=ClosedLoopConfig(executor=executor, physics=config.loop_physics))
            start = time.perf_counter()
            m = evaluate(eval_config)["summary"][f"nerp/{n}"]
            wall = time.perf_counter() - start
        steps = m["steps"][0]
        records.append({"executor": executor, "physics": resolve_physics(config.loop_physics),
                        "problems": count, "wall_s": wall, "s_per_episode": wall / count,
                        "success_rate_5mm": m["success_rate_5mm"][0], "steps": steps,
                        "plan_time_per_step_s": m["plan_time_per_step_s"]})
        rows.append([executor, resolve_physics(config.loop_physics), str(count),
                     f"{m['success_rate_5mm'][0]:.0f} %",
                     "-" if steps is None or steps != steps else f"{steps:.2f}",
                     f"{wall:.1f}", f"{wall / count:.2f}", f"{m['plan_time_per_step_s']:.3f}"])
        emit(LOOP_COLUMNS, rows, notes=notes, records=records)


# ----------------------------------------------------------------------------- gpu tests


TEST_COLUMNS = ["tier", "passed", "failed", "errors", "skipped", "deselected", "seconds",
                "result"]


def gpu_tests_part(config: CardConfig, job: PartJob, emit: Emitter) -> None:
    """`python -m pytest -m MARKER -q` until the part's deadline; at smoke size only
    collected (`--collect-only`), since the tier compiles MJX programs for minutes on a CPU."""
    smoke = json.loads(job.meta).get("size") == "smoke"
    cmd = [sys.executable, "-m", "pytest", "-m", config.tests_marker, "-q", "-rfE",
           "-p", "no:cacheprovider", *config.tests_args] + (["--collect-only"] if smoke else [])
    tier = f"pytest -m {shlex.quote(config.tests_marker)}" + (" --collect-only" if smoke else "")
    # pytest stays in this process's group, which eval.bench_all stops at the limit; its
    # own stop comes first, so that its counts so far are written.
    timeout = max(1.0, job.deadline - time.time() - 6.0) if job.deadline else None
    start = time.perf_counter()
    run = run_echoed(cmd, timeout, stream="stdout", echo=sys.stdout, group=False, grace_s=3.0,
                     join_s=2.0)
    lines, stopped = run.lines, run.timed_out
    seconds = time.perf_counter() - start
    if smoke and run.returncode == 0:
        found = next((m for m in map(COLLECTED.search, reversed(lines)) if m), None)
        collected = found.group(1) if found else "?"
        result = f"{collected} tests collected (smoke size: not run)"
        emit(TEST_COLUMNS, [[tier, "", "", "", "", (found.group(3) or "") if found else "",
                             f"{seconds:.1f}", result]], detail=result)
        return
    parsed = parse_pytest(lines)
    if stopped:
        result = (f"stopped at the deadline after {seconds:.0f} s: "
                  f"{parsed['passed']} passed, {parsed['failed']} failed so far")
    elif run.returncode in (0, 1) and parsed["finished"]:
        result = parsed["summary"]
    elif run.returncode == 5:  # pytest: no test was collected
        result = "no tests collected"
    else:
        tail = [ln for ln in lines if ln.strip()][-3:]
        raise RuntimeError(f"pytest exited with {run.returncode}: {' / '.join(tail)}")
    if parsed["failed_tests"]:
        result += "; failing: " + ", ".join(parsed["failed_tests"][:10])
    emit(TEST_COLUMNS, [[tier, *(str(parsed[k]) for k in ("passed", "failed", "errors",
                                                          "skipped", "deselected")),
                         f"{seconds:.1f}", result]],
         detail=result, failed_tests=parsed["failed_tests"], returncode=run.returncode)
    if stopped:
        raise PartTimeout(result)


PART_FUNCTIONS = {"plan": plan_part, "settle": settle_part, "demos": demos_part,
                  "closed_loop": closed_loop_part, "gpu_tests": gpu_tests_part}


def run_job(job: PartJob) -> int:
    """Runs the part of `job` and writes its file in its last state; returns the exit status
    (0: ok, 1: the part raised, whose error is in the file)."""
    emit = Emitter(job)
    config = config_from_json(job.config)
    try:
        PART_FUNCTIONS[job.part](config, job, emit)
    except PartTimeout as stop:
        emit.write("timed out", error=str(stop))
        return 1
    except Exception as err:  # noqa: BLE001 - the card records any part's failure
        traceback.print_exc()
        message = f"{type(err).__name__}: {err}".strip()
        emit.write("failed", error=" ".join(message.split())[:2000])
        return 1
    emit.write("ok", **({"detail": emit.last["detail"]} if "detail" in emit.last else {}))
    return 0


def main(argv=None) -> int:
    """Command line of one part's process (eval.bench_all starts it)."""
    return run_job(cli.parse(PartJob, argv, prog="python -m eval.bench.card_parts"))


if __name__ == "__main__":
    sys.exit(main())
