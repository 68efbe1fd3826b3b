"""Training loop: a tiny run learns, logs and keeps the best; a SIGKILLed run resumes exactly."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import checkpoint as train_checkpoint
from train import loop, main
from tests.train import synthetic
from train.config import LossConfig, OptimConfig

REPO = Path(__file__).resolve().parents[2]
CONFIG = synthetic.tiny_train_config("unused", "unused", epochs=6)
KILL_AT = 9  # after the chunk ending at step 9; the last checkpoint before it is step 6


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    root = tmp_path_factory.mktemp("loop")
    synthetic.write_tiny_datasets(str(root / "data"))
    return root


@pytest.fixture(scope="module")
def core_data(workdir):
    return main.load_task_data("core", dataclasses.replace(CONFIG.data, data_dir=str(workdir / "data")))


def _fit_core(directory, core_data, **kwargs):
    task = loop.core_task(CONFIG.model, CONFIG.loss, CONFIG.core.eval_batch_size, CONFIG.seed)
    return loop.fit(task, synthetic.tiny_params()["core"], *core_data, loop=CONFIG.core,
                    optim=CONFIG.optim, seed=CONFIG.seed, directory=directory,
                    model_config=CONFIG.model, **kwargs)


@pytest.fixture(scope="module")
def uninterrupted(workdir, core_data):
    return _fit_core(workdir / "uninterrupted", core_data)


def _records(directory, kind):
    lines = (Path(directory) / loop.METRICS_FILE).read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["kind"] == kind]


def test_adagrad_follows_the_paper_hyperparameters():
    tx = loop.make_optimizer(OptimConfig())
    params = jnp.array([1.0, -2.0, 0.5])
    state = tx.init(params)
    accumulator, expected = np.zeros(3), np.asarray(params, np.float64)
    for grad in (np.array([0.3, -1.0, 0.0]), np.array([-0.2, 0.5, 2.0])):
        updates, state = tx.update(jnp.asarray(grad, jnp.float32), state, params)
        params = params + updates
        accumulator += grad**2  # initial accumulator 0; optax adds eps inside the sqrt
        safe = np.where(accumulator > 0, accumulator, 1.0)
        expected -= np.where(accumulator > 0, 0.01 * grad / np.sqrt(safe + 1e-10), 0.0)
    np.testing.assert_allclose(params, expected, rtol=1e-6)


def test_cosine_decay_scales_each_step_to_the_schedule():
    steps, fraction = 4, 0.1
    tx = loop.make_optimizer(OptimConfig(decay_steps=steps, final_lr_fraction=fraction))
    params = jnp.zeros(1)
    state = tx.init(params)
    for t in range(6):  # constant gradient 1: Adagrad's denominator is sqrt(t + 1)
        updates, state = tx.update(jnp.ones(1), state, params)
        cosine = 0.5 * (1 + np.cos(np.pi * min(t, steps) / steps))
        rate = 0.01 * (fraction + (1 - fraction) * cosine)
        np.testing.assert_allclose(updates, [-rate / np.sqrt(t + 1)], rtol=1e-5)


def test_map_batches_does_not_depend_on_batch_size():
    data = {"x": jnp.arange(10.0), "y": jnp.arange(20.0).reshape(10, 2)}
    fn = lambda index, b: {"s": b["x"] * 2 + b["y"].sum(-1)}  # noqa: E731
    expected = np.arange(10.0) * 2 + np.arange(20.0).reshape(10, 2).sum(-1)
    for size in (3, 4, 10, 16):
        out = jax.jit(lambda d, size=size: loop.map_batches(fn, d, size))(data)
        np.testing.assert_allclose(out["s"], expected)


@pytest.mark.slow
def test_tiny_training_lowers_the_loss_and_logs(uninterrupted, workdir):
    directory = workdir / "uninterrupted"
    train, val = _records(directory, "train"), _records(directory, "val")
    steps_per_epoch = uninterrupted.steps_per_epoch
    assert [r["step"] for r in val] == [steps_per_epoch * e for e in range(1, 7)]
    first_chunk = train[0]["loss"]
    last_epoch = np.mean([r["loss"] for r in train if r["epoch"] == 5])
    assert last_epoch < 0.9 * first_chunk
    assert val[-1]["val_loss"] < val[0]["val_loss"]
    for record in val:
        assert 0 <= record["selection_accuracy"] <= 1 and 0 <= record["goal_auc"] <= 1
        assert record["delta_l2_goal"] > 0
    best = min(val, key=lambda r: r["val_loss"])
    assert uninterrupted.best_step == best["step"]
    assert (directory / loop.CURVES_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert int(uninterrupted.state.step) == 6 * steps_per_epoch


def _linear_loss(params, batch, key):
    """Dropout-regularised linear regression of delta on the moved object's node features."""
    features = jnp.take_along_axis(batch["nodes"], batch["selected"][:, None, None], 1)[:, 0]
    keep = jax.random.bernoulli(key, 0.8, features.shape)
    error = jnp.where(keep, features, 0.0) / 0.8 @ params["w"] + params["b"] - batch["delta"]
    loss = jnp.mean(jnp.sum(error**2, -1))
    return loss, {"loss": loss}


