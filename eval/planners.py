"""Batched planner functions for the closed loop, one per planner name.

Each learned or model-free planner becomes `fn(current, target, keys, horizons, avoid,
workspace) -> PlanResult` over a leading problem axis (avoid: bool[M, N] objects the
action must not move, or None; workspace: f32[M, 4] tables as `nerp_jax.plan` takes
them, or None), built on `nerp_jax.plan_batch` /
`nerp_jax.baselines.plan_baseline_batch` with the configuration that the name stands for.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from nerp_jax.baselines import BaselineConfig, plan_baseline_batch
from nerp_jax.config import PlanConfig
from nerp_jax.planner import plan_batch

ABLATIONS = {
    "nerp": {},
    "nerp_no_dropout": {"use_dropout": False},
    "nerp_no_selector": {"use_selector": False},
    "nerp_no_goal_net": {"use_goal_net": False},
}
# Every NeRP variant: Table III's ablations, and the paper's planner (pi_Omega's proposals
# only, u_xi's object-only check, no goal snap, step cost or least move) beside today's.
VARIANTS = ABLATIONS | {
    "nerp_paper": {"storage_samples": 0, "hand_check": "objects", "goal_snap_radius": 0.0,
                   "step_cost": 0.0, "min_move": 0.0, "goal_first": False,
                   "stay_in_workspace": False},
}


def planner_config(name: str, base: PlanConfig) -> PlanConfig:
    """The PlanConfig of a NeRP variant (`VARIANTS` key) on top of `base`."""
    if name not in VARIANTS:
        raise ValueError(f"unknown NeRP variant {name!r}; expected one of {tuple(VARIANTS)}")
    return dataclasses.replace(base, **VARIANTS[name])


def check_retry_pair_factor(factor) -> None:
    """Raises ValueError unless `factor` (the pair-budget retry multiple) is an integer >= 0."""
    if int(factor) != factor or factor < 0:
        raise ValueError(f"retry_pair_factor must be an integer >= 0, got {factor!r}")


def make_batch_planner(name: str, params, base: PlanConfig, retry_pair_factor: int = 0):
    """Returns the batched planner function of `name` (a NeRP variant or a baseline).

    retry_pair_factor: with a pair budget, rows whose plan found no collision-free first
    move are planned again with the same keys and `retry_pair_factor` times the budget
    (see `with_pair_retry`); 0 or 1: no retry.
    """
    check_retry_pair_factor(retry_pair_factor)

    def build(search: PlanConfig):
        if name in VARIANTS:
            config = planner_config(name, search)
            return lambda cur, tgt, keys, hor, avoid=None, workspace=None: plan_batch(
                params, cur, tgt, keys, config, hor, avoid, workspace)
        if name in ("heuristic", "random"):
            config = BaselineConfig(search=search)
            return lambda cur, tgt, keys, hor, avoid=None, workspace=None: plan_baseline_batch(
                name, params, cur, tgt, keys, config, hor, avoid, workspace)
        raise ValueError(f"unknown planner {name!r}")

    fn = build(base)
    if retry_pair_factor <= 1 or base.pair_budget is None:
        return fn
    wider = dataclasses.replace(base, pair_budget=base.pair_budget * int(retry_pair_factor))
    return with_pair_retry(fn, build(wider))


def with_pair_retry(fn, wider_fn):
    """`fn` whose rows that found no collision-free first move take `wider_fn`'s result.

    Both are batched planners (current, target, keys, horizons, avoid, workspace) ->
    PlanResult. Under a
    pair budget, near pairs beyond it count as colliding; where every object's goal is
    taken, the top-ranked candidates (goal moves) spend the budget and the storage moves
    go unchecked. `wider_fn` (a larger budget) runs only on calls with such a row, on the
    same inputs and keys; the other rows keep `fn`'s result, so they do not change.
    """
    def retry(current, target, keys, horizons, avoid=None, workspace=None):
        result = fn(current, target, keys, horizons, avoid, workspace)
        stuck = np.asarray(result.no_free_candidate)
        if not stuck.any():
            return result
        again = wider_fn(current, target, keys, horizons, avoid, workspace)
        return jax.tree.map(lambda a, b: np.where(
            stuck.reshape(stuck.shape + (1,) * (np.ndim(a) - 1)), b, a), result, again)

    return retry
