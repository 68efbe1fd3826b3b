"""`python -m train.main`: flags, --help, an end-to-end tiny run, resume and config checks."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

import nerp_jax
from nerp_jax import checkpoint
from train import checkpoint as train_checkpoint
from tests.cli_checks import assert_exits_with_error, assert_help_lists_every_field
from tests.train.cli_errors import assert_one_line_error, refuse_work
from train import config as config_lib
from train import main
from tests.train import synthetic
from train.config import TrainConfig


def test_no_flags_give_the_dataclass_defaults():
    assert config_lib.parse_args([]) == TrainConfig()


def test_help_lists_every_flag_with_its_comment(capsys, monkeypatch):
    text = assert_help_lists_every_field(main.main, TrainConfig(), capsys, monkeypatch)
    assert text.startswith("usage: python -m train.main")
    assert "passes over the training split (default: 50)" in text
    assert "Adagrad's initial squared-gradient sum (default: 0.0)" in text
    assert "width of z and of the heads' first layer" in text  # ModelConfig's own comment


def test_flags_override_nested_fields():
    config = config_lib.parse_args(["--core.epochs", "3", "--model.hidden", "64",
                                    "--no-progress", "--tasks", "core",
                                    "--model.sa1-widths", "8", "16", "--loss.goal_tolerance",
                                    "0.004", "--data.data-dir", "d"])
    assert config.core.epochs == 3 and config.collision.epochs == TrainConfig().collision.epochs
    assert config.model.hidden == 64 and config.model.sa1_widths == (8, 16)
    assert config.progress is False and config.tasks == ("core",)
    assert config.loss.goal_tolerance == 0.004 and config.data.data_dir == "d"
    assert config_lib.parse_args(["--tasks", "collision,core"]).tasks == ("collision", "core")
    assert config_lib.from_dict(TrainConfig, config_lib.to_dict(config)) == config


def test_bad_flags_are_rejected(capsys):
    parse = config_lib.parse_args
    assert_exits_with_error(parse, ["--core.batch_size", "0"], capsys,
                            "core.batch_size must be >= 1")
    assert_exits_with_error(parse, ["--loss.perturb-min", "0.001"], capsys, "perturb_min")
    assert_exits_with_error(parse, ["--tasks", "core,planner"], capsys, "tasks")
    assert_exits_with_error(parse, ["--data.physics", "gpu"], capsys, "data.physics")
    assert_exits_with_error(parse, ["--core.epochs", "many"], capsys, "--core.epochs")
    assert_exits_with_error(parse, ["--epochs", "3"], capsys, "--epochs")
    with pytest.raises(ValueError, match="no fields"):
        config_lib.from_dict(TrainConfig, {"epochs": 3})


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("main")
    synthetic.write_tiny_datasets(str(root / "data"))
    config = synthetic.tiny_train_config(str(root / "run"), str(root / "data"), epochs=3)
    return config, main.run(config)


@pytest.mark.slow
def test_run_trains_both_tasks_and_exports_the_best(finished_run):
    config, summary = finished_run
    run_dir = Path(config.run_dir)
    assert config_lib.load_json(run_dir / main.CONFIG_FILE) == config
    assert json.loads((run_dir / main.SUMMARY_FILE).read_text()) == json.loads(
        json.dumps(summary))
    for name in ("core", "collision"):
        task = summary["tasks"][name]
        assert task["trained_in_this_call"] and task["best_step"] is not None
        assert (run_dir / name / "metrics.jsonl").is_file()
        assert (run_dir / name / "curves.png").is_file()
        assert (run_dir / name / checkpoint.MODEL_CONFIG_FILE).is_file()
    assert set(summary["tasks"]["core"]["best_metrics"]) >= {
        "selection_accuracy", "delta_l2_goal", "goal_auc"}
    params, model_config = checkpoint.load_model(run_dir / main.MODEL_DIR, config.model)
    assert model_config == config.model
    best = train_checkpoint.TrainCheckpointer(run_dir / "core", config.model).restore_best(
        params["core"])
    assert config.export_dtype == "bfloat16"  # the export is the best params, rounded
    for a, b in zip(jax.tree_util.tree_leaves(params["core"]), jax.tree_util.tree_leaves(best)):
        rounded = np.asarray(jax.numpy.asarray(b, jax.numpy.bfloat16), np.float32)
        np.testing.assert_array_equal(np.asarray(a), rounded)


def test_rerun_resumes_and_changed_config_is_refused(finished_run):
    config, summary = finished_run
    again = main.run(dataclasses.replace(config, tasks=("core",)))  # nothing left to train
    assert again["tasks"]["core"]["best_step"] == summary["tasks"]["core"]["best_step"]
    assert again["tasks"]["core"]["first_epoch_seconds"] is None
    assert again["tasks"]["collision"] == {"trained_in_this_call": False,
                                           "has_trained_params": True}
    changed = dataclasses.replace(config, seed=1,
                                  optim=dataclasses.replace(config.optim, learning_rate=0.1))
    with pytest.raises(ValueError, match=r"learning_rate: 0.03 != 0.1.*seed: 0 != 1"):
        main.run(changed)
    with pytest.raises(ValueError, match="no complete dataset"):
        main.run(dataclasses.replace(config, run_dir=config.run_dir + "_new",
                                     data=dataclasses.replace(config.data, data_dir="missing")))


@pytest.mark.slow
def test_collision_is_also_validated_on_planner_queries(finished_run, tmp_path):
    config, _ = finished_run
    data = dataclasses.replace(config.data, generate_if_missing=True, collision_query_problems=2,
                               num_objects=3)
    run = dataclasses.replace(config, run_dir=str(tmp_path / "run"), tasks=("collision",),
                              data=data, collision=dataclasses.replace(config.collision, epochs=1))
    summary = main.run(run)  # the synthetic sets exist; only the query pairs are generated
    queries = Path(config.data.data_dir) / "collision_queries_test"
    pairs = len(main.load_query_pairs(data)["collides"])
    assert (queries / "meta.json").is_file() and pairs > 0
    assert summary["tasks"]["collision"]["num_val_queries"] == pairs
    (val,) = [r for r in map(json.loads, (tmp_path / "run" / "collision" / "metrics.jsonl")
                             .read_text().splitlines()) if r["kind"] == "val"]
    for name in ("collision_accuracy", "collision_precision", "collision_recall", "val_loss"):
        assert name in val and f"queries_{name}" in val
    assert summary["tasks"]["collision"]["best_metrics"]["val_loss"] == val["val_loss"]
    with pytest.raises(ValueError, match="collision_query_problems"):
        config_lib.validate(dataclasses.replace(run, data=dataclasses.replace(
            data, collision_query_problems=-1)))


@pytest.mark.slow
def test_init_model_stands_in_for_an_untrained_task(finished_run, tmp_path):
    config, _ = finished_run
    shipped = str(Path(config.run_dir) / main.MODEL_DIR)
    core_only = dataclasses.replace(config, run_dir=str(tmp_path / "run"), tasks=("core",),
                                    init_model=shipped,
                                    core=dataclasses.replace(config.core, epochs=1))
    summary = main.run(core_only)
    assert summary["tasks"]["collision"] == {"trained_in_this_call": False,
                                             "has_trained_params": True,
                                             "params_from": shipped}
    new, _ = checkpoint.load_model(tmp_path / "run" / main.MODEL_DIR, config.model)
    old, _ = checkpoint.load_model(shipped, config.model)
    for a, b in zip(jax.tree_util.tree_leaves(new["collision"]),
                    jax.tree_util.tree_leaves(old["collision"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = dataclasses.replace(config.model, hidden=config.model.hidden * 2)
    with pytest.raises(ValueError, match="another model config"):
        main.run(dataclasses.replace(core_only, run_dir=str(tmp_path / "other"), model=other))


def test_finetune_needs_an_init_model():
    with pytest.raises(ValueError, match="finetune"):
        config_lib.validate(dataclasses.replace(TrainConfig(), finetune=True))


@pytest.mark.slow
def test_finetune_starts_the_trained_task_from_the_init_model(finished_run, tmp_path,
                                                              monkeypatch):
    config, _ = finished_run
    shipped = str(Path(config.run_dir) / main.MODEL_DIR)
    old, _ = checkpoint.load_model(shipped, config.model)
    from train import loop

    starts = []
    original = loop.fit
    monkeypatch.setattr(loop, "fit", lambda task, params, *a, **k: (
        starts.append(params), original(task, params, *a, **k))[1])
    tuned = dataclasses.replace(config, run_dir=str(tmp_path / "tuned"), tasks=("core",),
                                init_model=shipped, finetune=True,
                                core=dataclasses.replace(config.core, epochs=1))
    summary = main.run(tuned)
    assert summary["tasks"]["core"]["finetuned_from"] == shipped
    for a, b in zip(jax.tree_util.tree_leaves(starts[0]),
                    jax.tree_util.tree_leaves(old["core"])):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b, np.float32))


def test_bad_paths_are_one_line_errors_before_any_work(tmp_path, capsys, monkeypatch):
    refuse_work(monkeypatch, main)
    assert_one_line_error(main.main, ["--init-model", str(tmp_path / "none")], capsys,
                          "--init-model")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    config_lib.save_json(run_dir / main.CONFIG_FILE, TrainConfig(seed=1))
    line = assert_one_line_error(main.main, ["--run-dir", str(run_dir)], capsys, "--run-dir")
    assert "seed" in line


def test_an_init_model_of_another_model_config_is_refused_before_any_work(tmp_path, capsys,
                                                                          monkeypatch):
    """The shipped model's nets cannot start a run of other sizes: one line naming the
    fields that differ, before any data or training."""
    refuse_work(monkeypatch, main)
    shipped = str(Path(nerp_jax.__file__).parent / "default_model")
    line = assert_one_line_error(
        main.main, ["--init-model", shipped, "--run-dir", str(tmp_path / "run"),
                    "--model.hidden", "64"], capsys, "--init-model")
    assert "hidden: 512 != 64" in line
