"""Closed-loop evaluation: `run_closed_loop` runs a planner on your own problems with the
settings of `python -m eval.rollout` (`EvalConfig`); `eval.loop.evaluate.evaluate` runs the
paper's tables."""

import os

# XLA logs a warning for every program loaded from the persistent compilation cache; the
# command lines (this package's and train's) hide XLA's warnings unless the caller set a
# level. This must happen before jax loads.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from eval.loop.evaluate import EvalConfig, run_closed_loop  # noqa: E402

__all__ = ["EvalConfig", "run_closed_loop"]
