"""`--suite` on eval.rollout and train.data demos: the suite picks the problems and the
object counts it allows."""

import pytest

from eval.loop import rollout
from tests.cli_checks import assert_exits_with_error
from train.data import demos as data_lib
from train.data import jobs


def test_rollout_suite_flag(capsys):
    config = rollout.parse_args(["--suite", "dense", "--objects", "8"])
    assert config.suite == "dense" and config.output_dir() == "results/eval_dense"
    assert rollout.parse_args([]).suite == "paper"
    assert rollout.parse_args([]).output_dir() == "results/eval"
    assert rollout.parse_args(["--suite", "crowd", "--objects", "16"]).object_counts == (16,)
    parse = rollout.parse_args
    assert_exits_with_error(parse, ["--suite", "small"], capsys, "2..3 (suite 'small')")
    assert_exits_with_error(parse, ["--suite", "nope"], capsys, "unknown suite 'nope'")


def test_demos_suite_flag():
    job = jobs.parse_args(["demos", "--out", "d", "--suite", "small", "--objects", "3",
                           "--min-objects", "2"])
    assert job.config.suite == "small" and job.config.objects_of(1) == 3
    with pytest.raises(ValueError, match="suite 'dense' has 5..10"):
        data_lib.DemoConfig(suite="dense", num_objects=12)
    with pytest.raises(ValueError, match="unknown suite"):
        data_lib.DemoConfig(suite="nope")


def test_lookalike_suite_matches_copies_interchangeably():
    """The lookalike suite's planners treat copies as interchangeable; others keep strict
    identities unless the flag says otherwise."""
    from eval.loop.evaluate import LOOKALIKE_TOLERANCE, EvalConfig, plan_config
    from nerp_jax.models import ModelConfig

    model = ModelConfig()
    assert plan_config(EvalConfig(suite="lookalike", object_counts=(6,)), model,
                       6).rules.lookalike_tolerance == LOOKALIKE_TOLERANCE
    assert plan_config(EvalConfig(), model, 8).rules.lookalike_tolerance == 0.0
    assert plan_config(EvalConfig(lookalike_tolerance=0.2), model,
                       8).rules.lookalike_tolerance == 0.2
    with pytest.raises(ValueError, match="lookalike_tolerance"):
        plan_config(EvalConfig(lookalike_tolerance=-1.0), model, 8)
