"""Evaluation runs: planners x object counts x seeds -> episodes JSON, tables, plan strips.

`evaluate(EvalConfig(...))` writes into `out_dir`:
  episodes.jsonl   one JSON object per finished episode (appended as they finish, so an
                   interrupted run keeps what it did; a rerun skips finished settings);
  summary.json     the metrics of every (planner, object count) setting;
  tables.txt       the printed tables (paper Tables I-III layout);
  strip_*.png      top-down plan strips of chosen episodes (current, target, each step).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Annotated, Sequence

import jax
import numpy as np
from tqdm import tqdm

from envs import cli
from nerp_jax.compile_cache import enable_compilation_cache
from envs.world.families import SPLITS
from envs.world.problems import Problem
from envs.world import suites
from eval.loop import closed_loop, metrics, planners, records
from eval.loop.records import load_traces  # noqa: F401  (eval.loop.evaluate.load_traces, as before)
from eval.loop.episode import Trace
from eval.loop.loop_config import ClosedLoopConfig
from nerp_jax.horizon import horizon_steps
from nerp_jax.config import PRESETS, PlanConfig, Rules




# Descriptor distance below which the lookalike suite's copies are interchangeable in the
# matching (nerp_jax.alignment; docs/suites.md says how it was chosen).
LOOKALIKE_TOLERANCE = 0.1


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """One evaluation run."""

    object_counts: Annotated[tuple[int, ...], cli.flag("--objects")] = (8,)  # objects per problem (in the suite's range; paper: 2..12); several = Table II sweep
    suite: str = "paper"  # problem suite (envs.world.suites.SUITES: paper, small, dense, crowd, lookalike)
    planners: cli.Names = ("nerp", "expert", "heuristic", "random")  # who is evaluated (eval.loop.planners.PLANNERS)
    problems: int = 500  # problems per seed and setting (paper: 500)
    seeds: tuple[int, ...] = (0, 1, 2)  # evaluation seeds; each fixes its problem set
    first_problem: int = 0  # run problems first_problem.. of each seed's set (their episodes equal those of one whole run)
    split: str = "test"  # object split of the problems: "test" (unseen) or "train" (tuning)
    checkpoint: str | None = None  # exported model directory (None: the shipped model)
    plan: str = "cpu"  # PlanConfig preset: "cpu", "gpu" (10 x 64, trimmed u_xi), "dense" (10 x 64, dense u_xi) or "paper" (Algorithm 1's rules)
    n_rollouts: int | None = None  # override the preset's rollouts per plan call
    num_candidates: int | None = None  # override the preset's B (delta candidates)
    pair_budget: int | None = None  # override the preset's u_xi pairs per rollout step
    lookalike_tolerance: float | None = None  # matching: objects this alike are interchangeable (None: 0.1 on the lookalike suite, else 0)
    retry_pair_factor: Annotated[int, cli.flag("--retry-pairs")] = 8  # a plan with no collision-free first move is redone with this many times the pair budget (0: off)
    retry_rollout_factor: Annotated[int, cli.flag("--retry-rollouts")] = 4  # a plan with no collision-free first move is redone with this many times the rollouts too, every step selecting among all objects (0: off)
    goal_tolerance: float = Rules.goal_tolerance  # m, observed-centroid distance at which planners stop moving an object
    goal_snap_radius: Annotated[float, cli.flag("--goal-snap")] = Rules.goal_snap_radius  # m, NeRP placements this close to the target snap onto it (0: paper)
    out_dir: Annotated[str | None, cli.flag("--out")] = None  # where episodes, summary, tables and strips go (None: results/eval, with _panda for the Panda executor and _train for the train split)
    strips: int = 2  # plan strips drawn per planner (first episodes of seed 0)
    chunk: int = 64  # problems run in lockstep and appended to episodes.jsonl together
    loop: ClosedLoopConfig = ClosedLoopConfig()  # closed-loop protocol
    progress: bool = True  # show a progress bar
    compile_cache: str | None = None  # directory of JAX's persistent compilation cache (None: nerp_jax's default, see nerp_jax.compile_cache)

    def __post_init__(self):
        planners.check_planners(self.planners)
        lo, hi = suites.get_suite(self.suite).object_range
        bad = [n for n in self.object_counts if not lo <= n <= hi]
        if bad:
            raise ValueError(f"object counts must be in {lo}..{hi} (suite {self.suite!r}), "
                             f"got {bad}")
        if self.chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {self.chunk}")
        if self.problems < 1 or not self.seeds:
            raise ValueError("need at least one problem and one seed")
        if min(self.seeds) < 0:
            raise ValueError(f"--seeds must be >= 0, got {min(self.seeds)}")
        if self.first_problem < 0:
            raise ValueError(f"first_problem must be >= 0, got {self.first_problem}")
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        planners.check_retry_pair_factor(self.retry_pair_factor)
        planners.check_retry_pair_factor(self.retry_rollout_factor, "retry_rollout_factor")
        if self.plan not in PRESETS:
            raise ValueError(f"--plan must be one of {', '.join(PRESETS)}, got {self.plan!r}")

    def output_dir(self) -> str:
        """`out_dir`, or where an evaluation of these settings goes by default."""
        if self.out_dir is not None:
            return self.out_dir
        return ("results/eval" + ("" if self.suite == "paper" else f"_{self.suite}")
                + ("_panda" if self.loop.executor == "panda" else "")
                + ("_train" if self.split == "train" else ""))


def _load_params(config: EvalConfig):
    from nerp_jax.checkpoint import load_model

    return load_model(config.checkpoint)


def plan_config(config: EvalConfig, model_config, num_objects: int) -> PlanConfig:
    """The PlanConfig that `config`'s planners start from for problems of up to
    `num_objects` objects: its preset with its overrides, horizon and goal settings."""
    make = getattr(PlanConfig, config.plan)  # a preset of nerp_jax.config.PRESETS
    overrides = {path: getattr(config, k) for k, path in (
        ("n_rollouts", "sizes.n_rollouts"), ("num_candidates", "sizes.num_candidates"),
        ("pair_budget", "collision.pair_budget")) if getattr(config, k) is not None}
    lookalike = config.lookalike_tolerance
    if lookalike is None:
        lookalike = LOOKALIKE_TOLERANCE if config.suite == "lookalike" else 0.0
    return make(model=model_config).with_settings({
        "sizes.max_objects": max(12, num_objects), "sizes.horizon_mode": config.loop.horizon_mode,
        "rules.goal_tolerance": config.goal_tolerance,
        "rules.goal_snap_radius": config.goal_snap_radius,
        "rules.lookalike_tolerance": lookalike,
        # a grasp the Panda refuses costs a failed execution: ask only for those it fits
        "rules.hand_fallback": config.loop.executor != "panda", **overrides})


def run_closed_loop(problem_list: Sequence[Problem], planner: str = "nerp",
                    config: EvalConfig = EvalConfig(), seed: int = 0,
                    key: jax.Array | None = None, *, first_problem: int = 0, model=None,
                    progress=None, physics: str | None = None
                    ) -> tuple[list[metrics.Episode], list[Trace]]:
    """Runs `planner` in the closed loop on problems you made (e.g. with
    `envs.world.problems.generate_problem(seed, n, shapes=[envs.world.mesh_shapes.load_mesh_shape(path),
    ...])`), with the settings `python -m eval.rollout` runs with (`config`: its plan
    preset and overrides, goal tolerance and snap radius, the wider retry of a stuck plan
    call, `config.loop`).

    Args:
      problem_list: the problems (any object counts; observations pad to the largest).
      planner: a name of `eval.loop.planners.PLANNERS` ("nerp", its ablations, "expert",
        "heuristic", "random").
      config: the evaluation settings; its problem set fields (object_counts, seeds, ...)
        are not used, but `config.suite`'s edge margin shapes the planners' workspace
        (each problem's table top less that margin, `closed_loop.usable_workspace`).
      seed: recorded in the episodes; seeds the observations' depth noise.
      key: the planners' key (None: jax.random.key(seed)). Problem i (id first_problem + i,
        n objects) plans its t-th call with fold_in(fold_in(fold_in(key, n), id), t), so
        its episode does not depend on `config.loop.plan_batch` or the other problems;
        eval.rollout's problem i of seed s is run_closed_loop on
        envs.world.suites.make_problems(suite, s, ...) with seed s and first_problem its
        offset.
      first_problem: the id of the first problem.
      model: (params, ModelConfig) as nerp_jax.checkpoint.load_model returns them (None:
        load `config.checkpoint`; the expert needs none).
      progress: a tqdm bar in plan steps: it moves at every plan call, and a finished
        episode adds what its step budget (2K or K+1) had left (None: none).
      physics: the resolved physics, "mjx" or "c" (None: `config.loop.physics` resolved
        here; `evaluate` resolves it once for all its calls).

    Returns:
      (episodes, traces), one of each per problem, in order: eval.loop.metrics.Episode
      (success, steps, errors in m, failure cause) and eval.loop.episode.Trace.
    """
    if not problem_list:
        return [], []
    planners.check_planners([planner])
    physics = physics or config.loop.resolved_physics()
    labels = dict(planner=planner, seed=seed, first_problem=first_problem, progress=progress,
                  backend=physics)
    if planners.PLANNERS[planner].kind == "expert":
        return closed_loop.run_expert(problem_list, config.loop, **labels)
    params, model_config = _load_params(config) if model is None else model
    max_objects = max(p.num_objects for p in problem_list)
    fn = planners.make_batch_planner(planner, params,
                                     plan_config(config, model_config, max_objects),
                                     config.retry_pair_factor, config.retry_rollout_factor)
    return closed_loop.run_learned(
        fn, problem_list, config.loop, key=jax.random.key(seed) if key is None else key,
        max_objects=max_objects, edge_margin=suites.get_suite(config.suite).config.edge_margin,
        **labels)


def _append_lines(path: Path, records: list[dict]) -> None:
    """Appends records to a JSON-lines file, one line each, synced to disk; a last line
    cut short by an interruption is dropped first (its episode is not in the groups)."""
    if path.exists() and path.stat().st_size:
        with open(path, "rb+") as f:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":  # only then read the file to find the last whole line
                f.seek(0)
                f.truncate(f.read().rfind(b"\n") + 1)
    with open(path, "a") as f:
        for record in records:
            f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def trace_record(episode: metrics.Episode, trace: Trace, problem: Problem) -> dict:
    """One line of traces.jsonl: the episode's key, the object moved at each executed
    step, one event per plan call, the true positions (m, rounded to 0.1 mm) at the
    start and after each executed step, and the problem's goals and look-alike groups
    (what `eval.loop.moves` classifies the moves against)."""
    return {"planner": episode.planner, "seed": episode.seed,
            "problem_id": episode.problem_id, "num_objects": episode.num_objects,
            "split": episode.split, "moved": [int(m) for m in trace.moved],
            "events": list(trace.events),
            "positions": np.round(np.asarray(trace.positions), 4).tolist(),
            "goals": np.round(np.asarray(problem.goal_pos), 4).tolist(),
            "groups": np.asarray(problem.groups).astype(int).tolist()}


def _done_settings(path: Path) -> dict:
    """Episodes already in episodes.jsonl, grouped by (planner, objects, seed) in problem
    order; a problem recorded twice (a chunk rerun after an interruption) counts once."""
    groups: dict = {}
    seen: set = set()
    for record in records.json_lines(path) if path.exists() else ():
        try:
            e = metrics.Episode(**record)
        except TypeError:
            continue  # a record that is not an episode (missing or unknown fields)
        if (e.planner, e.num_objects, e.seed, e.problem_id) in seen:
            continue
        seen.add((e.planner, e.num_objects, e.seed, e.problem_id))
        groups.setdefault((e.planner, e.num_objects, e.seed), []).append(e)
    for episodes in groups.values():
        episodes.sort(key=lambda e: e.problem_id)
    return groups


def _draw_strip(path, problem, trace: Trace, title: str):
    from envs.world import render

    panels = [dict(problem=problem, positions=problem.start_pos, title="current"),
              dict(problem=problem, positions=problem.goal_pos, title="target")]
    for t, obj in enumerate(trace.moved):
        before, after = trace.positions[t], trace.positions[t + 1]
        panels.append(dict(problem=problem, positions=after, highlight=obj,
                           moves=np.array([[before[obj, :2], after[obj, :2]]]),
                           outline_positions=problem.goal_pos, title=f"step {t + 1}"))
    render.save_strip(path, panels, ncols=min(len(panels), 6), suptitle=title)


def evaluate(config: EvalConfig) -> dict:
    """Runs every (planner, object count, seed) setting; returns the summary dict."""
    out = Path(config.output_dir())
    out.mkdir(parents=True, exist_ok=True)
    if config.compile_cache is not None:
        enable_compilation_cache(config.compile_cache)
    device = _device_name()  # recorded with every episode planned here
    episodes_path = out / "episodes.jsonl"
    first_problem, end = config.first_problem, config.first_problem + config.problems
    done_settings = _done_settings(episodes_path)
    other = {e.split for v in done_settings.values() for e in v} - {config.split}
    if other:
        raise ValueError(f"{episodes_path} holds episodes of the {sorted(other)} split, this "
                         f"run is of the {config.split!r} split: give it another out_dir")
    groups = {k: [e for e in v if first_problem <= e.problem_id < end]
              for k, v in done_settings.items()}
    physics = config.loop.resolved_physics()  # the one physics of every settle and the Panda
    needs_model = any(planners.PLANNERS[p].kind != "expert" for p in config.planners)
    params, model_config = _load_params(config) if needs_model else (None, None)
    # The bar counts plan steps: an episode of n objects is worth its step budget (2n or
    # n+1); each plan call moves it, and a finished episode adds what its budget had left.
    budget = {n: horizon_steps(config.loop.horizon_mode, n) for n in config.object_counts}
    total = len(config.planners) * len(config.seeds) * config.problems * sum(budget.values())
    bar = tqdm(total=total, desc="plan steps", disable=not config.progress)
    for n in config.object_counts:
        for name in config.planners:
            for seed in config.seeds:
                done = groups.setdefault((name, n, seed), [])
                bar.update(min(len(done), config.problems) * budget[n])
                for first in range(first_problem + len(done), end, config.chunk):
                    count = min(config.chunk, end - first)
                    problem_list = suites.make_problems(config.suite, seed, count, n, first,
                                                        config.split)
                    episodes, traces = run_closed_loop(
                        problem_list, name, config, seed, first_problem=first,
                        model=(params, model_config), progress=bar, physics=physics)
                    episodes = [dataclasses.replace(e, device=device) for e in episodes]
                    # Traces first: a kill between the two writes reruns the chunk, and
                    # the reader of traces.jsonl keeps the last line of each episode.
                    _append_lines(out / "traces.jsonl", [trace_record(e, t, p) for e, t, p in
                                                         zip(episodes, traces, problem_list)])
                    _append_lines(episodes_path, [dataclasses.asdict(e) for e in episodes])
                    done.extend(episodes)
                    if seed == config.seeds[0] and first == first_problem:
                        for i in range(min(config.strips, len(traces))):
                            _draw_strip(out / f"strip_{name}_{n}obj_{i}.png", problem_list[i],
                                        traces[i], f"{planners.PLANNERS[name].paper_name}, "
                                        f"{n} objects, problem {first + i} of seed {seed}")
    bar.close()
    summary = {}
    for n in config.object_counts:
        for name in config.planners:
            eps = [e for s in config.seeds for e in groups.get((name, n, s), [])]
            summary[f"{name}/{n}"] = {**metrics.summarize(eps),
                                      "devices": sorted({e.device for e in eps} - {""})}
    # devices: where the episodes were planned (shards may have run elsewhere);
    # summary_device: where this summary was written.
    from eval.loop import moves  # here, so that `python -m eval.loop.moves` finds it unimported

    wanted = lambda key: key[2] in config.seeds and first_problem <= key[3] < end  # noqa: E731
    classes = moves.classify_dir(out, select=wanted)
    for key in summary:
        summary[key]["moves"] = classes.get(key, moves.count_classes([]))
    report = {"config": dataclasses.asdict(config), "summary": summary,
              "suite_version": suites.get_suite(config.suite).version,
              "summary_device": device}
    (out / "summary.json").write_text(json.dumps(_jsonable(report), indent=2))
    text = tables(summary, config) + "\n\n" + moves.format_moves(
        {key: summary[key]["moves"] for key in summary}, "Executed moves by class")
    (out / "tables.txt").write_text(text + "\n")
    return {"summary": summary, "tables": text}


def _device_name() -> str:
    """The default JAX device, as "platform: kind" (e.g. "gpu: NVIDIA H100 80GB HBM3")."""
    device = jax.devices()[0]
    return f"{device.platform}: {device.device_kind}"


def _jsonable(value):
    """`value` as plain JSON: NaN (no successful episode to average) becomes null."""
    def clean(v):
        if isinstance(v, float) and v != v:
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return clean(json.loads(json.dumps(value, default=str)))


def tables(summary: dict, config: EvalConfig) -> str:
    """Paper-shaped tables: planners per object count (Table I), NeRP per object count
    (Table II) when several counts were run, ablations (Table III) when any were run."""
    parts = []
    for n in config.object_counts:
        rows = {planners.PLANNERS[p].paper_name: summary[f"{p}/{n}"] for p in config.planners
                if p not in planners.ABLATIONS or p == "nerp"}
        if rows:
            parts.append(metrics.format_table(rows, f"Planners, {n} objects"))
            parts.append(metrics.format_failures(rows, f"Failures by cause, {n} objects"))
    if len(config.object_counts) > 1 and "nerp" in config.planners:
        rows = {f"{n} objects": summary[f"nerp/{n}"] for n in config.object_counts}
        parts.append(metrics.format_table(rows, "NeRP by number of objects"))
    ablations = [p for p in config.planners if p in planners.ABLATIONS]
    if len(ablations) > 1:
        for n in config.object_counts:
            rows = {planners.PLANNERS[p].paper_name: summary[f"{p}/{n}"] for p in ablations}
            parts.append(metrics.format_table(rows, f"Ablations, {n} objects"))
    return "\n\n".join(parts)
