"""Training datasets: on-disk format, resumable sharded generation, loading, entry point.

Usage (`python -m train.data demos --help` lists every flag of a subcommand; the jobs
are `train.data.jobs`):

    python -m train.data demos --num-problems 7000 --objects 5 --out data/demos_train
    python -m train.data demos --split test --num-problems 500 --out data/demos_test
    python -m train.data collision --num-pairs 200000 --out data/collision_train
    python -m train.data collision --split test --num-pairs 10000 --out data/collision_test
    python -m train.data problem_pairs --split test --num-problems 400 --objects 8 \
        --min-objects 4 --out data/problem_pairs_test

Generation is seeded (item i from seed + i), shows a tqdm progress bar, and resumes: run
the same command again after an interruption and it skips finished shards and redoes
the partial one, giving exactly the files of an uninterrupted run. `--workers K`
generates K shards in parallel processes. Demonstrations: each problem is drawn by
`envs.world.problems.generate_problem`, solved by the model-based expert (`envs.expert.solver`,
a shard's problems in lockstep: each round, every problem's candidate placements are
verified in one `envs.physics.settle.settle_scenes` call; `--physics c` is C MuJoCo for
CPUs, `--physics mjx` the jitted, vmapped MJX settle for accelerators, `auto` (the
default) MJX on a GPU or TPU and C otherwise), and
observed by the overhead camera before every move and at the goal (`observer` "c" is
`envs.world.camera.observe_c`, C MuJoCo ray casts with no jit per scene; "mjx" is
`envs.world.camera.observe`, compiled once per scene).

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

import dataclasses
import functools
import json
import os
import re
from typing import Annotated, Callable

import jax
import numpy as np
from tqdm import tqdm

from envs.world import camera, problems, scene as scene_lib, suites
from envs import cli
from envs.expert import solver as expert, plan_length
from envs.world.camera import CameraConfig
from envs.expert.solver import ExpertConfig
from envs.world.problems import ProblemConfig
from envs.physics.backend import check_physics, resolve_physics
from envs.physics.settle import SettleConfig
from nerp_jax.types import cloud_centroids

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
        mismatched = [k for k in header if old.get(k) != header[k]]
        if mismatched:
            raise ValueError(f"{out_dir!r} holds a dataset made with different settings "
                             f"({', '.join(mismatched)}); use another directory")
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
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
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


# ------------------------------------------------------------------ demonstrations
@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """How a demonstration dataset is generated."""

    seed: int = 0  # problem i is generate_problem(seed + i, ...) (another suite: its generate(seed + i, ...))
    split: str = "train"  # "train" or "test" objects and seed stream
    suite: str = "paper"  # problem suite (envs.world.suites.SUITES); `problem` applies to paper only
    num_objects: Annotated[int, cli.flag("--objects")] = 5  # objects per problem, or the most of them with min_objects (paper: 5)
    min_objects: int = 0  # fewest objects per problem (0: num_objects): counts cycle from it
    max_objects: int = 0  # padded slots N of the stored arrays (0: num_objects)
    points_store: int = 64  # points kept per object cloud on disk (of the camera's P)
    keep_failed: bool = False  # also store the moves of problems the expert failed
    mix: str = ""  # weighted suite mixture "SUITE:LOW-HIGH:WEIGHT,..." or "suites" (MIXTURES); overrides suite and the object counts
    physics: str = "auto"  # settle physics: "auto" (MJX on a GPU/TPU, else C; resolved by generate_demos), "c" (C MuJoCo) or "mjx" (batched)
    observer: str = "c"  # camera: "c" (camera.observe_c, no per-scene jit) or "mjx" (observe)
    expert: ExpertConfig = dataclasses.field(default_factory=ExpertConfig)  # the expert
    settle: SettleConfig = dataclasses.field(default_factory=SettleConfig)  # physics settle
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)  # camera model
    problem: ProblemConfig = dataclasses.field(default_factory=ProblemConfig)  # problems

    def __post_init__(self):
        if self.split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {self.split!r}")
        if not self.mix and (self.num_objects < 2 or (self.max_objects and
                                                      self.max_objects < self.num_objects)):
            raise ValueError(f"need num_objects >= 2 and max_objects (0 or >= num_objects), "
                             f"got {self.num_objects}, {self.max_objects}")
        if not self.mix and self.min_objects and not 2 <= self.min_objects <= self.num_objects:
            raise ValueError(f"need 2 <= min_objects <= num_objects (or min_objects 0), "
                             f"got {self.min_objects}, {self.num_objects}")
        if self.points_store < 1:
            raise ValueError(f"points_store must be positive, got {self.points_store}")
        if self.mix:
            if self.suite != "paper":
                raise ValueError(f"mix {self.mix!r} draws the suites itself; leave suite at "
                                 f"'paper', got {self.suite!r}")
            most = max(entry.high for entry in self.mixture)
            if self.max_objects and self.max_objects < most:
                raise ValueError(f"max_objects {self.max_objects} is smaller than the "
                                 f"mixture's {most} objects")
        else:
            suite = suites.get_suite(self.suite)
            for n in {self.num_objects, self.min_objects or self.num_objects}:
                suite.check_objects(n)
        check_physics(self.physics, "physics (--physics)")
        if self.observer not in ("c", "mjx"):
            raise ValueError(f"observer must be 'c' or 'mjx', got {self.observer!r}")

    @property
    def mixture(self) -> tuple["MixEntry", ...]:
        """The parsed `mix` (empty without one)."""
        return parse_mix(self.mix) if self.mix else ()

    @property
    def slots(self) -> int:
        """N, padded object slots of the stored arrays."""
        if self.mix:
            return self.max_objects or max(entry.high for entry in self.mixture)
        return self.max_objects or self.num_objects

    def suite_of(self, index: int) -> str:
        """The suite of problem `index`: `suite`, or drawn from the mixture."""
        return draw_from_mix(self.mixture, self.seed, index)[0] if self.mix else self.suite

    def objects_of(self, index: int) -> int:
        """Objects in problem `index`: num_objects, min..num_objects in turn, or drawn
        from the mixture."""
        if self.mix:
            return draw_from_mix(self.mixture, self.seed, index)[1]
        return objects_in_problem(index, self.min_objects or self.num_objects,
                                  self.num_objects)


@dataclasses.dataclass(frozen=True)
class MixEntry:
    """One suite of a demonstration mixture: problems of `low..high` objects (uniform),
    drawn with probability proportional to `weight`."""

    suite: str  # a name of envs.world.suites.SUITES
    low: int  # fewest objects
    high: int  # most objects
    weight: float  # relative share of problems (> 0)


# Named mixtures for `DemoConfig.mix`. "suites": every suite of envs.world.suites with
# procedural shapes (the real objects are held out to test generalisation), the packed
# and small tables weighted up because they separate planners. Crowds stop at 12
# objects, the networks' default padding (ModelConfig.max_objects): f_Theta's triples grow
# as N^3, so 16 slots would make every training sample cost about 2.5x the 12-slot one.
MIXTURES = {
    "suites": "paper:4-8:3,small:2-3:2,dense:5-10:3,crowd:10-12:1,lookalike:4-8:1",
}

_MIX_ENTRY = re.compile(r"^([a-z_]+):(\d+)(?:-(\d+))?:([^:,]+)$")


def parse_mix(text: str) -> tuple[MixEntry, ...]:
    """Parses "SUITE:LOW-HIGH:WEIGHT,..." (or "SUITE:N:WEIGHT", or a name of MIXTURES).

    Raises ValueError naming the entry for an unknown suite, an object count outside the
    suite's range, a malformed entry or weights that are negative, not finite or do not
    sum to a positive number.
    """
    spec = MIXTURES.get(text, text)
    entries = []
    for part in (p.strip() for p in spec.split(",")):
        match = _MIX_ENTRY.match(part)
        if not match:
            raise ValueError(f"mix entry {part!r} is not SUITE:LOW-HIGH:WEIGHT (named "
                             f"mixtures: {', '.join(MIXTURES)})")
        name, low, high, weight = match.groups()
        low, high = int(low), int(high or low)
        try:
            suite = suites.get_suite(name)
            for n in (low, high):
                suite.check_objects(n)
        except ValueError as err:
            raise ValueError(f"mix entry {part!r}: {err}") from None
        if low > high:
            raise ValueError(f"mix entry {part!r}: {low} objects is more than {high}")
        try:
            weight = float(weight)
        except ValueError:
            weight = float("nan")
        if not np.isfinite(weight) or weight < 0:
            raise ValueError(f"mix entry {part!r}: weight must be finite and >= 0")
        entries.append(MixEntry(name, low, high, weight))
    if sum(e.weight for e in entries) <= 0:
        raise ValueError(f"mix {text!r}: the weights must sum to a positive number")
    return tuple(entries)


def draw_from_mix(mixture: tuple[MixEntry, ...], seed: int, index: int) -> tuple[str, int]:
    """(suite, objects) of problem `index`, drawn from the mixture with a generator
    seeded by (seed, index) alone, so any problem (and shard) can be redrawn."""
    rng = np.random.default_rng([seed, index, 0x313])
    weights = np.array([e.weight for e in mixture])
    entry = mixture[int(rng.choice(len(mixture), p=weights / weights.sum()))]
    return entry.suite, int(rng.integers(entry.low, entry.high + 1))


def objects_in_problem(index: int, low: int, high: int) -> int:
    """Objects in problem `index` of a dataset of low..high objects in turn."""
    return low + index % (high - low + 1)


def _observe(scene, positions, key, rng, config: DemoConfig):
    """Camera clouds f32[T,N,P,3] and masks bool[T,N] of T object arrangements."""
    if config.observer == "c":
        out = [camera.observe_c(scene, state, rng, config.camera, config.slots)
               for state in positions]
    else:
        out = [camera.observe(scene, scene_lib.object_qpos(scene, state),
                              jax.random.fold_in(key, t), config.camera, config.slots)
               for t, state in enumerate(positions)]
    return (np.stack([np.asarray(o.points, np.float32) for o in out]),
            np.stack([np.asarray(o.mask, bool) for o in out]))


def _demo_scene(config: DemoConfig, index: int):
    """Problem `index` of the dataset (of `config.suite`) and its scene."""
    seed, suite = config.seed + index, config.suite_of(index)
    if suite == "paper":
        problem = problems.generate_problem(seed, config.objects_of(index), config.split,
                                            config.problem)
    else:
        problem = suites.get_suite(suite).generate(seed, config.objects_of(index),
                                                   config.split)
    return problem, scene_lib.build_scene(problem)


def _settle_config(config: DemoConfig) -> SettleConfig:
    return dataclasses.replace(config.settle, backend=config.physics)


def make_demo_item(config: DemoConfig, index: int) -> dict[str, np.ndarray]:
    """Solves problem `index` with the expert (alone) and turns every move into a sample."""
    problem, scene = _demo_scene(config, index)
    verify = expert.settle_verifier(scene, _settle_config(config))
    return demo_arrays(config, index, problem, scene, expert.solve(problem, verify,
                                                                   config.expert))


def make_demo_items(config: DemoConfig, first: int, stop: int, bar=None
                    ) -> list[dict[str, np.ndarray]]:
    """Items first..stop-1: the expert solves their problems in lockstep (one batched
    settle call per round, `envs.expert.solver.solve_batch`), equal to `make_demo_item`
    per index. `bar` (e.g. tqdm) is told of each problem solved."""
    built = [_demo_scene(config, i) for i in range(first, stop)]
    scenes = [scene for _, scene in built]
    results = expert.solve_batch([p for p, _ in built],
                                 expert.settle_batch_verifier(scenes, _settle_config(config)),
                                 config.expert, progress=bar)
    return [demo_arrays(config, i, p, scene, r)
            for i, (p, scene), r in zip(range(first, stop), built, results)]


def demo_arrays(config: DemoConfig, index: int, problem, scene, result
                ) -> dict[str, np.ndarray]:
    """The samples of item `index` from the expert's `result` on its problem (observed
    by the camera before every move and at the goal)."""
    seed = config.seed + index
    n, slots, steps = problem.num_objects, config.slots, result.num_steps
    keep = result.success or config.keep_failed
    num = steps if keep else 0
    key = jax.random.fold_in(jax.random.key(config.seed), index)
    rng = np.random.default_rng([seed, 0xDA7A])
    states = np.concatenate([problem.goal_pos[None], result.positions[:num]])
    clouds, masks = _observe(scene, states, key, rng, config)
    tgt_points, mask, cur_points, mask_now = clouds[0], masks[0], clouds[1:], masks[1:]
    centroid = lambda pts, m: np.asarray(cloud_centroids(pts, m))  # noqa: E731
    nodes = np.concatenate([centroid(cur_points, mask_now),
                            np.broadcast_to(centroid(tgt_points, mask), (num, slots, 3))], -1)
    if config.points_store > tgt_points.shape[-2]:
        raise ValueError(f"points_store {config.points_store} exceeds the camera's "
                         f"{tgt_points.shape[-2]} points per object")
    subset = np.sort(rng.choice(tgt_points.shape[-2], config.points_store, replace=False))
    pad = lambda a: np.pad(a, [(0, 0), (0, slots - n), (0, 0)])  # noqa: E731
    both = mask_now & mask[None]
    rows = np.flatnonzero(both[np.arange(num), result.moved[:num]])  # moved object seen
    samples = {
        "nodes": np.where(both[..., None], nodes, 0.0).astype(np.float32),
        "mask": both,
        "selected": result.moved[:num].astype(np.int32),
        "select_options": np.pad(result.options[:num], [(0, 0), (0, slots - n)]) & both,
        "delta": result.deltas[:num].astype(np.float32),
        "goal_reached": result.goal_reached[:num],
        "problem_id": np.full(num, index, np.int32),
        "step": np.arange(num, dtype=np.int32),
        "cur_points": cur_points[:, :, subset].astype(np.float16),
        "tgt_points": np.broadcast_to(tgt_points[:, subset], (num,) + tgt_points[:, subset]
                                      .shape).astype(np.float16),
        "true_pos": pad(result.positions[:num]).astype(np.float32),
        "goal_pos": np.broadcast_to(pad(problem.goal_pos[None])[0], (num, slots, 3))
        .astype(np.float32),
    }
    return {k: v[rows] for k, v in samples.items()} | {
        "problem_index": np.array([index], np.int32),
        "problem_seed": np.array([seed], np.int64),
        "problem_num_objects": np.array([n], np.int32),
        "problem_success": np.array([result.success]),
        "problem_num_steps": np.array([steps], np.int32),
        "problem_optimal_length": np.array([plan_length.optimal_plan_length(problem)], np.int32),
        "problem_suite": np.array([SUITE_IDS[config.suite_of(index)]], np.int32),
    }


# `problem_suite` of a shard: the index of the problem's suite in envs.world.suites.SUITES.
SUITE_IDS = {name: k for k, name in enumerate(suites.SUITES)}


def summarize_demos(arrays: dict[str, np.ndarray]) -> dict:
    """Expert statistics of a demonstration dataset (for meta.json)."""
    ok = arrays["problem_success"]
    steps, optimal = arrays["problem_num_steps"], arrays["problem_optimal_length"]
    per_suite = {}
    if "problem_suite" in arrays:
        for name, k in SUITE_IDS.items():
            rows = arrays["problem_suite"] == k
            if rows.any():
                per_suite[name] = {"num_problems": int(rows.sum()),
                                   "expert_success_rate": float(np.mean(ok[rows])),
                                   "unsolved": int((~ok[rows]).sum())}
    return {"num_problems": int(len(ok)), "expert_success_rate": float(np.mean(ok)),
            "unsolved_problems": int((~ok).sum()),  # their moves are stored only with keep_failed
            "per_suite": per_suite,
            "expert_mean_steps": float(np.mean(steps[ok])) if ok.any() else None,
            "expert_std_steps": float(np.std(steps[ok])) if ok.any() else None,
            "mean_optimal_length": float(np.mean(optimal)),
            "goal_reached_rate": float(np.mean(arrays["goal_reached"]))
            if len(arrays["goal_reached"]) else None}


def generate_demos(out_dir: str, config: DemoConfig, num_problems: int,
                   problems_per_shard: int = 100, progress: bool = True,
                   workers: int = 1) -> dict:
    """Generates (or resumes) a demonstration dataset of `num_problems`; returns meta.

    Each shard's problems are solved by the expert in lockstep (`make_demo_items`); the
    progress bar counts problems. `config.physics` "auto" is resolved here, once, to
    "mjx" or "c" (the value meta.json records)."""
    config = dataclasses.replace(config, physics=resolve_physics(config.physics))
    return generate_sharded(out_dir, kind="demos", split=config.split, config=config,
                            num_items=num_problems, items_per_shard=problems_per_shard,
                            make_item=functools.partial(make_demo_item, config),
                            make_items=functools.partial(make_demo_items, config),
                            summarize=summarize_demos, progress=progress, workers=workers)
