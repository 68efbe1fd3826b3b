"""Core training speed: the padded segment-max path beside object-count buckets.

    python -m eval.bench.bench_train --data DIR       # a demonstration dataset (e.g. --mix suites)
    python -m eval.bench.bench_train --data DIR --out docs/results/bench_train.json

Two code paths of `train.loop`, in one process:
  * "padded": every sample padded to the data's N slots, f_Theta's maxes as
    `jraph.segment_max` (aggregation "segment"), the fixed-shape jitted chunk;
  * "buckets": object-count buckets (`train.buckets`), f_Theta's face maxes
    (aggregation "faces": the whole batch encoded at once, k-set-major, with the pair
    and triple levels' first layer in parts, see `nerp_jax.kgnn`), one jitted step per
    bucket shape.
Rows: one optimiser step (value_and_grad of `train.losses.core_loss` and the update) at
each slot count, all slots valid; then one epoch over the first `max_samples` samples of
`--data`, after a warm-up that compiles every shape, with its samples per second (the
padded path drops the last partial batch, as it does when training). Times are medians
of `reps` (`epoch_reps`) calls, in seconds of wall time; the two paths take turns call
by call, so that the load of a shared machine falls on both alike.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Sequence

import jax
import numpy as np

from envs import cli
from nerp_jax.models import ModelConfig, init_params
from train import buckets, loop, losses, sharding
from train.config import LossConfig, OptimConfig, TrainLoopConfig

PATHS = {"padded": ("segment", None), "buckets": ("faces", buckets.DEFAULT_BUCKETS)}


@dataclasses.dataclass(frozen=True)
class TrainBench:
    """Core training step and epoch times, padded segment-max path vs buckets."""

    data: str = ""  # demonstration dataset for the epoch rows ("": step rows only)
    max_samples: int = 512  # the epoch covers this many samples of --data (its first ones)
    slots: cli.Ints = (3, 5, 8, 10, 12)  # slot counts of the step rows
    hidden: int = 512  # ModelConfig.hidden (the shipped model's)
    batch_size: int = 64  # samples per step
    reps: int = 3  # timed calls per step row and path (the paths take turns)
    epoch_reps: int = 2  # timed epochs per path (after one untimed, the paths take turns)
    out: str = ""  # write the results table (JSON, eval.report's "table" kind) here


def _state(params, optim: OptimConfig, mesh) -> loop.TrainState:
    state = loop.TrainState(step=np.int32(0), params=params,
                            opt_state=loop.make_optimizer(optim).init(params))
    return sharding.put_replicated(sharding.to_host(state), mesh)


def _task(model: ModelConfig, path: str) -> loop.Task:
    aggregation, slots = PATHS[path]
    return loop.core_task(model, LossConfig(), 256, 0, buckets=slots, aggregation=aggregation)


def full_batch(slots: int, batch_size: int, seed: int = 0) -> dict[str, np.ndarray]:
    """batch_size random demonstrations of `slots` valid objects each."""
    rng = np.random.default_rng(seed)
    selected = rng.integers(0, slots, batch_size).astype(np.int32)
    return {"nodes": rng.uniform(-0.3, 0.6, (batch_size, slots, 6)).astype(np.float32),
            "mask": np.ones((batch_size, slots), bool), "selected": selected,
            "select_options": np.arange(slots) == selected[:, None],
            "delta": rng.normal(0, 0.1, (batch_size, 3)).astype(np.float32),
            "goal_reached": rng.uniform(size=batch_size) < 0.5}


def step_call(task: loop.Task, params, slots: int, batch_size: int, mesh):
    """() -> None: one optimiser step at `slots` (all valid), blocked until done."""
    step = loop.make_bucket_step_fn(task, OptimConfig(), 0, mesh)
    part = sharding.put_replicated(full_batch(slots, batch_size), mesh)
    state = _state(params, OptimConfig(), mesh)
    index, weight = np.arange(batch_size, dtype=np.int32), np.ones(batch_size, np.float32)
    return lambda: jax.block_until_ready(step(state, part, index, weight))


def epoch_call(task: loop.Task, params, data: dict, model: ModelConfig, batch_size: int,
               mesh):
    """(warm-up, epoch, steps, samples): warm-up() compiles every shape of `task` on
    `data`; epoch() runs one epoch, blocked until done; the epoch's steps and samples."""
    config = TrainLoopConfig(batch_size=batch_size)
    if task.buckets is None:
        steps, run = loop.fixed_runner(task, OptimConfig(), config, 0, mesh, data)
        samples, warm_steps = steps * batch_size, [(0, 1)]
    else:
        split = buckets.split_buckets(data, task.buckets, model.max_objects)
        steps, run = loop.bucket_runner(task, OptimConfig(), config, 0, mesh, split)
        samples = sum(split.sizes)
        part = buckets.epoch_schedule(0, 1, 0, split.sizes, batch_size)[0]
        warm_steps = [(int(np.flatnonzero(part == p)[0]), 1) for p in range(len(split.sizes))]
    state = _state(params, OptimConfig(), mesh)

    def warm_up():
        for start, count in warm_steps:
            jax.block_until_ready(run(state, 0, start, count))

    return warm_up, lambda: jax.block_until_ready(run(state, 1, 0, steps)), steps, samples


