"""Checkpoints: exact round trips, config mismatch, corruption, killed saves, export."""

from __future__ import annotations

import dataclasses
import gc
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from nerp_jax import checkpoint
from train import checkpoint as train_checkpoint
from nerp_jax.models import ModelConfig
from tests.train import synthetic

REPO = Path(__file__).resolve().parents[2]
CONFIG = synthetic.TINY_MODEL


def _state(seed: float):
    params = {"dense": {"kernel": jnp.full((3, 4), seed), "bias": jnp.arange(4.0) + seed}}
    opt = optax.adagrad(0.01, initial_accumulator_value=0.0, eps=1e-10)
    return {"step": jnp.int32(int(seed)), "params": params, "opt_state": opt.init(params)}


def _assert_trees_equal(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_periodic_checkpoints_round_trip_and_prune(tmp_path):
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path / "task", CONFIG, max_to_keep=2)
    assert ckpt.latest_step() is None
    for step in (1, 2, 3):
        ckpt.save(step, _state(float(step)))
    assert ckpt.latest_step() == 3
    assert sorted(int(p.name) for p in (tmp_path / "task" / "latest").iterdir()
                  if p.name.isdigit()) == [2, 3]
    _assert_trees_equal(ckpt.restore(_state(0.0)), _state(3.0))
    _assert_trees_equal(ckpt.restore(_state(0.0), step=2), _state(2.0))
    with pytest.raises(ValueError, match="no checkpoint 1"):
        ckpt.restore(_state(0.0), step=1)
    ckpt.close()
    reopened = train_checkpoint.TrainCheckpointer(tmp_path / "task", CONFIG)
    _assert_trees_equal(reopened.restore(_state(0.0)), _state(3.0))


def test_best_checkpoint_keeps_params_and_metrics(tmp_path):
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path, CONFIG)
    assert ckpt.best() is None
    ckpt.save_best(4, _state(4.0)["params"], {"val_loss": 0.5, "goal_auc": None})
    ckpt.save_best(8, _state(8.0)["params"], {"val_loss": 0.25, "goal_auc": 0.9})
    ckpt.save_best(8, _state(9.0)["params"], {"val_loss": 0.2, "goal_auc": 0.9})  # same step again
    assert ckpt.best() == (8, {"val_loss": 0.2, "goal_auc": 0.9})
    _assert_trees_equal(ckpt.restore_best(_state(0.0)["params"]), _state(9.0)["params"])


def test_model_config_mismatch_is_a_clear_error(tmp_path):
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path, CONFIG)
    ckpt.save(1, _state(1.0))
    other = dataclasses.replace(CONFIG, hidden=64, dropout_rate=0.25)
    with pytest.raises(ValueError, match=r"hidden: 32 != 64.*dropout_rate: 0.5 != 0.25"):
        train_checkpoint.TrainCheckpointer(tmp_path, other)
    # the per-step copy is checked too, even when the directory's file is gone
    os.remove(tmp_path / checkpoint.MODEL_CONFIG_FILE)
    with pytest.raises(ValueError, match="does not match.*hidden: 32 != 64"):
        train_checkpoint.TrainCheckpointer(tmp_path, other).restore(_state(0.0))


def test_truncated_checkpoint_is_a_clear_error(tmp_path):
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path, CONFIG)
    ckpt.save(1, _state(1.0))
    step_dir = tmp_path / "latest" / "1" / "state"
    data_files = [p for p in step_dir.rglob("*") if p.is_file() and p.parent.name == "d"]
    assert data_files
    for path in data_files:
        with open(path, "r+b") as f:
            f.truncate(7)
    with pytest.raises(ValueError, match="corrupt, truncated"):
        ckpt.restore(_state(0.0))
    wrong_shape = _state(1.0)
    wrong_shape["params"]["dense"]["bias"] = jnp.zeros(5)
    ckpt.save(2, _state(2.0))
    with pytest.raises(ValueError, match="cannot restore checkpoint"):
        ckpt.restore(wrong_shape)


def test_failed_restore_leaves_no_read_to_report_later(tmp_path, monkeypatch):
    """A restore that fails (arrays of other shapes) closes the reads it abandoned: none
    is reported ("Exception ignored ... while reading array index") when the garbage
    collector runs later, in other code."""
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path, CONFIG)
    ckpt.save(1, _state(1.0))
    wrong_shape = _state(1.0)
    wrong_shape["params"]["dense"]["kernel"] = jnp.zeros((3, 5))
    with pytest.raises(ValueError, match="cannot restore checkpoint"):
        ckpt.restore(wrong_shape)
    reports = []
    monkeypatch.setattr(sys, "unraisablehook", reports.append)
    time.sleep(0.2)  # TensorStore lets go of the reads once their I/O is over
    gc.collect()
    assert not reports, [str(r.exc_value)[:200] for r in reports]


