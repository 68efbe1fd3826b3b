"""eval.bench_all: the card's parts run in processes of their own within the budget, and
every part ends as a whole JSON file that eval.report renders: ok, failed (with its
error), timed out (with its rows) or skipped."""

from __future__ import annotations

import json
import stat

import pytest

from envs import cli
from eval.bench import bench_all, card_files, card_parts, pytest_counts
from eval.reports import report, report_tables, results_files
from tests.cli_checks import (assert_exits_with_error, assert_help_lists_every_field,
                              assert_one_line_error)


def _parse(argv):
    return cli.parse(bench_all.CardConfig, argv, prog="python -m eval.bench_all")


def test_flags_defaults_and_bad_part_names(capsys, monkeypatch):
    assert _parse([]) == bench_all.CardConfig()
    assert _parse(["--parts", "settle,plan", "--budget-s", "60"]).parts == ("settle", "plan")
    assert_help_lists_every_field(_parse, bench_all.CardConfig(), capsys, monkeypatch)
    assert_exits_with_error(bench_all.main, ["--parts", "plan,sttle"], capsys,
                            "unknown parts 'sttle'; the parts are plan, settle, demos")
    assert_exits_with_error(bench_all.main, ["--parts", "plan,plan"], capsys, "at most once")
    assert_exits_with_error(bench_all.main, ["--smoke", "--full"], capsys, "exclude each other")
    assert_exits_with_error(bench_all.main, ["--budget-s", "0"], capsys, "--budget-s")
    config = bench_all.CardConfig(settle_batches=(7,))
    assert bench_all.config_from_json(bench_all.config_to_json(config)) == config
    assert config.sized(True).settle_batches == bench_all.SMOKE_SIZES["settle_batches"]


@pytest.mark.parametrize("main, argv, flag", [
    (bench_all.main, ["--budget-s", "0"], "--budget-s"),
    (bench_all.main, ["--mem-fraction", "2"], "--mem-fraction"),
    (bench_all.main, ["--out", __file__], "--out"),
    (card_parts.main, ["--part", "nosuch", "--config", "{}", "--out", "x.json"], "--part"),
])
def test_a_bad_flag_is_one_line_naming_it_and_status_2(main, argv, flag, capsys):
    assert_one_line_error(main, argv, capsys, flag)


def test_limits_share_what_is_left():
    shares = bench_all.SHARES["full"]
    need, limit = bench_all.plan_limits(540.0, bench_all.PARTS, "full")
    assert need == 60 and limit == pytest.approx(540 * shares["plan"] / sum(shares.values()))
    assert bench_all.plan_limits(540.0, ("gpu_tests",), "full")[1] == 540 - bench_all.STOP_GRACE_S
    need, limit = bench_all.plan_limits(70.0, ("settle", "demos"), "full")
    assert limit == need == 60  # its minimum, though its share is less
    need, limit = bench_all.plan_limits(20.0, ("settle",), "full")
    assert limit < need  # skipped


def test_settle_rows_run_batch_by_batch_plain_mjx_last():
    order = card_parts.settle_order(("c", "mjx_merged", "mjx"), (1024, 4096))
    assert order == [("c", 1024), ("mjx_merged", 1024), ("c", 4096), ("mjx_merged", 4096),
                     ("mjx", 1024), ("mjx", 4096)]
    assert card_parts.settle_order(("mjx", "c"), (8,)) == [("c", 8), ("mjx", 8)]


def test_settle_part_compares_every_mjx_row_with_c(tmp_path, monkeypatch):
    """The settle part's MJX path with bench_settle.bench faked (no MJX compile): what each
    row runs, and the agreement cells, filled in once C's row of the batch exists."""
    import numpy as np

    from eval.bench import bench_settle

    calls = []

    def fake_bench(scenes, config, batch, seed):
        calls.append((config.backend, config.merge_mesh_pairs, config.max_geom_pairs, batch))
        reasons = np.zeros(batch, int)
        reasons[0] = config.backend == "mjx" and not config.merge_mesh_pairs  # one differs
        return {"first_s": 2.0, "compile_s": 1.0, "run_s": 1.0, "next_scene_s": 1.0,
                "per_s": float(batch), "steps_per_s": 0.0, "valid": 1.0, "reasons": reasons,
                "why": "-"}

    monkeypatch.setattr(bench_settle, "bench", fake_bench)
    config = bench_all.CardConfig(settle_objects=2, settle_batches=(4, 8), settle_steps=2)
    path = tmp_path / "card_settle.json"
    job = card_parts.PartJob(part="settle", config=bench_all.config_to_json(config),
                             out=str(path), accelerator=True)
    assert card_parts.run_job(job) == 0
    assert calls == [("c", False, -1, 4), ("mjx", True, 8, 4), ("c", False, -1, 8),
                     ("mjx", True, 8, 8), ("mjx", False, -1, 4), ("mjx", False, -1, 8)]
    data = json.loads(path.read_text())
    assert data["status"] == "ok"
    assert [r[-1] for r in data["rows"]] == ["", "100.0 %", "", "100.0 %", "75.0 %", "87.5 %"]
    assert data["records"][-1]["same_as_c"] == 0.875


