"""The on-disk format of the training datasets: shards, meta.json, loading.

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
  `nerp_jax.types.cloud_centroids` of the camera clouds (`envs.world.camera.observe`, all
  P_obs points, as the planner computes them);
- `mask bool[S,N]`; `selected int32[S]` the moved object; `select_options bool[S,N]`
  every object the expert could equally have moved at that step (it draws uniformly
  among them, `envs.expert.solver.ExpertResult.options`; masked like `mask`); `delta f32[S,3]` its
  translation (m, settled position after minus before); `goal_reached bool[S]` whether
  the move put it within 5 mm of its goal; `problem_id int32[S]`; `step int32[S]` (the
  move's index in its problem's expert run; a move whose object the camera did not see
  now or at the target is dropped, so steps can have gaps);
- `cur_points f16[S,N,P,3]`, `tgt_points f16[S,N,P,3]`: the camera clouds, a random
  subset of P points of each (world frame, m);
- `true_pos f32[S,N,3]`, `goal_pos f32[S,N,3]`: simulator bottom-centre positions
  before the move and at the goal (for analysis; NeRP itself never sees them);
- per problem (Q problems in the shard): `problem_index int32[Q]`, `problem_seed
  int64[Q]`, `problem_num_objects int32[Q]`, `problem_success bool[Q]`,
  `problem_num_steps int32[Q]` (expert moves), `problem_optimal_length int32[Q]`
  (n' + MFVS, `envs.expert.plan_length`). Problems the expert failed keep their per-problem
  row but contribute no samples unless `keep_failed` was set.
Size: about 4 KB per demonstration sample at N = 5, P = 64 (a 5-object problem gives
about 6.5 samples, so 7000 problems take about 180 MB); collision pairs take 6 KB each
at P = 256 (float32).
Collision shards (`kind == "collision"`), M pairs: `points_a f32[M,P,3]`, `points_b
f32[M,P,3]` (world frame, m), `collides bool[M]`, `distance f32[M]` (exact signed
distance between the two convex meshes, m, negative when penetrating), plus
`problem_index int32[M]` (the pair's item index) and `pair_seed int64[M]`; see
`train.data.collision` for how pairs are drawn.
"""

from __future__ import annotations

import json
import os
from typing import Callable

import numpy as np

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


def stack_items(items: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenates per-item arrays along axis 0 (every item has the same keys)."""
    if not items:
        raise ValueError("no items to stack")
    return {k: np.concatenate([np.asarray(it[k]) for it in items]) for k in items[0]}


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