KILLED_SAVE = textwrap.dedent("""
    import os, signal, sys
    import jax.numpy as jnp
    from orbax.checkpoint._src.path import async_path
    from nerp_jax import checkpoint
    from train import checkpoint as train_checkpoint
    from nerp_jax.models import ModelConfig

    ckpt = train_checkpoint.TrainCheckpointer(sys.argv[1], ModelConfig())
    ckpt.save(1, {"w": jnp.ones(3)})
    rename = async_path.rename

    async def rename_then_die(src, dst):
        if dst.name == "2":  # everything of step 2 is written; die before it is committed
            os.kill(os.getpid(), signal.SIGKILL)
        return await rename(src, dst)

    async_path.rename = rename_then_die
    ckpt.save(2, {"w": jnp.full(3, 2.0)})
""")


@pytest.mark.timeout(240)
def test_save_killed_before_commit_leaves_latest_intact(tmp_path):
    proc = subprocess.run([sys.executable, "-c", KILLED_SAVE, str(tmp_path)], cwd=REPO,
                          capture_output=True, text=True, timeout=230,
                          env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert proc.returncode == -9, proc.stderr[-2000:]
    entries = sorted(p.name for p in (tmp_path / "latest").iterdir())
    assert any("tmp" in name for name in entries), entries  # the killed save's leftovers
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path, ModelConfig())
    assert ckpt.latest_step() == 1
    np.testing.assert_array_equal(ckpt.restore({"w": jnp.zeros(3)})["w"], np.ones(3))
    assert not [p for p in (tmp_path / "latest").iterdir() if "tmp" in p.name]


def test_exported_model_round_trip_and_mismatch(tmp_path):
    params = synthetic.tiny_params()
    checkpoint.save_model(tmp_path / "model", params, CONFIG)
    checkpoint.save_model(tmp_path / "model", params, CONFIG)  # replacing is fine
    loaded, config = checkpoint.load_model(tmp_path / "model")
    assert config == CONFIG
    _assert_trees_equal(loaded, params)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]  # no staging left
    for path in (tmp_path / "model").rglob("*"):  # portable: no file names where it was made
        assert not path.is_file() or str(tmp_path) not in path.read_bytes().decode("latin-1")
    with pytest.raises(ValueError, match="ball_query_k: 8 != 9"):
        checkpoint.load_model(tmp_path / "model", dataclasses.replace(CONFIG, ball_query_k=9))
    with pytest.raises(ValueError, match="no exported model"):
        checkpoint.load_model(tmp_path / "missing")
    with pytest.raises(ValueError, match="structure"):
        checkpoint.save_model(tmp_path / "bad", {"core": params["core"]}, CONFIG)


def test_exported_model_bfloat16_storage(tmp_path):
    params = synthetic.tiny_params()
    checkpoint.save_model(tmp_path / "f32", params, CONFIG)
    checkpoint.save_model(tmp_path / "bf16", params, CONFIG, storage_dtype="bfloat16")
    loaded, _ = checkpoint.load_model(tmp_path / "bf16")
    for a, b in zip(jax.tree_util.tree_leaves(loaded), jax.tree_util.tree_leaves(params)):
        assert a.dtype == jnp.float32 and a.shape == b.shape
        # bfloat16 keeps 8 significant bits: relative error <= 2^-8
        np.testing.assert_allclose(a, b, rtol=2 ** -8, atol=1e-30)
    size = lambda d: sum(f.stat().st_size for f in (tmp_path / d).rglob("*") if f.is_file())  # noqa: E731
    assert size("bf16") < size("f32")
    with pytest.raises(ValueError, match="storage_dtype"):
        checkpoint.save_model(tmp_path / "f16", params, CONFIG, storage_dtype="float16")


def test_model_config_json_round_trip():
    values = checkpoint.model_config_to_dict(CONFIG)
    assert checkpoint.model_config_from_dict(values) == CONFIG
    with pytest.raises(ValueError, match="lacks.*'width'"):
        checkpoint.model_config_from_dict(dict(values, width=3))
