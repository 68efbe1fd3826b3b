"""Closed-loop evaluation: `run_closed_loop` runs a planner on your own problems with the
settings of `python -m eval.rollout` (`EvalConfig`); `evaluate` runs the paper's tables."""

from eval.evaluate import EvalConfig, evaluate, run_closed_loop

__all__ = ["EvalConfig", "evaluate", "run_closed_loop"]
