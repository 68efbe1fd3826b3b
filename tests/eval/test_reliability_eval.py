"""Evaluation reliability: physics blow-ups are failed episodes and the run goes on; an
interrupted run leaves a valid partial episodes.jsonl and continues where it stopped.

Blow-ups are injected by wrapping the physics settle (`envs.physics.settle.settle_placements`):
chosen problems get a NaN state or objects off the table on every placement. The NeRP
runs use the tiny model and the settings of tests/eval/test_closed_loop.py, so their
planner compiles once per test process.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from envs.physics import settle
from envs.world import suites
from eval.loop import closed_loop, evaluate as evaluate_lib
from eval.loop.loop_config import ClosedLoopConfig
from eval.loop.evaluate import EvalConfig, evaluate
from eval.loop.metrics import FAILURE_CAUSES
from nerp_jax import checkpoint
from tests.train import synthetic

REPO = Path(__file__).resolve().parents[2]
NAN, FELL = settle.REASON_NAMES.index("nan"), settle.REASON_NAMES.index("fell_off_table")


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "tiny"
    checkpoint.save_model(path, synthetic.tiny_params(), synthetic.TINY_MODEL)
    return str(path)


def _config(out_dir, planners, problems=2, **kwargs) -> EvalConfig:
    return EvalConfig(object_counts=(3,), planners=planners, problems=problems, seeds=(0,),
                      n_rollouts=2, num_candidates=4, out_dir=str(out_dir), strips=0,
                      progress=False, loop=ClosedLoopConfig(plan_batch=2), **kwargs)


def _read_episodes(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture
def blow_ups(monkeypatch):
    """Makes every placement of problem 0 blow up (NaN state) and every placement of
    problem 1 fall off the table; problems are told apart by their start positions."""
    real, real_scenes = settle.settle_placements, settle.settle_scenes
    starts = {}  # problem index -> start positions

    def tamper(out, positions, current_positions):
        here = np.asarray(current_positions if current_positions is not None else positions[0])
        for index, reason in ((0, NAN), (1, FELL)):
            if index in starts and np.allclose(here, starts[index]):
                bad = np.asarray(out.positions).copy()
                bad[:] = np.nan if reason == NAN else bad
                if reason == FELL:
                    bad[:, :, 2] -= 1.0
                return settle.SettleResult(
                    positions=jnp.asarray(bad), valid=jnp.zeros(len(bad), bool),
                    reason=jnp.full(len(bad), reason, jnp.int32),
                    **{f.name: getattr(out, f.name) for f in dataclasses.fields(out)
                       if f.name not in ("positions", "valid", "reason")})
        return out

    def broken(scene, positions, config, moved=None, current_positions=None, **where):
        out = real(scene, positions, config, moved=moved, current_positions=current_positions,
                   **where)
        return tamper(out, positions, current_positions)

    def broken_scenes(scenes, positions, config, moved=None, current_positions=None, *where):
        outs = real_scenes(scenes, positions, config, moved, current_positions, *where)
        current = [None] * len(outs) if current_positions is None else current_positions
        return [tamper(o, p, c) for o, p, c in zip(outs, positions, current)]

    for index, problem in enumerate(suites.make_problems(0, 2, 3)):
        starts[index] = np.asarray(problem.start_pos)
    monkeypatch.setattr(settle, "settle_placements", broken)
    monkeypatch.setattr(settle, "settle_scenes", broken_scenes)
    return starts


@pytest.mark.timeout(600)
@pytest.mark.parametrize("planner", ["expert", "nerp"])
def test_physics_blow_ups_are_failed_episodes_and_the_run_goes_on(blow_ups, tiny_model,
                                                                   tmp_path, planner):
    config = _config(tmp_path, (planner,), problems=3, checkpoint=tiny_model)
    result = evaluate(config)
    episodes = _read_episodes(tmp_path / "episodes.jsonl")
    assert sorted(e["problem_id"] for e in episodes) == [0, 1, 2]  # every episode finished
    by_id = {e["problem_id"]: e for e in episodes}
    for index in (0, 1):  # blown up at every placement: nothing ever moved
        e = by_id[index]
        assert e["failure"] == "physics_invalid_placement" and e["steps"] == 0, e
        assert np.isfinite(e["max_displacement_m"]) and e["max_displacement_m"] > 0.005
    assert by_id[2]["failure"] is None or by_id[2]["failure"] in FAILURE_CAUSES
    summary = result["summary"][f"{planner}/3"]
    assert summary["failures"]["physics_invalid_placement"] >= 2, summary
    assert json.loads((tmp_path / "summary.json").read_text())["summary"][f"{planner}/3"]


@pytest.mark.timeout(600)
def test_blow_up_cause_is_recorded_in_the_episode(blow_ups, tiny_model, tmp_path):
    evaluate(_config(tmp_path, ("nerp",), problems=2, checkpoint=tiny_model))
    by_id = {e["problem_id"]: json.dumps(e) for e in _read_episodes(tmp_path / "episodes.jsonl")}
    assert "nan" in by_id[0] and "fell_off_table" in by_id[1]


# ----------------------------------------------------------------- interrupted runs
def _comparable(episodes):
    """Episodes without their wall-clock planning time, in problem order."""
    return sorted((dict(e, plan_time_s=None) for e in episodes), key=lambda e: e["problem_id"])


@pytest.fixture(scope="module")
def expert_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_reference")
    evaluate(_config(out, ("expert",), problems=3, chunk=1))
    return _comparable(_read_episodes(out / "episodes.jsonl"))


@pytest.mark.timeout(600)
def test_interrupted_run_keeps_a_valid_file_and_continues(expert_reference, tmp_path,
                                                         monkeypatch):
    """Interrupted after the first chunk: the file holds that chunk; the rerun plans only
    the remaining problems and ends with the uninterrupted run's episodes."""
    real = closed_loop.run_expert
    calls = []

    def interrupted_at_second_chunk(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("simulated interruption")
        return real(*args, **kwargs)

    monkeypatch.setattr(closed_loop, "run_expert", interrupted_at_second_chunk)
    config = _config(tmp_path, ("expert",), problems=3, chunk=1)
    with pytest.raises(KeyboardInterrupt):
        evaluate(config)
    partial = _read_episodes(tmp_path / "episodes.jsonl")  # every line parses
    assert _comparable(partial) == expert_reference[:1]
    counted = []
    monkeypatch.setattr(closed_loop, "run_expert",
                        lambda *a, **k: counted.append(1) or real(*a, **k))
    evaluate(config)
    assert len(counted) == 2  # problems 1 and 2 only
    assert _comparable(_read_episodes(tmp_path / "episodes.jsonl")) == expert_reference


@pytest.mark.timeout(600)
def test_sigkilled_run_continues_where_it_stopped(expert_reference, tmp_path):
    """`python -m eval.rollout` killed with SIGKILL after its first appended episode."""
    out = tmp_path / "killed"
    argv = ["--planners", "expert", "--objects", "3", "--problems", "3", "--seeds", "0",
            "--chunk", "1", "--plan-batch", "2", "--strips", "0", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "eval.rollout", *argv], cwd=REPO,
                            env=dict(os.environ, PYTHONPATH=str(REPO)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    path = out / "episodes.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if path.is_file() and path.read_text().count("\n") >= 1:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read()[-3000:]
    partial = _read_episodes(path)
    assert 1 <= len(partial) < 3
    assert _comparable(partial) == expert_reference[: len(partial)]
    evaluate(_config(out, ("expert",), problems=3, chunk=1))
    assert _comparable(_read_episodes(path)) == expert_reference


@pytest.mark.timeout(600)
def test_run_killed_mid_line_continues_without_losing_an_episode(expert_reference, tmp_path):
    path = tmp_path / "episodes.jsonl"
    first = json.dumps(dict(expert_reference[0], plan_time_s=0.1))
    path.write_text(first + "\n" + first[: len(first) // 2])  # killed inside the 2nd line
    assert [e.problem_id for e in evaluate_lib._done_settings(path)[("expert", 3, 0)]] == [0]
    evaluate(_config(tmp_path, ("expert",), problems=3, chunk=1))
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    parsed = []
    for line in lines:
        try:
            parsed.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    assert _comparable(parsed) == expert_reference


@pytest.mark.timeout(600)
def test_problem_shards_concatenate_to_the_whole_run(tiny_model, tmp_path):
    """Problems 0 and 1 run as two shards (`first_problem`) in their own directories give
    the episodes of one run over both, planner keys included, whatever the chunk."""
    whole = tmp_path / "whole"
    evaluate(_config(whole, ("nerp",), problems=2, chunk=1, checkpoint=tiny_model))
    shards = []
    for first in (0, 1):
        out = tmp_path / f"shard{first}"
        evaluate(_config(out, ("nerp",), problems=1, chunk=1, first_problem=first,
                         checkpoint=tiny_model))
        shards += _read_episodes(out / "episodes.jsonl")
    assert [e["problem_id"] for e in shards] == [0, 1]
    assert _comparable(shards) == _comparable(_read_episodes(whole / "episodes.jsonl"))
    offset = tmp_path / "offset"  # a shard that starts inside a chunk of the whole run
    evaluate(_config(offset, ("nerp",), problems=1, chunk=2, first_problem=1,
                     checkpoint=tiny_model))
    assert _comparable(_read_episodes(offset / "episodes.jsonl")) == _comparable(shards[1:])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_settle_threads_do_not_change_the_episodes(tiny_model, tmp_path):
    """One plan call's settles on 1 or 3 threads: the same episodes and traces."""
    runs = {}
    for threads in (1, 3):
        out = tmp_path / f"threads{threads}"
        config = _config(out, ("nerp",), problems=3, chunk=3, checkpoint=tiny_model)
        evaluate(dataclasses.replace(config, loop=dataclasses.replace(
            config.loop, plan_batch=3, settle_threads=threads)))
        runs[threads] = (_read_episodes(out / "episodes.jsonl"),
                         (out / "traces.jsonl").read_text())
    assert sum(e["steps"] for e in runs[1][0]) > 0
    assert _comparable(runs[1][0]) == _comparable(runs[3][0])
    assert runs[1][1] == runs[3][1]
    with pytest.raises(ValueError, match="settle_threads"):
        ClosedLoopConfig(settle_threads=0)


def test_episodes_of_another_split_are_not_resumed(expert_reference, tmp_path):
    """A train-split run refuses a directory that holds test-split episodes (it would
    otherwise count them as its own finished problems)."""
    from eval.loop.rollout import parse_args

    assert all(e["split"] == "test" for e in expert_reference)
    (tmp_path / "episodes.jsonl").write_text(json.dumps(expert_reference[0]) + "\n")
    with pytest.raises(ValueError, match="'train' split"):
        evaluate(_config(tmp_path, ("expert",), problems=1, chunk=1, split="train"))
    assert parse_args(["--split", "train"]).output_dir() == "results/eval_train"
    assert parse_args(["--split", "train", "--executor", "panda"]).output_dir() == \
        "results/eval_panda_train"


@pytest.mark.timeout(600)
def test_traces_file_replays_each_episode(tmp_path):
    """traces.jsonl holds, per episode, the moved objects and the true positions after each
    step: as many moves as steps, and the last positions give the episode's final error."""
    evaluate(_config(tmp_path, ("expert",), problems=2, chunk=1))
    episodes = _read_episodes(tmp_path / "episodes.jsonl")
    with open(tmp_path / "traces.jsonl", "a") as f:
        f.write('{"planner": "expert", "cut')  # an interrupted last line is skipped
    traces = evaluate_lib.load_traces(tmp_path / "traces.jsonl")
    assert len(traces) == len(episodes) == 2
    for e in episodes:
        t = traces[(e["planner"], e["num_objects"], e["seed"], e["problem_id"])]
        assert len(t["moved"]) == e["steps"] and len(t["positions"]) == e["steps"] + 1
        problem = suites.make_problems(0, 1, 3, first=e["problem_id"])[0]
        np.testing.assert_allclose(t["positions"][0], problem.start_pos, atol=1e-4)
        final = np.linalg.norm(np.asarray(t["positions"][-1]) - problem.goal_pos, axis=1)
        assert final.max() == pytest.approx(e["max_displacement_m"], abs=2e-4)