def interleaved(calls: dict, reps: int) -> tuple[dict, dict]:
    """Times {name: () -> None}: a first (compiling) call of each, then `reps` rounds
    that call each once in turn, so that a change of the machine's load falls on every
    path alike. Returns ({name: first call s}, {name: median s of the rounds}, nan
    without rounds)."""
    first, times = {}, {name: [] for name in calls}
    for name, call in calls.items():
        began = time.perf_counter()
        call()
        first[name] = time.perf_counter() - began
    for _ in range(reps):
        for name, call in calls.items():
            began = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - began)
    return first, {name: statistics.median(t) if t else float("nan")
                   for name, t in times.items()}


def load_subset(path: str, max_samples: int) -> dict[str, np.ndarray]:
    """The first `max_samples` samples of a demonstration dataset (checked)."""
    from train.data import format as data_format

    arrays = losses.with_select_options(data_format.load_demos(path))
    losses.check_demos(arrays)
    return {k: np.asarray(arrays[k])[:max_samples] for k in losses.DEMO_KEYS}


def run(args: TrainBench) -> dict:
    """Measures every row; returns the results table (columns, rows and the raw numbers)."""
    mesh = sharding.data_mesh(jax.devices()[:1])
    subset = load_subset(args.data, args.max_samples) if args.data else None
    max_objects = max(max(args.slots), subset["mask"].shape[1] if subset else 0)
    model = ModelConfig(hidden=args.hidden, max_objects=max_objects)
    params = init_params(jax.random.key(0), model)["core"]
    raw = {"steps": {}, "epoch": {}}
    for slots in args.slots:
        calls = {path: step_call(_task(model, path), params, slots, args.batch_size, mesh)
                 for path in PATHS}
        first, median = interleaved(calls, args.reps)
        for path in PATHS:
            raw["steps"].setdefault(str(slots), {})[path] = {"first_s": first[path],
                                                             "step_s": median[path]}
            print(f"step N={slots} {path}: first {first[path]:.2f} s, "
                  f"step {median[path]:.3f} s", flush=True)
    if subset is not None:
        counts = buckets.split_buckets(subset, buckets.DEFAULT_BUCKETS, max_objects).counts()
        raw["epoch_buckets"] = counts
        epochs = {path: epoch_call(_task(model, path), params, subset, model,
                                   args.batch_size, mesh) for path in PATHS}
        warm, _ = interleaved({path: e[0] for path, e in epochs.items()}, 0)
        _, seconds = interleaved({path: e[1] for path, e in epochs.items()}, args.epoch_reps)
        for path, (_, _, steps, samples) in epochs.items():
            raw["epoch"][path] = {"warmup_s": warm[path], "epoch_s": seconds[path],
                                  "steps": steps, "samples": samples,
                                  "samples_per_s": samples / seconds[path]}
            print(f"epoch {path}: {seconds[path]:.1f} s, {steps} steps, "
                  f"{samples / seconds[path]:.1f} samples/s (warm-up {warm[path]:.1f} s)",
                  flush=True)
    return {"columns": ["row", "padded, segment max", "buckets, face max", "speedup"],
            "rows": _rows(raw), "raw": raw}


def _rows(raw: dict) -> list[list[str]]:
    rows = []
    for slots, times in raw["steps"].items():
        old, new = times["padded"]["step_s"], times["buckets"]["step_s"]
        rows.append([f"step, N = {slots} (s)", f"{old:.3f}", f"{new:.3f}", f"{old / new:.1f}x"])
    if raw["epoch"]:
        old, new = raw["epoch"]["padded"], raw["epoch"]["buckets"]
        rows.append([f"epoch of {new['samples']} mixture samples (s)",
                     f"{old['epoch_s']:.1f} ({old['steps']} steps)",
                     f"{new['epoch_s']:.1f} ({new['steps']} steps)",
                     f"{old['epoch_s'] / new['epoch_s']:.1f}x"])
        rows.append(["samples/s", f"{old['samples_per_s']:.1f}", f"{new['samples_per_s']:.1f}",
                     f"{new['samples_per_s'] / old['samples_per_s']:.1f}x"])
    return rows


def main(argv: Sequence[str] | None = None) -> dict:
    """Command line: prints every row as it is measured, then the table; --out writes it."""
    args = cli.parse(TrainBench, argv, prog="python -m eval.bench.bench_train")
    if args.data and not Path(args.data).is_dir():
        cli.fail("python -m eval.bench.bench_train", f"--data: {args.data!r} is not a folder")
    table = run(args)
    for row in [table["columns"]] + table["rows"]:
        print(" | ".join(row))
    if args.out:
        command = ("python -m eval.bench.bench_train "
                   + " ".join(sys.argv[1:] if argv is None else argv))
        device = (f"{os.cpu_count()}-core CPU" if jax.default_backend() == "cpu"
                  else jax.devices()[0].device_kind)
        table = {"measured_on": time.strftime("%Y-%m-%d"),
                 "device": f"{device}, jax {jax.__version__}", "command": command, **table}
        Path(args.out).write_text(json.dumps(table, indent=2) + "\n")
    return table


if __name__ == "__main__":
    main()
