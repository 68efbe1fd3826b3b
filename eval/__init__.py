"""Closed-loop evaluation: `run_closed_loop` runs a planner on your own problems with the
settings of `python -m eval.rollout` (`EvalConfig`); `eval.evaluate.evaluate` runs the
paper's tables."""

from eval.evaluate import EvalConfig, run_closed_loop

__all__ = ["EvalConfig", "run_closed_loop"]
