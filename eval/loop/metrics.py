"""Episode records and the paper's metrics (success rate, planning steps, final error).

Definitions (paper, "Results", plus the extras our evaluation reports):
- success at tolerance `tol`: every object's true position (simulator ground truth, after
  settling) lies within `tol` metres of its target; the paper's tolerance is 5 mm, we also
  report 1 cm and 2 cm. In problems of look-alike groups (`Problem.groups`) any member of
  a group may fill a goal of that group: success is judged on the assignment of objects
  to their group's goals with the smallest largest distance, the final error on the one
  with the least total (`displacement_stats`), and `strict_success_rate_5mm` keeps the
  object-by-object judgement;
- planning steps: pick-and-place actions executed in the episode;
- final error: sum over objects of the L2 distance (m) between true and target position;
- steps / optimal: planning steps divided by the optimal plan length (n' + MFVS);
- failure cause of an unsuccessful episode: one of `FAILURE_CAUSES`.

Steps, final error and steps/optimal are averaged over successful episodes only (paper).
Success rate is reported as mean +- std over seeds; steps and final error as mean +- std
over the successful episodes of all seeds pooled (the spread the paper's tables show).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

SUCCESS_TOLERANCES_M = (0.005, 0.01, 0.02)
FAILURE_CAUSES = (
    "budget_spent",  # planning budget (horizon) ran out before success
    "stopped_off_target",  # the planner judged every object placed, one was truly off target
    "no_collision_free_placement",  # the planner found no collision-free candidate
    "physics_invalid_placement",  # the placement was rejected or blew up in simulation
    "wrong_object_matching",  # the alignment paired objects wrongly
    "object_lost",  # an object left the camera's view (e.g. knocked off the table)
)


@dataclasses.dataclass(frozen=True)
class Episode:
    """One closed-loop episode of one planner on one problem."""

    planner: str  # planner name, e.g. "nerp", "expert"
    seed: int  # evaluation seed (the problem set is fixed by it)
    problem_id: int  # index of the problem within the seed's set
    num_objects: int  # objects in the problem
    steps: int  # pick-and-place actions executed
    optimal_length: int  # fewest actions that solve the problem (n' + MFVS)
    max_displacement_m: float  # max over objects of |true - target| (m) at the end
    final_error_m: float  # sum over objects of |true - target| (m) at the end
    plan_time_s: float  # total planning wall time over the episode (s)
    failure: str | None = None  # a FAILURE_CAUSES entry, None when solved at 5 mm
    rejections: dict = dataclasses.field(default_factory=dict)  # rejected placements by
    # physics or executor reason ("nan", "fell_off_table", "grasp_slipped", ...): count
    split: str = "test"  # object split of the problem ("test": unseen objects)
    device: str = ""  # where it was planned, e.g. "gpu: NVIDIA H200" ("": not recorded)
    strict_max_displacement_m: float | None = None  # look-alike problems: max over objects of |true - own target| (m); None: no groups

    def success(self, tol: float = SUCCESS_TOLERANCES_M[0]) -> bool:
        """Whether every object ended within `tol` metres of its target (group-wise in
        look-alike problems)."""
        return bool(self.max_displacement_m <= tol)

    def strict_success(self, tol: float = SUCCESS_TOLERANCES_M[0]) -> bool:
        """Whether every object ended within `tol` metres of its own target."""
        strict = self.max_displacement_m if self.strict_max_displacement_m is None \
            else self.strict_max_displacement_m
        return bool(strict <= tol)


def displacement_stats(final_pos, target_pos, groups=None) -> tuple[float, float]:
    """(max, sum) over objects of the L2 distance between two f[n,3] arrays (m).

    groups: int[n] look-alike groups (None: every object its own). Any object may then
    fill any target of its group: max is the least, over such assignments, of the
    largest distance (a bottleneck assignment), sum the least total distance (Hungarian).
    """
    final_pos, target_pos = np.asarray(final_pos, float), np.asarray(target_pos, float)
    d = np.linalg.norm(final_pos - target_pos, axis=-1)
    if d.size == 0:
        raise ValueError("displacement_stats needs at least one object")
    if not np.all(np.isfinite(d)):
        return math.inf, math.inf
    if groups is None or len(np.unique(groups)) == len(d):
        return float(d.max()), float(d.sum())
    groups = np.asarray(groups)
    if groups.shape != d.shape:
        raise ValueError(f"groups must have shape {d.shape}, got {groups.shape}")
    pair = np.linalg.norm(final_pos[:, None] - target_pos[None], axis=-1)  # object, target
    allowed = groups[:, None] == groups[None, :]
    return _bottleneck(pair, allowed), _least_total(pair, allowed)


def _least_total(pair: np.ndarray, allowed: np.ndarray) -> float:
    """Least total of `pair` f[n,n] over perfect assignments within `allowed`."""
    cost = np.where(allowed, pair, pair.max() * len(pair) + 1.0)
    rows, cols = linear_sum_assignment(cost)
    return float(pair[rows, cols].sum())


def _bottleneck(pair: np.ndarray, allowed: np.ndarray) -> float:
    """Least largest entry of `pair` f[n,n] over perfect assignments within `allowed`:
    bisection over the allowed entries for the smallest threshold that still leaves a
    perfect assignment (one of zero cost among the entries above it)."""
    values = np.unique(pair[allowed])
    lo, hi = 0, len(values) - 1
    while lo < hi:
        mid = (lo + hi) // 2
        blocked = (~allowed | (pair > values[mid])).astype(float)
        rows, cols = linear_sum_assignment(blocked)
        lo, hi = (lo, mid) if blocked[rows, cols].sum() == 0 else (mid + 1, hi)
    return float(values[lo])


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    if len(values) == 0:
        return math.nan, math.nan
    a = np.asarray(values, float)
    return float(a.mean()), float(a.std())


def summarize(episodes: Iterable[Episode]) -> dict:
    """Aggregates the episodes of one planner and setting into the paper's metrics.

    Returns a JSON-serialisable dict: success rates (% mean, std over seeds) at each
    tolerance, steps / final error / steps-over-optimal (mean, std over successes),
    planning time per step (s), failure counts by cause, rejected actions by cause (in all
    and per episode), and episode / seed counts.
    """
    episodes = list(episodes)
    if not episodes:
        raise ValueError("summarize needs at least one episode")
    seeds = sorted({e.seed for e in episodes})
    out: dict = {"episodes": len(episodes), "seeds": seeds}
    for tol in SUCCESS_TOLERANCES_M:
        per_seed = [
            100.0 * np.mean([e.success(tol) for e in episodes if e.seed == s]) for s in seeds
        ]
        out[f"success_rate_{_tol_name(tol)}"] = _mean_std(per_seed)
    if any(e.strict_max_displacement_m is not None for e in episodes):
        out["strict_success_rate_5mm"] = _mean_std([
            100.0 * np.mean([e.strict_success() for e in episodes if e.seed == s])
            for s in seeds])
    solved = [e for e in episodes if e.success()]
    out["steps"] = _mean_std([e.steps for e in solved])
    out["final_error_m"] = _mean_std([e.final_error_m for e in solved])
    out["steps_over_optimal"] = _mean_std(
        [e.steps / e.optimal_length for e in solved if e.optimal_length > 0]
    )
    out["optimal_length"] = _mean_std([e.optimal_length for e in episodes])
    total_steps = sum(e.steps for e in episodes)
    out["plan_time_per_step_s"] = (
        sum(e.plan_time_s for e in episodes) / total_steps if total_steps else math.nan
    )
    out["failures"] = {
        c: sum(1 for e in episodes if not e.success() and e.failure == c) for c in FAILURE_CAUSES
    }
    reasons = sorted({r for e in episodes for r in e.rejections})
    out["rejections"] = {r: sum(e.rejections.get(r, 0) for e in episodes) for r in reasons}
    out["rejections_per_episode"] = {r: n / len(episodes) for r, n in out["rejections"].items()}
    return out


def _tol_name(tol: float) -> str:
    return f"{round(tol * 1000)}mm"


def _fmt(ms: tuple[float, float], digits: int) -> str:
    m, s = ms
    if math.isnan(m):
        return "-"
    return f"{m:.{digits}f} +- {s:.{digits}f}"


def format_table(rows: dict[str, dict], title: str = "") -> str:
    """A text table shaped like the paper's Tables I-III, one row per setting (with a
    strict-success column when a row has look-alike groups).

    Args:
      rows: setting name (planner, object count or ablation) -> `summarize` output.
    """
    strict = any("strict_success_rate_5mm" in s for s in rows.values())
    header = (
        "setting",
        "success % (5 mm)",
        "1 cm",
        "2 cm",
        "steps",
        "steps/optimal",
        "final error (m)",
        "s/step",
    ) + (("strict % (5 mm)",) if strict else ())
    lines = []
    for name, s in rows.items():
        lines.append(
            (
                name,
                _fmt(s["success_rate_5mm"], 2),
                _fmt(s["success_rate_10mm"], 1),
                _fmt(s["success_rate_20mm"], 1),
                _fmt(s["steps"], 2),
                _fmt(s["steps_over_optimal"], 2),
                _fmt(s["final_error_m"], 3),
                f"{s['plan_time_per_step_s']:.3f}",
            ) + ((_fmt(s.get("strict_success_rate_5mm", (math.nan, math.nan)), 2),)
                 if strict else ())
        )
    return text_table(header, lines, title)


def format_failures(rows: dict[str, dict], title: str = "") -> str:
    """A text table of failed episodes by cause (`FAILURE_CAUSES`), one row per setting."""
    header = ("setting", "episodes", "failed", *FAILURE_CAUSES)
    lines = [(name, str(s["episodes"]), str(sum(s["failures"].values())),
              *(str(s["failures"][c]) for c in FAILURE_CAUSES)) for name, s in rows.items()]
    return text_table(header, lines, title)


def text_table(header: Sequence[str], lines: Sequence[Sequence[str]], title: str) -> str:
    """A plain-text table: `title`, the header row, a rule, then `lines` (columns padded)."""
    widths = [max(len(r[i]) for r in [header, *lines]) for i in range(len(header))]

    def fmt_row(r):
        return " | ".join(c.ljust(w) for c, w in zip(r, widths))

    sep = "-+-".join("-" * w for w in widths)
    body = [fmt_row(header), sep, *[fmt_row(r) for r in lines]]
    return "\n".join(([title] if title else []) + body)
