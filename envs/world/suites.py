"""Evaluation problem sets: which problems an evaluation seed holds.

Problem `i` of evaluation seed `s` is `generate_problem(problem_seed(s, i), ...)`, so a
result names its problems by (seed, index) and anyone can rebuild them.
"""

from __future__ import annotations

from envs.world import problems

# Problem seeds of evaluation seed s are EVAL_SEED_BASE + s * SEED_STRIDE + i: far from the
# training data's seed stream, and the test split's object families are unseen in training.
EVAL_SEED_BASE = 10_000_000
SEED_STRIDE = 100_000


def problem_seed(seed: int, index: int) -> int:
    """Seed of test problem `index` of evaluation seed `seed`."""
    return EVAL_SEED_BASE + seed * SEED_STRIDE + index


def make_problems(seed: int, count: int, num_objects: int, first: int = 0,
                  split: str = "test") -> list[problems.Problem]:
    """Problems first .. first + count - 1 of one evaluation seed, of `split`'s objects
    ("test": unseen objects, the evaluation; "train": the training objects in problems
    the demonstrations never had, for tuning planner settings without the test set)."""
    return [problems.generate_problem(problem_seed(seed, i), num_objects, split)
            for i in range(first, first + count)]
