"""The whole closed loop on tiny problems: every planner, JSON, tables and plan strips."""

import dataclasses
import json

import pytest

from eval import closed_loop
from eval.evaluate import EvalConfig, evaluate
from eval.metrics import FAILURE_CAUSES
from nerp_jax import checkpoint
from train import synthetic


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "tiny"
    checkpoint.save_model(path, synthetic.tiny_params(), synthetic.TINY_MODEL)
    return str(path)


@pytest.mark.timeout(600)
def test_every_planner_runs_the_loop_and_writes_results(tiny_model, tmp_path):
    config = EvalConfig(object_counts=(3,), planners=closed_loop.PLANNERS, problems=2,
                        seeds=(0,), checkpoint=tiny_model, n_rollouts=2, num_candidates=4,
                        out_dir=str(tmp_path), strips=1, progress=False,
                        loop=closed_loop.LoopConfig(plan_batch=2))
    result = evaluate(config)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    episodes = [json.loads(line) for line in lines]
    assert len(episodes) == 2 * len(closed_loop.PLANNERS)
    for e in episodes:
        assert e["num_objects"] == 3 and e["optimal_length"] == 4  # derangement of 3: 3 + 1
        assert 0 <= e["steps"] <= 2 * 3
        assert e["failure"] is None or e["failure"] in FAILURE_CAUSES
        assert (e["failure"] is None) == (e["max_displacement_m"] <= 0.005)
    expert = [e for e in episodes if e["planner"] == "expert"]
    assert all(e["failure"] is None and e["steps"] == 4 for e in expert)  # optimal
    summary = json.loads((tmp_path / "summary.json").read_text())["summary"]
    assert summary["expert/3"]["success_rate_5mm"][0] == 100.0
    assert "Model-based expert" in result["tables"] and "w/o Dropout" in result["tables"]
    assert (tmp_path / "strip_expert_3obj_0.png").stat().st_size > 1000
    # A rerun finds every setting finished and re-plans nothing.
    again = evaluate(config)
    assert again["summary"] == result["summary"]
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == len(lines)


def test_config_rejects_bad_settings():
    with pytest.raises(ValueError, match="unknown planners"):
        EvalConfig(planners=("nerp", "oracle"))
    with pytest.raises(ValueError, match="object counts"):
        EvalConfig(object_counts=(1,))


def test_chunked_run_resumes_where_it_stopped(tmp_path):
    config = EvalConfig(object_counts=(3,), planners=("expert",), problems=3, seeds=(1,),
                        chunk=2, out_dir=str(tmp_path / "full"), strips=0, progress=False)
    full = evaluate(config)
    lines = (tmp_path / "full" / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(line)["problem_id"] for line in lines] == [0, 1, 2]
    # Interrupted after the first chunk, with a line cut short and a duplicated episode.
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "episodes.jsonl").write_text("\n".join([lines[0], lines[1], lines[0],
                                                   lines[2][:20]]) + "\n")
    resumed = evaluate(dataclasses.replace(config, out_dir=str(cut)))
    ids = [json.loads(line)["problem_id"] for line in
           (cut / "episodes.jsonl").read_text().splitlines()[4:]]
    assert ids == [2]  # only the unfinished chunk's problem was run again
    timeless = lambda r: {k: v for k, v in r["summary"]["expert/3"].items()  # noqa: E731
                          if k != "plan_time_per_step_s"}
    assert timeless(resumed) == timeless(full)
