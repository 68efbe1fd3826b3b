"""`python -m eval.rollout`: closed-loop evaluation of NeRP and the paper's baselines.

Examples:
  python -m eval.rollout --objects 8                   # Table I at 8 objects
  python -m eval.rollout --sweep                       # Table II: NeRP at 3..12 objects
  python -m eval.rollout --ablations --objects 5       # Table III
  python -m eval.rollout --objects 5 --executor panda  # the simulated Panda executes
  python -m eval.rollout --seeds 3 4 --camera 256x192  # seeds 3 and 4, a finer camera
  python -m eval.rollout --suite dense --objects 8     # a named suite (envs.world.suites)

Every field of `eval.loop.evaluate.EvalConfig` is a flag (`--help` lists them with their
defaults; nested settings are `--loop.field-name`, e.g. `--loop.settle.max-steps 600`;
the physics of the settles and the Panda is `--physics` alone), see `envs.cli`; `--sweep`
and `--ablations` pick the paper's other tables.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Sequence

import tyro

from envs import cli
from envs.sim import patches
from eval.loop import planners
from eval.loop.cli import check_model_dir
from eval.loop.evaluate import EvalConfig, evaluate

SWEEP_OBJECT_COUNTS = tuple(range(3, 13))  # Table II


@dataclasses.dataclass(frozen=True)
class RolloutArgs:
    """Closed-loop evaluation of NeRP and the paper's baselines."""

    config: Annotated[EvalConfig, tyro.conf.arg(name="")] = EvalConfig()  # the evaluation
    sweep: bool = False  # NeRP alone over 3..12 objects (Table II) instead of --objects and --planners
    ablations: bool = False  # NeRP and its ablations w/o Dropout, w/o OS, w/o GS (Table III) instead of --planners

    def __post_init__(self):
        if self.sweep and self.ablations:
            raise ValueError("--sweep and --ablations are separate tables: pass one")

    def eval_config(self) -> EvalConfig:
        """`config` with the planners and object counts of the chosen table."""
        if self.sweep:
            return dataclasses.replace(self.config, planners=("nerp",),
                                       object_counts=SWEEP_OBJECT_COUNTS)
        if self.ablations:
            return dataclasses.replace(self.config, planners=planners.ABLATIONS)
        return self.config


PROG = "python -m eval.rollout"


def parse_args(argv: Sequence[str] | None = None) -> EvalConfig:
    """The EvalConfig of a `python -m eval.rollout` command line (bad flags: one line on
    stderr naming the flag, exit status 2, before any model is loaded)."""
    config = cli.parse(RolloutArgs, argv, prog=PROG).eval_config()
    check_model_dir(PROG, "--checkpoint", config.checkpoint)
    return config


def main(argv: Sequence[str] | None = None) -> dict:
    """Parses flags, installs the MJX patches (envs.sim.patches), runs the evaluation,
    prints the tables."""
    config = parse_args(argv)
    patches.install()
    try:
        result = evaluate(config)
    except Exception as err:  # an accelerator out of memory: say what to lower
        if "RESOURCE_EXHAUSTED" not in str(err):
            raise
        raise SystemExit(out_of_memory_message(config, err)) from None
    print(result["tables"])
    return result


def out_of_memory_message(config: EvalConfig, err: BaseException) -> str:
    """One line for an evaluation that ran out of accelerator memory: the flags to lower."""
    first = str(err).strip().splitlines()[0][:160]
    return (f"{PROG}: out of accelerator memory ({first}); lower --plan-batch (now "
            f"{config.loop.plan_batch}) or, with several evaluations on one GPU, give each a "
            f"larger XLA_PYTHON_CLIENT_MEM_FRACTION or run fewer at once; the episodes "
            f"finished so far are kept and the same command resumes")


if __name__ == "__main__":
    main()
