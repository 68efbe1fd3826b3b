"""Data parallelism: one device and two simulated CPU devices train to the same params."""

from __future__ import annotations

import dataclasses
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from train import loop, main, sharding

from tests.train import synthetic

REPO = Path(__file__).resolve().parents[2]
CONFIG = synthetic.tiny_train_config("unused", "unused")
NUM_STEPS = 4


def _run_chunk(params, train, mesh):
    """NUM_STEPS training steps of epoch 1 (the second) on `mesh`; host copies of the result."""
    task = loop.core_task(CONFIG.model, CONFIG.loss, CONFIG.core.eval_batch_size, CONFIG.seed)
    num_train = len(train["selected"])
    chunk = loop.make_chunk_fn(task, CONFIG.optim, CONFIG.core.batch_size, num_train,
                               CONFIG.seed, mesh)
    optimizer = loop.make_optimizer(CONFIG.optim)
    state = loop.TrainState(step=np.int32(7), params=params, opt_state=optimizer.init(params))
    state = sharding.put_replicated(sharding.to_host(state), mesh)
    data = sharding.put_replicated(train, mesh)
    if mesh.size == 1:  # same compiled function as the training loop (cached)
        return sharding.to_host(chunk(state, data, 1, 2, NUM_STEPS)), ""
    compiled = chunk.lower(state, data, 1, 2, NUM_STEPS).compile()
    return sharding.to_host(compiled(state, data, 1, 2, NUM_STEPS)), compiled.as_text()


TWO_DEVICES = textwrap.dedent("""
    import os, pickle, sys
    assert "--xla_force_host_platform_device_count=2" in os.environ["XLA_FLAGS"]
    import jax
    from tests.train.test_sharding import _run_chunk
    from train import sharding
    assert len(jax.devices()) == 2, jax.devices()
    with open(sys.argv[1], "rb") as f:
        params, train = pickle.load(f)
    (state, sums), hlo = _run_chunk(params, train, sharding.data_mesh())
    with open(sys.argv[2], "wb") as f:
        pickle.dump((state, sums, "all-reduce" in hlo), f)
""")


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_one_and_two_devices_agree(tmp_path):
    synthetic.write_tiny_datasets(str(tmp_path / "data"))
    train, _ = main.load_task_data("core", dataclasses.replace(CONFIG.data,
                                                               data_dir=str(tmp_path / "data")))
    params = sharding.to_host(synthetic.tiny_params()["core"])
    with open(tmp_path / "in.pkl", "wb") as f:
        pickle.dump((params, train), f)
    env = dict(os.environ, PYTHONPATH=str(REPO),
               XLA_FLAGS="--xla_force_host_platform_device_count=2")
    proc = subprocess.Popen([sys.executable, "-c", TWO_DEVICES, str(tmp_path / "in.pkl"),
                             str(tmp_path / "out.pkl")], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # meanwhile, the same steps on one device in this process
    (one_state, one_sums), _ = _run_chunk(params, train, sharding.data_mesh(jax.devices()[:1]))
    _, stderr = proc.communicate(timeout=230)
    assert proc.returncode == 0, stderr[-3000:]
    with open(tmp_path / "out.pkl", "rb") as f:
        two_state, two_sums, all_reduce = pickle.load(f)
    assert all_reduce  # gradients really are combined across the two devices
    assert int(two_state.step) == int(one_state.step) == 7 + NUM_STEPS
    for name in one_sums:
        np.testing.assert_allclose(two_sums[name], one_sums[name], rtol=2e-5, atol=1e-6,
                                   err_msg=name)
    for a, b in zip(jax.tree_util.tree_leaves(two_state), jax.tree_util.tree_leaves(one_state)):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-5)  # Adagrad divides by |g|
    moved = [np.abs(a - b).max() for a, b in zip(jax.tree_util.tree_leaves(one_state.params),
                                                 jax.tree_util.tree_leaves(params))]
    assert max(moved) > 1e-3  # the compared steps did change the parameters


