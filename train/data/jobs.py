"""The dataset jobs of `python -m train.data`, one subcommand each: `demos`, `collision`
and `problem_pairs` (see `train.data.format` for the on-disk format).

A job is a frozen dataclass: where the dataset goes, how many items, how they are
sharded, and the generator's own config, whose fields are flags without a prefix
(`python -m train.data demos --out DIR --num-objects 5 --split test`; `--help` after a
subcommand lists them all). `run(job)` generates (or resumes) the dataset.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Annotated, Union

import tyro

from envs import cli
from envs.sim import patches
from train.data import demos as demo_data
from train.data.collision import CollisionDataConfig, generate_collision
from train.data.problem_pairs import ProblemPairsConfig, generate_problem_pairs
from train.data.shards import SettingsMismatch

# The generator's config: its fields are the job's flags, without a prefix.
_Flattened = tyro.conf.arg(name="")


@dataclasses.dataclass(frozen=True)
class _Job:
    """Where a dataset goes and how it is generated."""

    out: str  # output directory (resumed if present)
    workers: int = 1  # processes generating shards in parallel
    progress: bool = True  # show a progress bar


@dataclasses.dataclass(frozen=True)
class DemosJob(_Job):
    """Expert demonstrations for the core nets (train.data.demos.generate_demos)."""

    num_problems: int = 7000  # problems the expert solves (paper: 7000)
    per_shard: int = 100  # problems per shard
    config: Annotated[demo_data.DemoConfig, _Flattened] = demo_data.DemoConfig()  # generation


@dataclasses.dataclass(frozen=True)
class CollisionJob(_Job):
    """Synthetic object pairs for u_xi (train.data.collision)."""

    num_pairs: int = 200000  # object pairs (train.main's default train split)
    per_shard: int = 5000  # pairs per shard
    config: Annotated[CollisionDataConfig, _Flattened] = CollisionDataConfig()  # generation


@dataclasses.dataclass(frozen=True)
class ProblemPairsJob(_Job):
    """u_xi's queries in planning problems, a validation set (train.data.problem_pairs)."""

    num_problems: int = 400  # problems whose pairs are drawn
    per_shard: int = 50  # problems per shard
    config: Annotated[ProblemPairsConfig, _Flattened] = ProblemPairsConfig()  # generation


DataJob = Union[Annotated[DemosJob, tyro.conf.subcommand("demos")],
                Annotated[CollisionJob, tyro.conf.subcommand("collision")],
                Annotated[ProblemPairsJob, tyro.conf.subcommand("problem_pairs")]]


PROG = "python -m train.data"
# The counts of each job that must be positive, by flag.
_POSITIVE = ("workers", "per_shard", "num_problems", "num_pairs")


def check_flags(job: DemosJob | CollisionJob | ProblemPairsJob) -> None:
    """Raises ValueError naming the first count flag that is not positive, or an --out
    that is a file."""
    for name in _POSITIVE:
        value = getattr(job, name, 1)
        if value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if os.path.exists(job.out) and not os.path.isdir(job.out):
        raise ValueError(f"--out: {job.out!r} is a file, not a dataset directory")


def parse_args(argv=None) -> DemosJob | CollisionJob | ProblemPairsJob:
    """The job of a `python -m train.data` command line; a bad flag exits with status 2
    and one line on stderr."""
    return cli.checked(PROG, check_flags, cli.parse(
        DataJob, argv, prog=PROG, description="Generates (or resumes) a training dataset."))


def run(job: DemosJob | CollisionJob | ProblemPairsJob) -> dict:
    """Generates (or resumes) the dataset of `job` in `job.out`; returns its meta.json."""
    common = dict(progress=job.progress, workers=job.workers)
    if isinstance(job, DemosJob):
        return demo_data.generate_demos(job.out, job.config, job.num_problems, job.per_shard,
                                       **common)
    if isinstance(job, ProblemPairsJob):
        return generate_problem_pairs(job.out, job.config, job.num_problems, job.per_shard,
                                      **common)
    return generate_collision(job.out, job.config, job.num_pairs, job.per_shard, **common)


def main(argv=None) -> dict:
    """Command line entry point (`python -m train.data SUBCOMMAND --help`); installs the
    MJX patches (envs.sim.patches) the MJX settles need."""
    job = parse_args(argv)
    patches.install()
    try:
        meta = run(job)
    except SettingsMismatch as err:  # a bad --out, told like a bad flag
        print(f"{PROG}: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    print(json.dumps({k: meta[k] for k in ("kind", "split", "num_items", "num_samples")}
                     | {"summary": meta.get("summary")}, indent=2))
    return meta
