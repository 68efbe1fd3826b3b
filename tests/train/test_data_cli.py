"""`python -m train.data`: one subcommand per dataset kind, defaults from the job dataclasses."""

from __future__ import annotations

import json

import pytest

from tests.cli_checks import assert_exits_with_error, assert_help_lists_every_field
from tests.train.cli_errors import assert_one_line_error, refuse_work
from train.data import jobs as data_jobs
from train.data.jobs import CollisionJob, DemosJob, ProblemPairsJob

JOBS = {"demos": DemosJob, "collision": CollisionJob, "problem_pairs": ProblemPairsJob}


@pytest.mark.parametrize("name", sorted(JOBS))
def test_no_flags_give_the_dataclass_defaults(name):
    assert data_jobs.parse_args([name, "--out", "d"]) == JOBS[name](out="d")


@pytest.mark.parametrize("name", sorted(JOBS))
def test_help_lists_every_field(name, capsys, monkeypatch):
    job = JOBS[name](out="d")
    text = assert_help_lists_every_field(
        lambda argv: data_jobs.main(argv), job.config, capsys, monkeypatch, argv=[name])
    for flag in ("--out", "--workers", "--no-progress", "--per-shard"):
        assert flag in text


def test_flags_reach_the_generator_config():
    job = data_jobs.parse_args(["demos", "--out", "d", "--objects", "3", "--split", "test",
                                "--settle.max-steps", "50", "--no-progress"])
    assert job.config.num_objects == 3 and job.config.split == "test"
    assert job.config.settle.max_steps == 50 and not job.progress


def test_bad_flags_are_rejected(capsys):
    assert_exits_with_error(data_jobs.parse_args, ["demos", "--out", "d", "--kind", "demos"],
                            capsys, "--kind")
    assert_exits_with_error(data_jobs.parse_args, ["demos"], capsys, "--out")
    assert_exits_with_error(data_jobs.parse_args, ["pictures", "--out", "d"], capsys,
                            "pictures")
    assert_exits_with_error(data_jobs.parse_args, ["demos", "--out", "d", "--objects", "x"],
                            capsys, "--objects")


@pytest.mark.parametrize("argv, flag", [
    (["demos", "--out", "d", "--workers", "0"], "--workers"),
    (["demos", "--out", "d", "--num-problems", "0"], "--num-problems"),
    (["collision", "--out", "d", "--per-shard", "0"], "--per-shard"),
    (["problem_pairs", "--out", "d", "--num-problems", "-1"], "--num-problems")])
def test_bad_counts_are_one_line_errors_before_any_work(argv, flag, capsys, monkeypatch):
    refuse_work(monkeypatch, data_jobs)
    assert_one_line_error(data_jobs.main, argv, capsys, flag)


def test_an_out_that_is_a_file_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    refuse_work(monkeypatch, data_jobs)
    (tmp_path / "f").write_text("")
    assert_one_line_error(data_jobs.main, ["collision", "--out", str(tmp_path / "f")], capsys,
                          "--out")


def test_an_out_with_other_settings_is_a_one_line_error(tmp_path, capsys):
    """A dataset directory made with other settings is refused before any shard is made,
    naming the setting that differs."""
    out = tmp_path / "pairs"
    out.mkdir()
    (out / "meta.json").write_text(json.dumps({"format_version": 1, "kind": "collision",
                                               "split": "train", "config": {"seed": -7}}))
    assert_one_line_error(data_jobs.main, ["collision", "--out", str(out), "--num-pairs", "2"],
                          capsys, "config.seed: -7 -> 0")
    assert sorted(p.name for p in out.iterdir()) == ["meta.json"]
