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
