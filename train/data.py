"""Training datasets: on-disk format, resumable sharded generation, loading, entry point.

Usage:

    python -m train.data --kind demos --num-problems 7000 --objects 5 --out data/demos
    python -m train.data --kind collision --num-pairs 20000 --split test --out data/coll_test

On-disk format
--------------
A dataset is a directory holding `meta.json` and numbered shards `shard_00000.npz`,
`shard_00001.npz`, ... (plain `numpy.savez`, readable with `np.load`). Shard `k` holds
items (problems for demos, pairs for collision data) `k * items_per_shard` up to
`(k + 1) * items_per_shard - 1`; item `i` is generated from seed `seed + i` alone, so any
shard can be regenerated bit for bit. A shard is written to a temporary name and renamed
into place, so a shard file that exists is complete.

`meta.json`: `format_version`, `kind` ("demos" or "collision"), `split` ("train" or
"test"), `config` (every generation setting), `num_items`, `items_per_shard`,
`num_shards`, `shards` (per finished shard: `file`, `items` [first, stop), `num_samples`),
`num_samples` (total), `complete` (true once every shard is written), and `summary`
(statistics over the whole dataset, e.g. the expert's success rate).

Demonstration shards (`kind == "demos"`), one sample per expert move, S samples,
N = `max_objects` slots (object k of the problem in slot k: the aligned order; slots
n..N-1 are padding with zeros and mask False), P = `points_store`:
- `nodes f32[S,N,6]`: [observed centroid now, observed centroid at target] (m, world),
  centroids of the camera clouds (`envs.camera.observe`, all P_obs points);
- `mask bool[S,N]`; `selected int32[S]` the moved object; `delta f32[S,3]` its
  translation (m, settled position after minus before); `goal_reached bool[S]` whether
  the move put it within 5 mm of its goal; `problem_id int32[S]`; `step int32[S]`;
- `cur_points f16[S,N,P,3]`, `tgt_points f16[S,N,P,3]`: the camera clouds, a random
  subset of P points of each (world frame, m);
- `true_pos f32[S,N,3]`, `goal_pos f32[S,N,3]`: simulator bottom-centre positions
  before the move and at the goal (for analysis; NeRP itself never sees them);
- per problem (Q problems in the shard): `problem_index int32[Q]`, `problem_seed
  int64[Q]`, `problem_num_objects int32[Q]`, `problem_success bool[Q]`,
  `problem_num_steps int32[Q]` (expert moves), `problem_optimal_length int32[Q]`
  (n' + MFVS, `envs.plan_length`). Problems the expert failed keep their per-problem
  row but contribute no samples unless `keep_failed` was set.
Collision shards (`kind == "collision"`), M pairs: `points_a f32[M,P,3]`, `points_b
f32[M,P,3]` (world frame, m), `collides bool[M]`, `distance f32[M]` (exact signed
distance between the two convex meshes, m, negative when penetrating), plus
`problem_index int32[M]` (the pair's item index) and `pair_seed int64[M]`; see
`train.collision_data` for how pairs are drawn.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from typing import Callable

import numpy as np
from tqdm import tqdm

FORMAT_VERSION = 1
META_FILE = "meta.json"
# Arrays with one row per item (problem) rather than per sample.
ITEM_PREFIX = "problem_"


def shard_name(index: int) -> str:
    """File name of shard `index`."""
    return f"shard_{index:05d}.npz"


def _atomic_write_bytes(path: str, write_fn: Callable) -> None:
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        write_fn(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_shard(path: str, arrays: dict[str, np.ndarray]) -> None:
    """Writes one shard atomically (temporary file, then rename)."""
    if not arrays:
        raise ValueError("a shard needs at least one array")
    _atomic_write_bytes(path, lambda f: np.savez(f, **arrays))


def read_shard(path: str) -> dict[str, np.ndarray]:
    """Reads one shard into memory."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def write_meta(out_dir: str, meta: dict) -> None:
    """Writes `meta.json` atomically."""
    payload = json.dumps(meta, indent=2, sort_keys=True).encode()
    _atomic_write_bytes(os.path.join(out_dir, META_FILE), lambda f: f.write(payload))


def read_meta(out_dir: str) -> dict:
    """Reads `meta.json` of a dataset directory."""
    path = os.path.join(out_dir, META_FILE)
    if not os.path.isfile(path):
        raise ValueError(f"no dataset at {out_dir!r}: {META_FILE} is missing")
    with open(path) as f:
        return json.load(f)


