"""The planners of the closed loop: one table of names, and a batched function per name.

`PLANNERS` maps each name to its `Planner` entry: the name the paper's tables give it, its
kind ("nerp": a configuration of `nerp_jax.plan`; "baseline": a classical planner of
`nerp_jax.baselines`; "expert": the model-based expert of `envs.expert`), and, for a NeRP
variant, the PlanConfig settings it overrides (dotted paths, e.g. "rules.step_cost").
Each learned or model-free planner becomes
`fn(current, target, keys, horizons, avoid, workspace) -> PlanResult` over a leading
problem axis (avoid: bool[M, N] objects the action must not move, or None; workspace:
f32[M, 4] tables as `nerp_jax.plan` takes them, or None), built on `nerp_jax.plan_batch` /
`nerp_jax.baselines.plan_baseline_batch` with the configuration that the name stands for.
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType

import jax
import numpy as np

from nerp_jax.baselines import BaselineConfig, plan_baseline_batch
from nerp_jax.config import (NO_PACKED_TABLE_RULES, PAPER_SETTINGS, PlanConfig,
                             check_widening_factor)
from nerp_jax.planner import plan_batch

KINDS = ("nerp", "baseline", "expert")


@dataclasses.dataclass(frozen=True)
class Planner:
    """One entry of the planner table."""

    paper_name: str  # its row label in the paper's tables
    kind: str  # "nerp" (a PlanConfig of nerp_jax.plan), "baseline" (nerp_jax.baselines) or "expert"
    overrides: tuple[tuple[str, object], ...] = ()  # nerp: (PlanConfig setting, value) pairs set on top of the preset (dotted paths: "ablations.use_dropout")
    ablation: bool = False  # nerp: a row of Table III (NeRP and its ablations)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"planner kind must be one of {KINDS}, got {self.kind!r}")


def _nerp(paper_name: str, ablation: bool = True, **overrides) -> Planner:
    return Planner(paper_name, "nerp", tuple(overrides.items()), ablation)


# Every planner by name. The NeRP variants: Table III's ablations, and the paper's planner
# (pi_Omega's proposals only, u_xi's object-only check, no goal snap, step cost or least
# move) beside today's.
PLANNERS = MappingProxyType({
    "nerp": _nerp("NeRP"),
    "nerp_no_dropout": _nerp("w/o Dropout", **{"ablations.use_dropout": False}),
    "nerp_no_selector": _nerp("w/o OS h_Phi", **{"ablations.use_selector": False}),
    "nerp_no_goal_net": _nerp("w/o GS r_Psi", **{"ablations.use_goal_net": False}),
    "nerp_paper": _nerp("NeRP, the paper's configuration", ablation=False, **PAPER_SETTINGS),
    "nerp_no_packing": _nerp("NeRP w/o the packed-table rules", ablation=False,
                             **NO_PACKED_TABLE_RULES),
    "nerp_park_cycles": _nerp("NeRP, parking blockers on cycles", ablation=False,
                              **{"rules.park_cycles": True}),
    "nerp_park_frees": _nerp("NeRP, parks that free a goal it stands on", ablation=False,
                             **{"rules.park_frees": True}),
    "expert": Planner("Model-based expert", "expert"),
    "heuristic": Planner("Classical (heuristic, parallelized)", "baseline"),
    "random": Planner("Classical (random, parallelized)", "baseline"),
})
ABLATIONS = tuple(name for name, p in PLANNERS.items() if p.ablation)  # Table III, NeRP first


def check_planners(names) -> None:
    """Raises ValueError naming the entries of `names` that are not in `PLANNERS`."""
    unknown = [name for name in names if name not in PLANNERS]
    if unknown:
        raise ValueError(f"unknown planners {unknown}; choose from {tuple(PLANNERS)}")


def planner_config(name: str, base: PlanConfig) -> PlanConfig:
    """The PlanConfig of the NeRP variant `name` on top of `base`."""
    if name not in PLANNERS or PLANNERS[name].kind != "nerp":
        nerp = tuple(n for n, p in PLANNERS.items() if p.kind == "nerp")
        raise ValueError(f"unknown NeRP variant {name!r}; expected one of {nerp}")
    return base.with_settings(dict(PLANNERS[name].overrides))


def check_retry_pair_factor(factor, name: str = "retry_pair_factor") -> None:
    """Raises ValueError unless `factor` (a retry's widening multiple) is an integer >= 0
    (`nerp_jax.config.check_widening_factor`)."""
    check_widening_factor(factor, name)


def wider_search(base: PlanConfig, pair_factor: int, rollout_factor: int) -> PlanConfig | None:
    """The search a stuck plan call retries with (`PlanConfig.wider`), or None when it
    would be `base` again (factors 0 or 1, or a pair factor alone without a budget)."""
    wider = base.wider(pair_factor, rollout_factor)
    return None if wider == base else wider


def make_batch_planner(name: str, params, base: PlanConfig, retry_pair_factor: int = 0,
                       retry_rollout_factor: int = 0):
    """Returns the batched planner function of `name` (a NeRP variant or a baseline).

    Rows whose plan found no collision-free first move are planned again with the same
    keys and a wider search (`wider_search`: `retry_pair_factor` times the pair budget,
    `retry_rollout_factor` times the rollouts; see `with_retry`); factors 0 or 1
    widen nothing, and with neither there is no retry.
    """
    check_retry_pair_factor(retry_pair_factor)
    check_retry_pair_factor(retry_rollout_factor, "retry_rollout_factor")

    def build(search: PlanConfig):
        kind = PLANNERS[name].kind if name in PLANNERS else None
        if kind == "nerp":
            config = planner_config(name, search)
            return lambda cur, tgt, keys, hor, avoid=None, workspace=None: plan_batch(
                params, cur, tgt, keys, config, hor, avoid, workspace)
        if kind == "baseline":
            config = BaselineConfig(search=search)
            return lambda cur, tgt, keys, hor, avoid=None, workspace=None: plan_baseline_batch(
                name, params, cur, tgt, keys, config, hor, avoid, workspace)
        raise ValueError(f"unknown planner {name!r}")

    fn = build(base)
    wider = wider_search(base, retry_pair_factor, retry_rollout_factor)
    return fn if wider is None else with_retry(fn, build(wider))


# what a row of a PlanResult field is padded with where the wider search's rollouts
# (and so its placements) outnumber the first plan's: no placement, infinite cost
PAD_VALUES = {"cost_map": np.inf, "rollout_errors": np.inf}


def one_row(tree, m: int):
    """Row m of every array of `tree` (None stays None), as a batch of one."""
    return None if tree is None else jax.tree.map(lambda x: x[m:m + 1], tree)


def _put_rows(first, rows, index: np.ndarray, pad) -> np.ndarray:
    """`first` (an array of M rows) with rows `index` replaced by `rows` (arrays of one row
    each), trailing axes padded with `pad` to the largest of them."""
    parts = [np.asarray(first)] + [np.asarray(r) for r in rows]
    shape = np.max([p.shape[1:] for p in parts], axis=0).astype(int) if parts[0].ndim > 1 else ()
    parts = [np.pad(p, [(0, 0)] + [(0, s - n) for n, s in zip(p.shape[1:], shape)],
                    constant_values=pad) for p in parts]
    out = parts[0].copy()
    out[index] = np.concatenate(parts[1:])
    return out


def put_result_rows(result, index: np.ndarray, parts):
    """`result` (a PlanResult of M rows) with rows `index` taken from `parts` (PlanResults
    of one row each, in `index` order), every field's trailing axes padded to the largest
    (`PAD_VALUES`)."""
    return result.replace(**{
        f.name: _put_rows(getattr(result, f.name), [getattr(p, f.name) for p in parts],
                          index, PAD_VALUES.get(f.name, 0))
        for f in dataclasses.fields(result)})


def with_retry(fn, wider_fn):
    """`fn` whose rows that found no collision-free first move take `wider_fn`'s result.

    Both are batched planners (current, target, keys, horizons, avoid, workspace) ->
    PlanResult. Under a pair budget, near pairs beyond it count as colliding; where every
    object's goal is taken, the top-ranked candidates (goal moves) spend the budget and the
    storage moves go unchecked; with few rollouts, few objects are tried. `wider_fn` (a
    larger budget, more rollouts: `wider_search`) plans each such row again, alone (a
    batch of one: the wider search's memory is that of one problem), on its own inputs
    and key; the other rows keep `fn`'s result, so they do not change (their per-rollout
    and placement axes padded, see `PAD_VALUES`, where the wider search has more rollouts).
    """
    def retry(current, target, keys, horizons, avoid=None, workspace=None):
        result = fn(current, target, keys, horizons, avoid, workspace)
        stuck = np.flatnonzero(np.asarray(result.no_free_candidate))
        if not stuck.size:
            return result
        again = [wider_fn(*(one_row(x, int(m)) for x in
                            (current, target, keys, horizons, avoid, workspace)))
                 for m in stuck]
        return put_result_rows(result, stuck, again)

    return retry
