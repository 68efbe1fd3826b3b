"""Batched planner functions for the closed loop, one per planner name.

Each learned or model-free planner becomes `fn(current, target, keys, horizons) ->
PlanResult` over a leading problem axis, built on `nerp_jax.plan_batch` /
`nerp_jax.baselines.plan_baseline_batch` with the configuration that the name stands for.
"""

from __future__ import annotations

import dataclasses

from nerp_jax.baselines import BaselineConfig, plan_baseline_batch
from nerp_jax.planner import PlanConfig, plan_batch

ABLATIONS = {
    "nerp": {},
    "nerp_no_dropout": {"use_dropout": False},
    "nerp_no_selector": {"use_selector": False},
    "nerp_no_goal_net": {"use_goal_net": False},
}


def planner_config(name: str, base: PlanConfig) -> PlanConfig:
    """The PlanConfig of a NeRP variant (`ABLATIONS` key) on top of `base`."""
    if name not in ABLATIONS:
        raise ValueError(f"unknown NeRP variant {name!r}; expected one of {tuple(ABLATIONS)}")
    return dataclasses.replace(base, **ABLATIONS[name])


def make_batch_planner(name: str, params, base: PlanConfig):
    """Returns the batched planner function of `name` (a NeRP variant or a baseline)."""
    if name in ABLATIONS:
        config = planner_config(name, base)

        def fn(current, target, keys, horizons):
            return plan_batch(params, current, target, keys, config, horizons)

        return fn
    if name in ("heuristic", "random"):
        config = BaselineConfig(search=base)

        def fn(current, target, keys, horizons):
            return plan_baseline_batch(name, params, current, target, keys, config, horizons)

        return fn
    raise ValueError(f"unknown planner {name!r}")