def _linear_eval(params, data):
    loss = _linear_loss(params, data, jax.random.key(0))[0]  # fixed key: deterministic
    return {"val_loss": float(loss)}


# A generic task that compiles in about a second: resuming is the loop's job, not the model's.
LINEAR = loop.Task("linear", _linear_loss, _linear_eval, best_metric="val_loss", minimize=True)
LINEAR_PARAMS = {"w": np.zeros((6, 3), np.float32), "b": np.zeros(3, np.float32)}

RESUME_SCRIPT = textwrap.dedent("""
    import os, pickle, signal, sys
    from tests.train.test_loop import CONFIG, LINEAR, LINEAR_PARAMS
    from train import loop
    with open(sys.argv[1], "rb") as f:
        train, val = pickle.load(f)
    kill_at = int(sys.argv[3])

    def die(step):
        if step >= kill_at:
            os.kill(os.getpid(), signal.SIGKILL)

    loop.fit(LINEAR, LINEAR_PARAMS, train, val, loop=CONFIG.core, optim=CONFIG.optim,
             seed=CONFIG.seed, directory=sys.argv[2], model_config=CONFIG.model, on_chunk=die)
""")


def _fit_linear(directory, core_data):
    return loop.fit(LINEAR, LINEAR_PARAMS, *core_data, loop=CONFIG.core, optim=CONFIG.optim,
                    seed=CONFIG.seed, directory=directory, model_config=CONFIG.model)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_sigkilled_run_resumes_to_the_uninterrupted_params(workdir, core_data):
    directory = workdir / "killed"
    inputs = workdir / "inputs.pkl"
    with open(inputs, "wb") as f:
        pickle.dump(core_data, f)
    proc = subprocess.Popen(
        [sys.executable, "-c", RESUME_SCRIPT, str(inputs), str(directory), str(KILL_AT)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=str(REPO)))
    uninterrupted = _fit_linear(workdir / "linear_uninterrupted", core_data)  # meanwhile
    _, stderr = proc.communicate(timeout=230)
    assert proc.returncode == -9, stderr[-3000:]
    killed_steps = [r["step"] for r in _records(directory, "train")]
    assert killed_steps[-1] == KILL_AT  # steps 7..9 ran but were never checkpointed
    assert train_checkpoint.TrainCheckpointer(directory, CONFIG.model).latest_step() == 6
    resumed = _fit_linear(directory, core_data)
    assert int(resumed.state.step) == int(uninterrupted.state.step) == 6 * 10
    for a, b in zip(jax.tree_util.tree_leaves(resumed.state),
                    jax.tree_util.tree_leaves(uninterrupted.state)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    # the log holds every step once, with the uninterrupted run's losses
    train_a = _records(directory, "train")
    train_b = _records(workdir / "linear_uninterrupted", "train")
    assert [r["step"] for r in train_a] == [r["step"] for r in train_b]
    np.testing.assert_allclose([r["loss"] for r in train_a], [r["loss"] for r in train_b],
                               rtol=1e-6)
    assert resumed.best_step == uninterrupted.best_step
    assert train_b[-1]["loss"] < train_b[0]["loss"]  # it did learn something


@pytest.mark.slow
def test_collision_net_training_lowers_its_loss(workdir):
    data = main.load_task_data("collision", dataclasses.replace(CONFIG.data,
                                                                data_dir=str(workdir / "data")))
    task = loop.collision_task(CONFIG.model, CONFIG.loss, CONFIG.collision.eval_batch_size)
    directory = workdir / "collision"
    result = loop.fit(task, synthetic.tiny_params()["collision"], *data, loop=CONFIG.collision,
                      optim=CONFIG.optim, seed=CONFIG.seed, directory=directory,
                      model_config=CONFIG.model)
    train = _records(directory, "train")
    val = _records(directory, "val")
    assert np.mean([r["loss"] for r in train[-4:]]) < 0.95 * train[0]["loss"]
    assert val[-1]["val_loss"] < val[0]["val_loss"]
    assert result.best_metrics["collision_accuracy"] > 0.5
    assert set(result.best_metrics) >= {"collision_precision", "collision_recall"}


def test_non_finite_loss_stops_training(workdir, core_data):
    train, val = core_data
    broken = dict(train, delta=train["delta"] * np.float32(1e38))  # overflows to inf
    config = dataclasses.replace(CONFIG.core, epochs=1)
    task = loop.core_task(CONFIG.model, CONFIG.loss, CONFIG.core.eval_batch_size, CONFIG.seed)
    with pytest.raises(FloatingPointError, match="non-finite loss"):
        loop.fit(task, synthetic.tiny_params()["core"], broken, val, loop=config,
                 optim=CONFIG.optim, seed=CONFIG.seed, directory=workdir / "broken",
                 model_config=CONFIG.model)


def test_fit_rejects_a_batch_larger_than_the_data(workdir, core_data):
    train, val = core_data
    small = {k: v[:8] for k, v in train.items()}
    task = loop.core_task(CONFIG.model, LossConfig(), 32, 0)
    with pytest.raises(ValueError, match="exceeds the 8 training samples"):
        loop.fit(task, {}, small, val, loop=CONFIG.core, optim=CONFIG.optim, seed=0,
                 directory=workdir / "small", model_config=CONFIG.model)
