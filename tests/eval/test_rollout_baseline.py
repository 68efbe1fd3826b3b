"""Every episode of `python -m eval.rollout --objects 5 --problems 20 --seeds 0` against the
records of that command made before the closed loop became an EpisodeBatch.

The fixture holds, per episode, its eval.loop.metrics.Episode record (less the wall-clock plan
time and the device) and its trace (objects moved, events, true positions to 0.1 mm), in
the order episodes.jsonl lists them. To record it again from a run's output directory:
`python -m tests.eval.test_rollout_baseline OUT_DIR`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

FIXTURE = Path(__file__).parent / "data" / "rollout_5obj_20problems_seed0.jsonl"
COMMAND = ["--objects", "5", "--problems", "20", "--seeds", "0"]
UNTIMED = ("plan_time_s", "device")  # what differs from run to run


def episode_records(out_dir) -> list[dict]:
    """The episodes of an eval.rollout output directory, each with its trace, in file
    order, without the fields that vary between runs."""
    from eval.loop.evaluate import load_traces

    out_dir = Path(out_dir)
    traces = load_traces(out_dir / "traces.jsonl")
    records = []
    for line in (out_dir / "episodes.jsonl").read_text().splitlines():
        record = {k: v for k, v in json.loads(line).items() if k not in UNTIMED}
        key = (record["planner"], record["num_objects"], record["seed"], record["problem_id"])
        trace = traces[key]
        records.append({**record, **{k: trace[k] for k in ("moved", "events", "positions")}})
    return records


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_rollout_episodes_equal_the_recorded_ones(tmp_path):
    from eval.loop import rollout
    from eval.loop.evaluate import evaluate

    evaluate(rollout.parse_args([*COMMAND, "--out", str(tmp_path), "--no-progress"]))
    got = episode_records(tmp_path)
    want = [json.loads(line) for line in FIXTURE.read_text().splitlines()]
    assert len(got) == len(want) == 4 * 20
    for g, w in zip(got, want):
        # positions are rounded to 0.1 mm and must match; the float errors may differ in
        # their last digits when XLA fuses the plan program differently
        floats = {k for k, v in w.items() if isinstance(v, float)}
        assert {k: v for k, v in g.items() if k not in floats} == \
            {k: v for k, v in w.items() if k not in floats}, (w["planner"], w["problem_id"])
        for k in floats:
            assert g[k] == pytest.approx(w[k], rel=1e-5, abs=1e-7), (w["planner"], k)


if __name__ == "__main__":
    FIXTURE.write_text("".join(json.dumps(r, separators=(",", ":")) + "\n"
                               for r in episode_records(sys.argv[1])))
