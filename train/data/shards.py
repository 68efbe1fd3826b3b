"""Resumable sharded generation of a dataset (`generate_sharded`; the format: `train.data.format`)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from typing import Callable

import numpy as np
from tqdm import tqdm

from train.data.format import (FORMAT_VERSION, ITEM_PREFIX, META_FILE, load_dataset, read_meta,
                               shard_name, stack_items, write_meta, write_shard)


def _config_dict(config) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _make_shard(path: str, first: int, stop: int, make_item: Callable, bar=None,
                make_items: Callable | None = None) -> str:
    """Generates items [first, stop) and writes them as one shard (atomically)."""
    if make_items is not None:
        items = make_items(first, stop, bar)
    else:
        items = []
        for i in range(first, stop):
            items.append(make_item(i))
            if bar is not None:
                bar.update(1)
    write_shard(path, stack_items(items))
    return path


def _shard_entry(out_dir: str, k: int, items: list[int]) -> dict:
    with np.load(os.path.join(out_dir, shard_name(k))) as z:
        sample_keys = [f for f in z.files if not f.startswith(ITEM_PREFIX)]
        num_samples = int(z[sample_keys[0]].shape[0]) if sample_keys else 0
    return dict(file=shard_name(k), items=items, num_samples=num_samples)


class SettingsMismatch(ValueError):
    """An output directory holds a dataset made with other settings."""


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """"name: stored -> requested" for every (nested) setting of `new` that `old` differs in."""
    out = []
    for key, value in new.items():
        name, stored = f"{prefix}{key}", old.get(key)
        if isinstance(value, dict) and isinstance(stored, dict):
            out += _differences(stored, value, f"{name}.")
        elif stored != value:
            out.append(f"{name}: {stored!r} -> {value!r}")
    return out


def generate_sharded(out_dir: str, *, kind: str, split: str, config, num_items: int,
                     items_per_shard: int, make_item: Callable[[int], dict],
                     summarize: Callable[[dict], dict] | None = None,
                     progress: bool = True, workers: int = 1,
                     make_items: Callable[[int, int, object], list[dict]] | None = None
                     ) -> dict:
    """Generates a dataset of `num_items` items into `out_dir`, resuming if present.

    Args:
      make_item: item index -> dict of arrays (sample arrays with a leading sample axis,
        `problem_*` arrays with a leading axis of length 1); must depend only on the
        index and `config` so that a resumed run equals an uninterrupted one. Picklable
        (e.g. a functools.partial of a module-level function) when workers > 1.
      summarize: all arrays concatenated -> JSON-able statistics for `meta["summary"]`.
      workers: processes generating shards in parallel (1: in this process).
      make_items: (first, stop, bar) -> the items first..stop-1 at once (e.g. solved in
        lockstep), equal to make_item's; it tells `bar` (None in worker processes) of
        each item done. Used instead of make_item when given.
    Returns:
      the final meta dict. Finished shards are skipped; a shard interrupted mid-way
      (only its temporary file exists) is regenerated from its first item.
    """
    if num_items < 1 or items_per_shard < 1 or workers < 1:
        raise ValueError(f"num_items ({num_items}), items_per_shard ({items_per_shard}) "
                         f"and workers ({workers}) must be positive")
    os.makedirs(out_dir, exist_ok=True)
    num_shards = -(-num_items // items_per_shard)
    header = dict(format_version=FORMAT_VERSION, kind=kind, split=split,
                  config=_config_dict(config), num_items=num_items,
                  items_per_shard=items_per_shard, num_shards=num_shards)
    if os.path.isfile(os.path.join(out_dir, META_FILE)):
        old = read_meta(out_dir)
        mismatched = _differences(old, header)
        if mismatched:
            raise SettingsMismatch(f"--out {out_dir!r} holds a dataset made with other "
                                   f"settings ({'; '.join(mismatched)}); use another "
                                   f"directory or the same settings")
    ranges = [[k * items_per_shard, min((k + 1) * items_per_shard, num_items)]
              for k in range(num_shards)]
    paths = [os.path.join(out_dir, shard_name(k)) for k in range(num_shards)]
    for path in paths:
        if os.path.exists(path + ".tmp"):
            os.remove(path + ".tmp")  # left by an interrupted write
    finished = {k: _shard_entry(out_dir, k, ranges[k]) for k in range(num_shards)
                if os.path.isfile(paths[k])}
    todo = [k for k in range(num_shards) if k not in finished]

    def record(k):
        finished[k] = _shard_entry(out_dir, k, ranges[k])
        shards = [finished[j] for j in sorted(finished)]
        write_meta(out_dir, dict(header, shards=shards, complete=False,
                                 num_samples=sum(s["num_samples"] for s in shards)))

    bar = tqdm(total=num_items, desc=f"{kind} ({split})", disable=not progress, unit="item")
    bar.update(sum(stop - first for k, (first, stop) in enumerate(ranges) if k in finished))
    if workers == 1:
        for k in todo:
            _make_shard(paths[k], *ranges[k], make_item, bar, make_items)
            record(k)
    else:
        import concurrent.futures
        import multiprocessing

        context = multiprocessing.get_context("spawn")  # jax is not fork-safe
        # Workers run on the CPU: on a GPU machine the parent holds the accelerator, and a
        # worker that tried to open it too would die initialising its backend.
        with _worker_environment(JAX_PLATFORMS="cpu"), \
                concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            jobs = {pool.submit(_make_shard, paths[k], *ranges[k], make_item, None, make_items): k
                    for k in todo}
            for job in concurrent.futures.as_completed(jobs):
                job.result()
                k = jobs[job]
                bar.update(ranges[k][1] - ranges[k][0])
                record(k)
    bar.close()
    shards = [finished[k] for k in range(num_shards)]
    meta = dict(header, shards=shards, complete=True,
                num_samples=sum(s["num_samples"] for s in shards))
    if summarize is not None:
        meta["summary"] = summarize(load_dataset(out_dir, require_complete=False))
    write_meta(out_dir, meta)
    return meta


@contextlib.contextmanager
def _worker_environment(**values: str):
    """Sets environment variables for the processes started inside the block (spawned
    workers inherit them), and restores the parent's afterwards."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
