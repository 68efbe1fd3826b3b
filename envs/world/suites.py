"""Named, versioned problem suites, and which problems an evaluation seed holds.

`SUITES` maps a name to a frozen spec; each spec's docstring states its distribution.
Problem `i` of evaluation seed `s` in suite `X` is
`SUITES[X].generate(problem_seed(s, i), n, split)`, so a result names its problems by
(suite, seed, index) and anyone can rebuild them. The `paper` suite is
`envs.world.problems.generate_problem` itself (the same seeds and problems as before
suites existed); every other suite seeds its generator with an extra word of its own
(`Suite.stream`), so the same seed never gives the same draws in two suites. A suite's
`version` is raised whenever its distribution changes.

`python -m envs.world.suites --describe` prints each suite's measured footprint coverage.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Sequence

import numpy as np

from envs.world import packing
from envs.world.problems import Problem
from envs.world.suite_specs import (CrowdSuite, DenseSuite, LookalikeSuite, PaperSuite, RealSuite,
                                    SmallSuite, Suite)

# Problem seeds of evaluation seed s are EVAL_SEED_BASE + s * SEED_STRIDE + i: far from the
# training data's seed stream, and the test split's object families are unseen in training.
EVAL_SEED_BASE = 10_000_000
SEED_STRIDE = 100_000


def problem_seed(seed: int, index: int) -> int:
    """Seed of test problem `index` of evaluation seed `seed`."""
    return EVAL_SEED_BASE + seed * SEED_STRIDE + index


SUITES: dict[str, Suite] = {s.name: s for s in (PaperSuite(), SmallSuite(), DenseSuite(),
                                                CrowdSuite(), LookalikeSuite(), RealSuite())}


def get_suite(name: str) -> Suite:
    """The suite called `name`; ValueError listing the suites otherwise."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; choose from {tuple(SUITES)}")
    return SUITES[name]


def make_problems(suite, seed: int, count: int | None = None, num_objects: int | None = None,
                  first: int = 0, split: str = "test") -> list[Problem]:
    """Problems first .. first + count - 1 of one evaluation seed of `suite`, of `split`'s
    objects ("test": unseen objects, the evaluation; "train": the training objects in
    problems the demonstrations never had, for tuning planner settings without the test
    set). `num_objects` None: problem i has `Suite.objects_of(i)` objects (the suite's
    range in turn).

    The paper suite's older call `make_problems(seed, count, num_objects, first=..,
    split=..)` (an integer first) still works.
    """
    if not isinstance(suite, str):  # make_problems(seed, count, num_objects, ...)
        suite, seed, count, num_objects = "paper", suite, seed, count
    spec = get_suite(suite)
    if count is None or count < 0:
        raise ValueError(f"count must be an integer >= 0, got {count!r}")
    return [spec.generate(problem_seed(seed, i),
                          spec.objects_of(i) if num_objects is None else num_objects, split)
            for i in range(first, first + count)]


def describe(count: int = 20, seed: int = 0, split: str = "test",
             names: Sequence[str] | None = None) -> list[dict]:
    """Measured footprint coverage (footprint area / usable top, `envs.world.packing`) of
    `count` problems of evaluation seed `seed` per suite: one dict per suite with its
    name, version, object range and coverage mean, min and max."""
    rows = []
    for name in names or tuple(SUITES):
        spec = get_suite(name)
        cover = [packing.footprint_coverage(p, spec.config)
                 for p in make_problems(name, seed, count, split=split)]
        rows.append({"suite": name, "version": spec.version,
                     "objects": f"{spec.object_range[0]}-{spec.object_range[1]}",
                     "problems": count, "coverage_mean": float(np.mean(cover)),
                     "coverage_min": float(np.min(cover)),
                     "coverage_max": float(np.max(cover))})
    return rows


def format_description(rows: list[dict]) -> str:
    """A markdown table of `describe`'s rows (coverage in %)."""
    lines = ["| suite | version | objects | problems | coverage mean | min | max |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['suite']} | {r['version']} | {r['objects']} | {r['problems']} | "
                     f"{100 * r['coverage_mean']:.1f} % | {100 * r['coverage_min']:.1f} % | "
                     f"{100 * r['coverage_max']:.1f} % |")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class DescribeArgs:
    """Problem suites: their measured footprint coverage."""

    describe: bool = False  # print the coverage table of every suite
    count: int = 20  # problems per suite (>= 1)
    seed: int = 0  # evaluation seed (>= 0)


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m envs.world.suites --describe [--count N]`: prints the coverage table."""
    from envs import cli

    prog = "python -m envs.world.suites"
    args = cli.parse(DescribeArgs, argv, prog=prog)
    if args.count < 1:
        cli.fail(prog, f"--count must be >= 1, got {args.count}")
    if args.seed < 0:
        cli.fail(prog, f"--seed must be >= 0, got {args.seed}")
    if args.describe:
        print(format_description(describe(args.count, args.seed)))
    else:
        print("suites:", ", ".join(f"{n} (v{s.version})" for n, s in SUITES.items()),
              "\n--describe prints their coverage")
    return 0


if __name__ == "__main__":
    sys.exit(main())
