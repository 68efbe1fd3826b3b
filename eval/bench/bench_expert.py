"""The model-based expert against the n' + MFVS lower bound, per problem set.

    python -m eval.bench.bench_expert [--sets paper:5 paper:8 small:3 dense:8 crowd:12]
        [--problems 20] [--seeds 0] [--verifier footprint|c|mjx] [--experts lookahead greedy]
        [--out F]

A set is `SUITE:N` (the evaluation problems of suite SUITE of `envs.world.suites`, N
objects, test split) or `table:N:DEPTHxWIDTH` (the paper's generator on a fixed
DEPTH x WIDTH m table, seeds that do not fit skipped). Each
expert (`ExpertConfig.buffer_choice`) solves the set in lockstep (`solve_batch`); the
verifier is exact footprints ("footprint", no physics), or the physics settle with C
MuJoCo ("c") or MJX ("mjx"). Per set and expert it prints: success, mean steps /
(n' + MFVS) over solved problems (and the worst), seconds per problem (the set's wall
time over its problems), and the share of problems where a free buffer exists at the
start (`envs.expert.buffers.free_buffer_exists`: without one the bound is out of reach
whenever some object must be parked).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import time

import numpy as np
from tqdm import tqdm

from envs import cli
from envs.expert import buffers, plan_length, solver as expert
from envs.world import problems as problems_lib
from envs.world.suites import SUITES, make_problems, problem_seed


DENSE_ATTEMPTS = 4  # the generator's full resamples per seed on a dense table


@dataclasses.dataclass(frozen=True)
class ExpertBench:
    """What the expert benchmark measures."""

    sets: cli.Names = ("paper:5", "paper:8", "small:3", "dense:8", "crowd:12")  # problem sets
    problems: int = 20  # problems per set
    seed: int = 0  # evaluation seed of the problems
    verifier: str = "footprint"  # "footprint" (exact, no physics), "c" or "mjx" (settle)
    experts: cli.Names = ("lookahead", "greedy")  # buffer choices compared
    storage_samples: int | None = None  # storage spots the expert draws per problem (None: ExpertConfig's)
    spot_layouts: cli.Names = ("lattice",)  # storage spot layouts compared (ExpertConfig.spot_layout)
    out: str = ""  # JSON file for the results ("" : print only)
    progress: bool = True  # show a progress bar per set and expert

    def __post_init__(self):
        if self.problems < 1:
            raise ValueError(f"problems must be >= 1, got {self.problems}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        if self.storage_samples is not None and self.storage_samples < 0:
            raise ValueError(f"--storage-samples must be None or >= 0, got "
                             f"{self.storage_samples}")
        if self.verifier not in ("footprint", "c", "mjx"):
            raise ValueError(f"verifier must be footprint, c or mjx, got {self.verifier!r}")
        for name in self.experts:
            if name not in expert.BUFFER_CHOICES:
                raise ValueError(f"unknown expert {name!r}; choose from {expert.BUFFER_CHOICES}")
        for spec in self.sets:
            parse_set(spec)
        for layout in self.spot_layouts:
            if layout not in buffers.SPOT_LAYOUTS:
                raise ValueError(f"unknown spot layout {layout!r}; choose from "
                                 f"{buffers.SPOT_LAYOUTS}")


def parse_set(spec: str) -> tuple[str, int, tuple[float, float] | None]:
    """(kind, objects, table depth x width or None) of a set spec; ValueError if malformed."""
    parts = spec.split(":")
    if len(parts) == 2 and parts[0] in SUITES and parts[1].isdigit():
        objects = int(parts[1])
        low, high = SUITES[parts[0]].object_range
        if not low <= objects <= high:
            raise ValueError(f"problem set {spec!r}: suite {parts[0]} has {low}-{high} objects")
        return parts[0], objects, None
    if len(parts) == 3 and parts[0] == "table":
        try:
            depth, width = (float(v) for v in parts[2].split("x"))
            return "table", int(parts[1]), (depth, width)
        except ValueError:
            pass
    raise ValueError(f"problem set {spec!r} is not SUITE:N (SUITE one of {tuple(SUITES)}) or "
                     f"table:N:DEPTHxWIDTH")


def fixed_table_problems(seed: int, count: int, num_objects: int, table: tuple[float, float],
                   split: str = "test", max_seeds: int = 100_000
                   ) -> list[problems_lib.Problem]:
    """`count` problems on a fixed table of `table` = (depth, width) m: the evaluation
    seeds of `seed` in order, those whose objects do not fit skipped."""
    config = problems_lib.ProblemConfig(table_depth_range=(table[0], table[0]),
                                        table_width_range=(table[1], table[1]),
                                        max_attempts=DENSE_ATTEMPTS)
    found = []
    for index in range(max_seeds):
        try:
            found.append(problems_lib.generate_problem(problem_seed(seed, index), num_objects,
                                                       split, config))
        except ValueError:
            continue
        if len(found) == count:
            return found
    raise ValueError(f"only {len(found)} of {count} problems with {num_objects} objects fit "
                     f"a {table[0]} x {table[1]} m table in {max_seeds} seeds")


def set_problems(spec: str, count: int, seed: int) -> list[problems_lib.Problem]:
    """The problems of one set spec (see the module docstring)."""
    kind, objects, table = parse_set(spec)
    if kind == "table":
        return fixed_table_problems(seed, count, objects, table)
    return make_problems(kind, seed, count, objects)


def _batch_verifier(problem_list, verifier: str):
    if verifier == "footprint":
        return expert.footprint_batch_verifier(problem_list)
    from envs.physics.settle import SettleConfig
    from envs.world.scene import build_scene

    return expert.settle_batch_verifier([build_scene(p) for p in problem_list],
                                        SettleConfig(backend=verifier))


def measure(problem_list, config: expert.ExpertConfig, verifier: str, progress: bool,
            desc: str = "") -> dict:
    """Success, steps over the bound, seconds per problem and free-buffer share of one
    expert on one problem set."""
    verify = _batch_verifier(problem_list, verifier)
    bar = tqdm(total=len(problem_list), desc=desc, disable=not progress, unit="problem")
    start = time.perf_counter()
    results = expert.solve_batch(problem_list, verify, config, progress=bar)
    seconds = time.perf_counter() - start
    bar.close()
    bounds = np.array([plan_length.optimal_plan_length(p) for p in problem_list])
    free = np.array([buffers.free_buffer_exists(
        p, p.start_pos, buffers.sample_spots(p, np.random.default_rng(0),
                                             config.num_storage_samples), config)
        for p in problem_list])
    ok = np.array([r.success for r in results])
    ratio = np.array([r.num_steps for r in results]) / bounds
    return dict(problems=len(problem_list), success=float(ok.mean()),
                steps_over_bound=float(ratio[ok].mean()) if ok.any() else None,
                worst_steps_over_bound=float(ratio[ok].max()) if ok.any() else None,
                optimal=float(np.mean(ratio[ok] == 1.0)) if ok.any() else None,
                seconds_per_problem=seconds / len(problem_list),
                free_buffer_share=float(free.mean()),
                success_without_free_buffer=float(ok[~free].mean()) if (~free).any() else None)


def run(args: ExpertBench) -> list[dict]:
    """Measures every (set, expert); prints a table and returns its rows."""
    rows = []
    print(f"verifier: {args.verifier}, {args.problems} problems per set, seed {args.seed}")
    header = (f"{'set':>20} {'expert':>18} {'success':>8} {'steps/bound':>12} {'worst':>6} "
              f"{'optimal':>8} {'s/problem':>10} {'free buffer':>12}")
    print(header, flush=True)
    samples = ({} if args.storage_samples is None
               else {"num_storage_samples": args.storage_samples})
    for spec in args.sets:
        problem_list = set_problems(spec, args.problems, args.seed)
        for name, layout in itertools.product(args.experts, args.spot_layouts):
            config = expert.ExpertConfig(buffer_choice=name, spot_layout=layout, **samples)
            label = name if len(args.spot_layouts) == 1 else f"{name} {layout}"
            stats = measure(problem_list, config, args.verifier, args.progress,
                            desc=f"{spec} {label}")
            rows.append(dict(set=spec, expert=name, spot_layout=layout,
                             verifier=args.verifier, **stats))
            fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
            print(f"{spec:>20} {label:>18} {stats['success']:>8.2f} "
                  f"{fmt(stats['steps_over_bound'], '.3f'):>12} "
                  f"{fmt(stats['worst_steps_over_bound'], '.2f'):>6} "
                  f"{fmt(stats['optimal'], '.2f'):>8} "
                  f"{stats['seconds_per_problem']:>10.3f} "
                  f"{stats['free_buffer_share']:>12.2f}", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)
    return rows


def main(argv=None) -> list[dict]:
    """Command line entry point (`python -m eval.bench.bench_expert --help`)."""
    return run(cli.parse(ExpertBench, argv, prog="python -m eval.bench.bench_expert"))


if __name__ == "__main__":
    main()