def _config_dict(config) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(config)))


def stack_items(items: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenates per-item arrays along axis 0 (every item has the same keys)."""
    if not items:
        raise ValueError("no items to stack")
    return {k: np.concatenate([np.asarray(it[k]) for it in items]) for k in items[0]}


def generate_sharded(out_dir: str, *, kind: str, split: str, config, num_items: int,
                     items_per_shard: int, make_item: Callable[[int], dict],
                     summarize: Callable[[dict], dict] | None = None,
                     progress: bool = True) -> dict:
    """Generates a dataset of `num_items` items into `out_dir`, resuming if present.

    Args:
      make_item: item index -> dict of arrays (sample arrays with a leading sample axis,
        `problem_*` arrays with a leading axis of length 1); must depend only on the
        index and `config` so that a resumed run equals an uninterrupted one.
      summarize: all arrays concatenated -> JSON-able statistics for `meta["summary"]`.
    Returns:
      the final meta dict. Finished shards are skipped; a shard interrupted mid-way
      (only its temporary file exists) is regenerated from its first item.
    """
    if num_items < 1 or items_per_shard < 1:
        raise ValueError(f"num_items ({num_items}) and items_per_shard ({items_per_shard}) "
                         "must be positive")
    os.makedirs(out_dir, exist_ok=True)
    num_shards = -(-num_items // items_per_shard)
    header = dict(format_version=FORMAT_VERSION, kind=kind, split=split,
                  config=_config_dict(config), num_items=num_items,
                  items_per_shard=items_per_shard, num_shards=num_shards)
    if os.path.isfile(os.path.join(out_dir, META_FILE)):
        old = read_meta(out_dir)
        mismatched = [k for k in header if old.get(k) != header[k]]
        if mismatched:
            raise ValueError(f"{out_dir!r} holds a dataset made with different settings "
                             f"({', '.join(mismatched)}); use another directory")
    shards = []
    bar = tqdm(total=num_items, desc=f"{kind} ({split})", disable=not progress, unit="item")
    for k in range(num_shards):
        path = os.path.join(out_dir, shard_name(k))
        first, stop = k * items_per_shard, min((k + 1) * items_per_shard, num_items)
        if os.path.exists(path + ".tmp"):
            os.remove(path + ".tmp")  # left by an interrupted write
        if not os.path.isfile(path):
            items = []
            for i in range(first, stop):
                items.append(make_item(i))
                bar.update(1)
            write_shard(path, stack_items(items))
        else:
            bar.update(stop - first)
        with np.load(path) as z:
            sample_keys = [f for f in z.files if not f.startswith(ITEM_PREFIX)]
            num_samples = int(z[sample_keys[0]].shape[0]) if sample_keys else 0
        shards.append(dict(file=shard_name(k), items=[first, stop], num_samples=num_samples))
        write_meta(out_dir, dict(header, shards=shards, complete=False,
                                 num_samples=sum(s["num_samples"] for s in shards)))
    bar.close()
    meta = dict(header, shards=shards, complete=True,
                num_samples=sum(s["num_samples"] for s in shards))
    if summarize is not None:
        meta["summary"] = summarize(load_dataset(out_dir, require_complete=False))
    write_meta(out_dir, meta)
    return meta


def load_dataset(path: str, require_complete: bool = True) -> dict[str, np.ndarray]:
    """Loads every shard of a dataset directory, arrays concatenated along axis 0."""
    meta = read_meta(path)
    if require_complete and not meta.get("complete", False):
        raise ValueError(f"dataset at {path!r} is incomplete: rerun its generation to resume")
    if not meta["shards"]:
        raise ValueError(f"dataset at {path!r} has no finished shard")
    return stack_items([read_shard(os.path.join(path, s["file"])) for s in meta["shards"]])


def load_demos(path: str) -> dict[str, np.ndarray]:
    """Loads a demonstration dataset (see the module docstring for keys and shapes)."""
    if read_meta(path)["kind"] != "demos":
        raise ValueError(f"{path!r} is not a demonstration dataset")
    return load_dataset(path)


def load_collision(path: str) -> dict[str, np.ndarray]:
    """Loads a collision dataset: points_a, points_b f32[M,P,3], collides, distance."""
    if read_meta(path)["kind"] != "collision":
        raise ValueError(f"{path!r} is not a collision dataset")
    return load_dataset(path)