def _bucket_grads(batch, mesh):
    """Loss and gradients of the buckets path's core loss (face maxes) on one bucketed
    batch laid out over `mesh`, as in `loop.make_bucket_step_fn`; host copies and the
    compiled program's text."""
    task = loop.core_task(synthetic.TINY_MODEL, CONFIG.loss, 8, 0, buckets=(4,))
    params = sharding.put_replicated(sharding.to_host(synthetic.tiny_params()["core"]), mesh)
    batch = sharding.put_replicated(batch, mesh)
    grad_fn = jax.value_and_grad(task.loss_fn, has_aux=True)
    fn = jax.jit(lambda p, b: grad_fn(p, sharding.constrain_batch(b, mesh), jax.random.key(3)),
                 out_shardings=sharding.replicated(mesh))
    compiled = fn.lower(params, batch).compile()
    return sharding.to_host(compiled(params, batch)), compiled.as_text()


TWO_DEVICE_GRADS = textwrap.dedent("""
    import pickle, sys
    import jax
    from train import sharding
    sharding.set_host_device_count(2)
    from tests.train.test_sharding import _bucket_grads
    with open(sys.argv[1], "rb") as f:
        batch = pickle.load(f)
    result, hlo = _bucket_grads(batch, sharding.data_mesh(sharding.first_devices(2, 8)))
    with open(sys.argv[2], "wb") as f:
        pickle.dump((result, "all-reduce" in hlo), f)
""")


@pytest.mark.timeout(240)
def test_two_host_devices_give_the_bucket_steps_loss_and_gradients(tmp_path):
    from eval.bench.bench_train import full_batch

    batch = dict(full_batch(4, 8, seed=1), weight=np.r_[np.ones(7), 0].astype(np.float32))
    with open(tmp_path / "in.pkl", "wb") as f:
        pickle.dump(batch, f)
    proc = subprocess.Popen([sys.executable, "-c", TWO_DEVICE_GRADS, str(tmp_path / "in.pkl"),
                             str(tmp_path / "out.pkl")], cwd=REPO,
                            env=dict(os.environ, PYTHONPATH=str(REPO)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # meanwhile, the same batch on one device in this process
    ((one_loss, one_terms), one_grads), _ = _bucket_grads(batch, sharding.data_mesh(
        jax.devices()[:1]))
    _, stderr = proc.communicate(timeout=230)
    assert proc.returncode == 0, stderr[-3000:]
    with open(tmp_path / "out.pkl", "rb") as f:
        ((two_loss, two_terms), two_grads), all_reduce = pickle.load(f)
    assert all_reduce  # the two halves of the batch really are combined
    np.testing.assert_allclose(two_loss, one_loss, rtol=1e-5)
    for name in one_terms:
        np.testing.assert_allclose(two_terms[name], one_terms[name], rtol=1e-5, atol=1e-6,
                                   err_msg=name)
    for a, b in zip(jax.tree_util.tree_leaves(two_grads), jax.tree_util.tree_leaves(one_grads)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    assert max(np.abs(g).max() for g in jax.tree_util.tree_leaves(one_grads)) > 1e-4


def test_device_counts_are_checked():
    with pytest.raises(ValueError, match="host device count 0"):
        sharding.set_host_device_count(0)
    count = len(jax.devices())
    with pytest.raises(ValueError, match=f"device count {count + 1} exceeds the {count}"):
        sharding.first_devices(count + 1, 16)
    with pytest.raises(ValueError, match="device count 0 must"):
        sharding.first_devices(0, 16)
    assert sharding.first_devices(1, 3) == jax.devices()[:1]


def test_batch_must_split_evenly_over_devices():
    mesh = sharding.data_mesh()
    sharding.check_batch_size(4 * mesh.size, mesh)
    with pytest.raises(ValueError, match="multiple of the"):
        sharding.check_batch_size(0, mesh)


def test_distributed_initialisation_needs_its_whole_environment():
    assert sharding.maybe_initialize_distributed({}) is False
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES"):
        sharding.maybe_initialize_distributed({"JAX_COORDINATOR_ADDRESS": "localhost:1234",
                                               "JAX_PROCESS_ID": "0"})