def test_write_json_is_whole_and_plain(tmp_path):
    path = tmp_path / "card_x.json"
    card_files.write_json(path, {"a": float("nan"), "b": (1, 2)})
    assert json.loads(path.read_text()) == {"a": None, "b": [1, 2]}
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_pytest_summary_and_progress_are_parsed():
    done = pytest_counts.parse_pytest(["..F.s [100%]", "FAILED tests/a.py::test_b - boom",
                                    "3 passed, 1 failed, 1 skipped, 520 deselected in 12.5s"])
    assert (done["passed"], done["failed"], done["skipped"], done["deselected"]) == (3, 1, 1, 520)
    assert done["finished"] and done["seconds"] == 12.5
    assert done["failed_tests"] == ["tests/a.py::test_b"]
    cut = pytest_counts.parse_pytest(["....F.   [ 30%]", "..E"])
    assert not cut["finished"] and (cut["passed"], cut["failed"], cut["errors"]) == (7, 1, 1)


def _fake_python(tmp_path, monkeypatch, body: str):
    """Makes the part processes run `body` (a shell script) instead of Python."""
    fake = tmp_path / "fake_python"
    fake.write_text("#!/bin/sh\n" + body + "\n")
    fake.chmod(0o755)
    monkeypatch.setattr(bench_all.sys, "executable", str(fake))


def _run_fake_part(tmp_path, limit_s: float):
    path = tmp_path / "card_settle.json"
    meta = {"measured_on": "2026-01-01", "device": "test", "command": "test"}
    outcome = bench_all.run_part("settle", bench_all.CardConfig(), path, meta, False, limit_s,
                                 {"PATH": "/usr/bin:/bin"})
    return outcome, results_files.load_result(path)


def test_a_crashed_part_is_failed_with_its_error(tmp_path, monkeypatch):
    _fake_python(tmp_path, monkeypatch, "echo 'XlaRuntimeError: RESOURCE_EXHAUSTED: Out of "
                                        "memory allocating 27 GiB' >&2; kill -9 $$")
    outcome, result = _run_fake_part(tmp_path, 30.0)
    assert outcome.status == "failed" and "SIGKILL" in outcome.detail
    assert result.data["status"] == "failed" and "RESOURCE_EXHAUSTED" in result.data["error"]
    assert result.data["rows"] == [["settle", "failed", outcome.detail]]


def test_a_hung_part_is_stopped_at_its_limit_keeping_its_rows(tmp_path, monkeypatch):
    rows = json.dumps({"columns": ["a"], "rows": [["1"]], "status": "running"})
    _fake_python(tmp_path, monkeypatch, f"echo '{rows}' > {tmp_path}/card_settle.json; sleep 60")
    outcome, result = _run_fake_part(tmp_path, 1.0)
    assert outcome.status == "timed out" and outcome.seconds < 10
    assert result.data["status"] == "timed out" and result.data["rows"] == [["1"]]
    assert "after 1 row" in result.data["error"]


@pytest.mark.slow  # two real smoke runs in subprocesses
def test_smoke_run_writes_ok_failed_and_skipped_parts(tmp_path, capsys):
    """Two cheap runs: a part that works beside one given a bad argument, then a budget
    too small for any part."""
    out = tmp_path / "card"
    code = bench_all.main(["--smoke", "--parts", "gpu_tests,settle", "--budget-s", "120",
                           "--tests-args", "tests/no_such_file.py", "--out", str(out)])
    assert code == 1  # a part failed
    files = results_files.load_results(out)
    assert sorted(files) == ["bench_all_run", "card_gpu_tests", "card_settle"]
    assert all(f.kind == "table" and f.device != results_files.NOT_RECORDED for f in files.values())
    tests, settle = files["card_gpu_tests"].data, files["card_settle"].data
    assert tests["status"] == "failed" and "no_such_file.py" in tests["error"]
    assert settle["status"] == "ok" and settle["size"] == "smoke"
    assert [(r[0].split(",")[0], r[1]) for r in settle["rows"]] == [
        ("C MuJoCo", "4"), ("MJX", "4"), ("C MuJoCo", "8"), ("MJX", "8"), ("MJX", "4"),
        ("MJX", "8")]
    assert float(settle["rows"][0][4]) > 0  # placements/s
    assert settle["rows"][1][2].startswith("not run")  # MJX on a CPU
    index = files["bench_all_run"].data
    assert [r[:2] for r in index["rows"]] == [["gpu_tests", "failed"], ["settle", "ok"]]
    assert "Part failed: RuntimeError: pytest exited with 4" in \
        report_tables.CardTable("card_gpu_tests").render(files)
    assert "| C MuJoCo, " in report_tables.CardTable("card_settle").render(files)
    summary = report.BLOCKS["card"].render(files)
    assert summary.startswith("Card: **no GPU (2-core CPU)**")
    assert "| settle | ok |" in summary and "| plan | not measured |" in summary

    code = bench_all.main(["--smoke", "--parts", "demos,closed_loop", "--budget-s", "5",
                           "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "demos: skipped" in printed and "skipped parts: demos, closed_loop" in printed
    files = results_files.load_results(out)
    for part in ("demos", "closed_loop"):
        data = files[f"card_{part}"].data
        assert data["status"] == "skipped" and data["rows"][0][:2] == [part, "skipped"]
    assert [r[1] for r in files["bench_all_run"].data["rows"]] == ["skipped", "skipped"]
    assert "| demos | skipped |" in report.BLOCKS["card"].render(files)
    assert not list(out.glob(".*.tmp"))
    assert "Not measured yet" in report_tables.CardTable("card_plan").render(files)


def test_plan_presets_are_the_planners():
    """bench_all spells out the presets (it never imports jax); they are nerp_jax's."""
    from nerp_jax.config import PRESETS, PlanConfig
    assert bench_all.PLAN_PRESETS == PRESETS
    assert all(callable(getattr(PlanConfig, name)) for name in PRESETS)
