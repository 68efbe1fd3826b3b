"""Slow tier: the Panda on packed tables, grasping from the camera's cloud.

- a dense-8 episode of NeRP (the shipped model) carried out by the Panda (C physics);
- the planner's hand check and the executor agree on picks and placements of packed
  scenes (envs.robot.agreement).
"""

from __future__ import annotations

import json

import pytest

from envs.robot import agreement


@pytest.mark.slow
@pytest.mark.timeout(3000)
def test_dense8_episode_of_the_shipped_model_on_the_panda(tmp_path):
    from eval.loop import rollout

    result = rollout.main(["--suite", "dense", "--objects", "8", "--problems", "1",
                           "--seeds", "0", "--planners", "nerp", "--executor", "panda",
                           "--physics", "c", "--plan", "cpu", "--strips", "0",
                           "--no-progress", "--out", str(tmp_path)])
    summary = result["summary"]["nerp/8"]
    assert summary["episodes"] == 1
    episodes = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert episodes[0]["steps"] >= 1  # the Panda moved objects
    rejected = summary["rejections"]
    # the hand check keeps the planner off picks the hand cannot take
    assert rejected.get("path_blocked", 0) + rejected.get("hand_blocked", 0) <= 4, rejected


@pytest.mark.slow
@pytest.mark.timeout(3000)
def test_planner_and_executor_agree_on_packed_scenes():
    """Dense-8 problems 0-19 of seed 0 (measured: 98.75 % of picks, 98.1 % of placements,
    docs/results/hand_agreement_dense8.json): the planner never accepts what the executor
    refuses, and agrees on at least 98 % of each."""
    counts = agreement.agreement("dense", 8, 20)
    for kind in ("picks", "placements"):
        assert not any(k.startswith("planner_only") for k in counts[kind]), counts
        assert agreement.rate(counts[kind]) >= 0.98, counts
