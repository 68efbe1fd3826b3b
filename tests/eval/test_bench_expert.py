"""The expert benchmark: set specs, its fixed-table generator, and one small run."""

import json

import pytest

from eval.bench import bench_expert


def test_set_specs():
    assert bench_expert.parse_set("paper:5") == ("paper", 5, None)
    assert bench_expert.parse_set("dense:8") == ("dense", 8, None)
    assert bench_expert.parse_set("table:8:0.40x0.42") == ("table", 8, (0.40, 0.42))
    for bad in ("paper", "table:5", "table:5:0.3", "shelf:12", "paper:x", "dense:8:0.4x0.4"):
        with pytest.raises(ValueError, match="is not SUITE:N"):
            bench_expert.parse_set(bad)
    with pytest.raises(ValueError, match="suite crowd has 10-16 objects"):
        bench_expert.parse_set("crowd:5")
    with pytest.raises(ValueError, match="verifier"):
        bench_expert.ExpertBench(verifier="gpu")
    with pytest.raises(ValueError, match="unknown expert"):
        bench_expert.ExpertBench(experts=("best",))


def test_fixed_table_problems_use_the_table():
    found = bench_expert.fixed_table_problems(0, 3, 4, (0.36, 0.30))
    assert len(found) == 3 and len({p.seed for p in found}) == 3
    for p in found:
        assert p.table_half_extents.tolist() == pytest.approx([0.18, 0.15])


def test_small_run_reports_every_set_and_expert(tmp_path, capsys):
    out = tmp_path / "rows.json"
    rows = bench_expert.main(["--sets", "paper:3,table:3:0.36x0.30", "--problems", "2",
                              "--no-progress", "--out", str(out)])
    assert [(r["set"], r["expert"]) for r in rows] == [
        (s, e) for s in ("paper:3", "table:3:0.36x0.30") for e in ("lookahead", "greedy")]
    paper = rows[0]
    assert paper["success"] == 1.0 and paper["steps_over_bound"] == 1.0  # sparse: optimal
    assert all(r["steps_over_bound"] is None or r["steps_over_bound"] >= 1.0 for r in rows)
    assert json.loads(out.read_text()) == rows
    assert "steps/bound" in capsys.readouterr().out
