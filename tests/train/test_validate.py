"""`python -m train.validate`: samples split by their problem's suite; flag checks."""

import numpy as np
import pytest

from envs.world import suites
from tests.cli_checks import assert_exits_with_error
from tests.train.cli_errors import assert_one_line_error, refuse_work
from train import validate


def test_samples_follow_their_problems_suite():
    names = list(suites.SUITES)
    arrays = {"problem_index": np.array([4, 7, 9]),
              "problem_suite": np.array([names.index("dense"), names.index("small"),
                                         names.index("dense")]),
              "problem_id": np.array([7, 4, 4, 9, 7, 9, 9])}
    rows = validate.split_by_suite(arrays)
    assert list(rows) == sorted(rows, key=names.index)
    for name, keep in rows.items():  # brute force
        want = [names[arrays["problem_suite"][list(arrays["problem_index"]).index(p)]] == name
                for p in arrays["problem_id"]]
        np.testing.assert_array_equal(keep, want)
    with pytest.raises(ValueError, match="problem_suite"):
        validate.split_by_suite({"problem_id": np.array([0])})


def test_bad_flags_exit_2(capsys):
    parse = lambda argv: validate.cli.parse(validate.ValidateArgs, argv, prog="validate")  # noqa: E731
    assert_exits_with_error(parse, ["--models", "nerp_jax/default_model"], capsys,
                            "is not NAME=DIRECTORY")
    assert_exits_with_error(parse, ["--eval-batch-size", "0"], capsys, "eval_batch_size")


def test_bad_paths_are_one_line_errors_before_any_work(tmp_path, capsys, monkeypatch):
    refuse_work(monkeypatch, validate)
    assert_one_line_error(validate.main, ["--models", f"a={tmp_path}"], capsys, "--models")
    assert_one_line_error(validate.main, ["--data", str(tmp_path / "none")], capsys, "--data")
