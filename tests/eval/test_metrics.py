"""Metric code against hand-computed episodes."""

import math

import numpy as np
import pytest

from eval.loop.metrics import (FAILURE_CAUSES, Episode, displacement_stats, format_failures,
                          format_table, summarize)


def _ep(seed, pid, steps, opt, max_d, err, failure=None, t=1.0):
    return Episode("nerp", seed, pid, 3, steps, opt, max_d, err, t, failure)


def test_displacement_stats_hand_computed():
    final = [[0.0, 0.0, 0.0], [0.003, 0.004, 0.0]]
    target = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    mx, total = displacement_stats(final, target)
    assert mx == pytest.approx(0.005)
    assert total == pytest.approx(0.005)


def test_displacement_stats_nan_is_infinite_not_success():
    mx, total = displacement_stats([[np.nan, 0, 0]], [[0, 0, 0]])
    assert math.isinf(mx) and math.isinf(total)
    assert not _ep(0, 0, 1, 1, mx, total).success()


def test_summary_hand_computed():
    eps = [
        # seed 0: two successes (5 mm), one failure at 8 mm (succeeds at 1 cm)
        _ep(0, 0, 4, 4, 0.001, 0.002, t=2.0),
        _ep(0, 1, 6, 3, 0.004, 0.010, t=3.0),
        _ep(0, 2, 10, 5, 0.008, 0.020, failure="budget_spent", t=5.0),
        # seed 1: one success, one hard failure
        _ep(1, 0, 5, 5, 0.0, 0.0, t=1.0),
        _ep(1, 1, 10, 5, 0.5, 1.0, failure="no_collision_free_placement", t=4.0),
    ]
    s = summarize(eps)
    # per-seed success: 2/3 and 1/2 -> mean 58.33 %, std 8.33 %
    assert s["success_rate_5mm"][0] == pytest.approx(100 * (2 / 3 + 1 / 2) / 2)
    assert s["success_rate_5mm"][1] == pytest.approx(100 * (2 / 3 - 1 / 2) / 2)
    # at 1 cm seed 0 is 3/3
    assert s["success_rate_10mm"][0] == pytest.approx(100 * (1 + 1 / 2) / 2)
    # steps over the 3 successes: 4, 6, 5
    assert s["steps"][0] == pytest.approx(5.0)
    assert s["steps"][1] == pytest.approx(np.std([4, 6, 5]))
    assert s["steps_over_optimal"][0] == pytest.approx(np.mean([1.0, 2.0, 1.0]))
    assert s["final_error_m"][0] == pytest.approx(np.mean([0.002, 0.010, 0.0]))
    assert s["plan_time_per_step_s"] == pytest.approx(15.0 / 35.0)
    assert s["failures"]["budget_spent"] == 1
    assert s["failures"]["no_collision_free_placement"] == 1
    table = format_table({"NeRP": s}, title="Table I")
    assert "58.33 +- 8.33" in table and table.startswith("Table I")
    failures = format_failures({"NeRP": s}, title="Failures").splitlines()
    header, row = [c.strip() for c in failures[1].split("|")], failures[3].split("|")
    assert failures[0] == "Failures" and header[:3] == ["setting", "episodes", "failed"]
    counts = dict(zip(header, (c.strip() for c in row)))
    assert counts["episodes"] == "5" and counts["failed"] == "2"
    assert counts["budget_spent"] == counts["no_collision_free_placement"] == "1"
    assert all(counts[c] == "0" for c in FAILURE_CAUSES
               if c not in ("budget_spent", "no_collision_free_placement"))


def test_summary_rejects_empty():
    with pytest.raises(ValueError, match="at least one episode"):
        summarize([])
