"""eval.loop.suite_runs: run specs, the rollout command, and results files from finished
episodes."""

import dataclasses
import json

import pytest

from eval.loop import suite_runs
from eval.loop.metrics import Episode
from tests.eval.test_moves import GOALS, _episode


def test_run_specs_are_checked():
    assert suite_runs.parse_run("dense:8:nerp,random:shipped") == ("dense", 8, ("nerp", "random"),
                                                                 "shipped")
    for bad, word in (("dense:8:nerp", "want SUITE"), ("nosuch:8:nerp:shipped", "nosuch"),
                      ("dense:x:nerp:shipped", "objects"), ("dense:8:nerp:missing_dir", "model"),
                      ("dense:8:nobody:shipped", "nobody")):
        with pytest.raises(ValueError, match=word):
            suite_runs.parse_run(bad)


def test_rollout_command_names_every_setting(tmp_path):
    config = suite_runs.SuiteRunsConfig(runs=("small:3:nerp:shipped",), plan="gpu", problems=4,
                                        seeds=(0, 2), tag="x")
    assert suite_runs.run_name(config, config.runs[0]) == "suite_small3_nerp_shipped_gpu_x"
    command = suite_runs.rollout_command(config, config.runs[0], tmp_path)
    flag = lambda name: command[command.index(name) + 1]  # noqa: E731
    assert command[1:3] == ["-m", "eval.rollout"] and "--checkpoint" not in command
    assert flag("--suite") == "small" and flag("--plan") == "gpu" and flag("--problems") == "4"
    assert command[command.index("--seeds") + 1:command.index("--seeds") + 3] == ["0", "2"]


def test_a_stopped_run_is_recorded_from_its_finished_episodes(tmp_path):
    positions, moved = _episode()
    run = tmp_path / "run"
    run.mkdir()
    lines, traces = [], []
    for problem_id in (0, 1):
        episode = Episode(planner="nerp", seed=0, problem_id=problem_id, num_objects=3,
                          steps=len(moved), optimal_length=4, max_displacement_m=0.003,
                          final_error_m=0.006, plan_time_s=1.0)
        lines.append(json.dumps(dataclasses.asdict(episode)))
        traces.append(json.dumps({"planner": "nerp", "seed": 0, "problem_id": problem_id,
                                  "num_objects": 3, "moved": moved, "events": [],
                                  "positions": positions.tolist(), "goals": GOALS.tolist()}))
    (run / "episodes.jsonl").write_text("\n".join(lines) + "\n" + '{"planner": "nerp", "se')
    (run / "traces.jsonl").write_text("\n".join(traces) + "\n")
    path = suite_runs.record_run(run, "suite_test", ["python", "-m", "eval.rollout"], "2-core CPU",
                                 "a note", tmp_path / "docs", commit="abc1234")
    data = json.loads(path.read_text())
    assert data["commit"] == "abc1234" and data["device"] == "2-core CPU"
    setting = data["summary"]["nerp/3"]
    assert setting["episodes"] == 2 and setting["moves"]["moves"] == 14
    assert setting["moves"]["pending_goal"] == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "episodes.jsonl").write_text("")
    (empty / "traces.jsonl").write_text("")
    with pytest.raises(ValueError, match="no finished episode"):
        suite_runs.record_run(empty, "x", ["python"], "cpu", "", tmp_path / "docs", "abc")
