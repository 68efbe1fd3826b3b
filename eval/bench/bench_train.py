"""Core training speed: the padded segment-max path beside object-count buckets.

    python -m eval.bench.bench_train --data DIR       # a demonstration dataset (e.g. --mix suites)
    python -m eval.bench.bench_train --data DIR --out docs/results/bench_train.json
    python -m eval.bench.bench_train --data DIR --devices 2  # buckets on 1 and on 2 devices

Two code paths of `train.loop`, in one process:
  * "padded": every sample padded to the data's N slots, f_Theta's maxes as
    `jraph.segment_max` (aggregation "segment"), the fixed-shape jitted chunk;
  * "buckets": object-count buckets (`train.buckets`), f_Theta's face maxes
    (aggregation "faces": the whole batch encoded at once, k-set-major, with the pair
    and triple levels' first layer in parts, see `nerp_jax.kgnn`), one jitted step per
    bucket shape.
With `--devices N` (N > 1) the buckets path runs a second time, its batches split over
N devices (`train.sharding`'s data parallelism); on the CPU those are N host devices,
which `main` sets up before jax starts (`train.sharding.set_host_device_count`).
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

PROG = "python -m eval.bench.bench_train"
PATHS = {"padded": ("segment", None), "buckets": ("faces", buckets.DEFAULT_BUCKETS)}
COLUMNS = {"padded": "padded, segment max", "buckets": "buckets, face max"}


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
    devices: int = 1  # N: also time buckets split over N devices (CPU: N host devices, set before jax starts)

    def __post_init__(self):
        if self.devices < 1:
            raise ValueError(f"--devices {self.devices} must be at least 1")
        if self.batch_size % self.devices:
            raise ValueError(f"--batch-size {self.batch_size} does not split evenly over "
                             f"--devices {self.devices}")


@dataclasses.dataclass(frozen=True)
class Column:
    """One timed column: a code path of PATHS on the first `devices` devices."""

    name: str  # key of the raw numbers ("padded", "buckets", "buckets_2dev")
    code: str  # key of PATHS
    devices: int  # devices of its data mesh

    @property
    def column(self) -> str:
        """The table's column title."""
        return COLUMNS[self.code] + (f", {self.devices} devices" if self.devices > 1 else "")


def timed_paths(devices: int) -> list[Column]:
    """The padded and buckets paths on one device, and buckets on `devices` if > 1."""
    paths = [Column("padded", "padded", 1), Column("buckets", "buckets", 1)]
    if devices > 1:
        paths.append(Column(f"buckets_{devices}dev", "buckets", devices))
    return paths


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
    paths = timed_paths(args.devices)
    meshes = {path.name: sharding.data_mesh(sharding.first_devices(path.devices,
                                                                    args.batch_size))
              for path in paths}
    subset = load_subset(args.data, args.max_samples) if args.data else None
    max_objects = max(max(args.slots), subset["mask"].shape[1] if subset else 0)
    model = ModelConfig(hidden=args.hidden, max_objects=max_objects)
    params = init_params(jax.random.key(0), model)["core"]
    tasks = {path.name: _task(model, path.code) for path in paths}
    raw = {"steps": {}, "epoch": {}, "devices": {path.name: path.devices for path in paths}}
    for slots in args.slots:
        calls = {name: step_call(task, params, slots, args.batch_size, meshes[name])
                 for name, task in tasks.items()}
        first, median = interleaved(calls, args.reps)
        for name in tasks:
            raw["steps"].setdefault(str(slots), {})[name] = {"first_s": first[name],
                                                             "step_s": median[name]}
            print(f"step N={slots} {name}: first {first[name]:.2f} s, "
                  f"step {median[name]:.3f} s", flush=True)
    if subset is not None:
        counts = buckets.split_buckets(subset, buckets.DEFAULT_BUCKETS, max_objects).counts()
        raw["epoch_buckets"] = counts
        epochs = {name: epoch_call(task, params, subset, model, args.batch_size,
                                   meshes[name]) for name, task in tasks.items()}
        warm, _ = interleaved({name: e[0] for name, e in epochs.items()}, 0)
        _, seconds = interleaved({name: e[1] for name, e in epochs.items()}, args.epoch_reps)
        for name, (_, _, steps, samples) in epochs.items():
            raw["epoch"][name] = {"warmup_s": warm[name], "epoch_s": seconds[name],
                                  "steps": steps, "samples": samples,
                                  "samples_per_s": samples / seconds[name]}
            print(f"epoch {name}: {seconds[name]:.1f} s, {steps} steps, "
                  f"{samples / seconds[name]:.1f} samples/s (warm-up {warm[name]:.1f} s)",
                  flush=True)
    return {"columns": _columns(paths), "rows": _rows(raw, paths), "raw": raw}


def _columns(paths: list[Column]) -> list[str]:
    """The table's titles: the row, each path, then the speedup of each new path over
    the first (padded) one."""
    new = paths[1:]
    speedups = (["speedup"] if len(new) == 1 else
                [f"speedup, {p.devices} device{'s' * (p.devices > 1)}" for p in new])
    return ["row"] + [p.column for p in paths] + speedups


def _rows(raw: dict, paths: list[Column]) -> list[list[str]]:
    """One row per slot count, then the epoch and its samples per second; the speedups
    are old / new time (new / old rate) against the first path."""
    base, new = paths[0].name, [p.name for p in paths[1:]]
    rows = []
    for slots, times in raw["steps"].items():
        step = {name: times[name]["step_s"] for name in times}
        rows.append([f"step, N = {slots} (s)"] + [f"{step[p.name]:.3f}" for p in paths]
                    + [f"{step[base] / step[n]:.1f}x" for n in new])
    if raw["epoch"]:
        epoch = raw["epoch"]
        rows.append([f"epoch of {epoch[new[0]]['samples']} mixture samples (s)"]
                    + [f"{epoch[p.name]['epoch_s']:.1f} ({epoch[p.name]['steps']} steps)"
                       for p in paths]
                    + [f"{epoch[base]['epoch_s'] / epoch[n]['epoch_s']:.1f}x" for n in new])
        rows.append(["samples/s"] + [f"{epoch[p.name]['samples_per_s']:.1f}" for p in paths]
                    + [f"{epoch[n]['samples_per_s'] / epoch[base]['samples_per_s']:.1f}x"
                       for n in new])
    return rows


def main(argv: Sequence[str] | None = None) -> dict:
    """Command line: prints every row as it is measured, then the table; --out writes it."""
    args = cli.parse(TrainBench, argv, prog=PROG)
    if args.devices > 1:  # before jax's first computation starts the backends
        sharding.set_host_device_count(args.devices)
    cli.checked(PROG, lambda a: sharding.first_devices(a.devices, a.batch_size), args)
    if args.data and not Path(args.data).is_dir():
        cli.fail(PROG, f"--data: {args.data!r} is not a folder")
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
