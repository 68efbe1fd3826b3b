"""Kill and resume the command-line entry points: `python -m train.main` and
`python -m train.data` killed with SIGKILL mid-run and rerun end exactly where an
uninterrupted run with the same seed ends (same parameters, same dataset hash).

tests/train/test_loop.py kills `loop.fit` on a linear task; here the whole training
entry point runs with the real (tiny) core networks, its data order, dropout and
perturbation streams, the checkpoints and the export.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from nerp_jax import checkpoint
from train import checkpoint as train_checkpoint
from train.data import format as data_format
from train import loop, main
from tests.train import synthetic

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(REPO))
TINY_FLAGS = ["--model.hidden", "32", "--model.max_objects", "4",
              "--model.gnn_layers_per_level", "1", "--model.collision_points", "16",
              "--model.sa1_widths", "16", "--model.sa2_widths", "16",
              "--model.global_widths", "32", "--model.collision_fc_widths", "16",
              "--model.ball_query_k", "8"]
CORE_FLAGS = ["--tasks", "core", "--seed", "0", "--no-progress",
              "--core.epochs", "3", "--core.batch_size", "16", "--core.log_every", "3",
              "--core.checkpoint_every", "6", "--core.eval_batch_size", "32",
              "--optim.learning_rate", "0.03", "--data.no-generate-if-missing"]
KILL_AT = 14  # steps; epochs are 10 steps, checkpoints every 6 and at epoch ends

# `python -m train.main` (main.main is what its __main__ block runs) with a hook that
# SIGKILLs the process after the training chunk ending at or after step argv[1].
KILLED_TRAIN = textwrap.dedent("""
    import os, signal, sys
    from train import loop, main

    kill_at = int(sys.argv[1])
    fit = loop.fit

    def fit_then_die(*args, **kwargs):
        def die(step):
            if step >= kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
        return fit(*args, on_chunk=die, **kwargs)

    loop.fit = fit_then_die
    main.main(sys.argv[2:])
""")


def _train_cmd(run_dir: Path, data_dir: Path) -> list[str]:
    return ["--run_dir", str(run_dir), "--data.data_dir", str(data_dir),
            *TINY_FLAGS, *CORE_FLAGS]


def _records(path: Path, kind: str) -> list[dict]:
    return [r for r in map(json.loads, path.read_text().splitlines()) if r["kind"] == kind]


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_sigkilled_training_resumes_to_the_uninterrupted_params(tmp_path):
    """The killed run is a separate process; the uninterrupted run and the rerun of the
    same command run in this process through `main.main(argv)`, what `python -m
    train.main argv` calls (so they share compiled functions with tests/train/test_main)."""
    data_dir = tmp_path / "data"
    synthetic.write_tiny_datasets(str(data_dir))
    killed, straight = tmp_path / "killed", tmp_path / "straight"
    victim = subprocess.Popen(
        [sys.executable, "-c", KILLED_TRAIN, str(KILL_AT), *_train_cmd(killed, data_dir)],
        cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        main.main(_train_cmd(straight, data_dir))  # meanwhile
        _, stderr = victim.communicate(timeout=400)
    finally:
        if victim.poll() is None:
            victim.kill()
    assert victim.returncode == -signal.SIGKILL, stderr[-3000:]
    # killed mid-run: steps after the last checkpoint ran and were lost, nothing exported
    logged = [r["step"] for r in _records(killed / "core" / loop.METRICS_FILE, "train")]
    latest = train_checkpoint.TrainCheckpointer(killed / "core", synthetic.TINY_MODEL).latest_step()
    assert logged[-1] >= KILL_AT > latest > 0
    assert not (killed / "model").exists()
    main.main(_train_cmd(killed, data_dir))  # rerun the same command
    a, config_a = checkpoint.load_model(killed / "model")
    b, config_b = checkpoint.load_model(straight / "model")
    assert config_a == config_b == synthetic.TINY_MODEL
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)
    # the final training state (params and optimiser) and the log match too
    template = _state_template()
    state_a = train_checkpoint.TrainCheckpointer(killed / "core", synthetic.TINY_MODEL).restore(template)
    state_b = train_checkpoint.TrainCheckpointer(straight / "core", synthetic.TINY_MODEL).restore(template)
    assert int(state_a.step) == int(state_b.step) == 30
    for x, y in zip(jax.tree_util.tree_leaves(state_a), jax.tree_util.tree_leaves(state_b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)
    train_a = _records(killed / "core" / loop.METRICS_FILE, "train")
    train_b = _records(straight / "core" / loop.METRICS_FILE, "train")
    assert [r["step"] for r in train_a] == [r["step"] for r in train_b]
    np.testing.assert_allclose([r["loss"] for r in train_a], [r["loss"] for r in train_b],
                               rtol=1e-6)
    summary_a = json.loads((killed / "summary.json").read_text())["tasks"]["core"]
    summary_b = json.loads((straight / "summary.json").read_text())["tasks"]["core"]
    assert summary_a["best_step"] == summary_b["best_step"]


def _state_template():
    from train.config import OptimConfig

    params = synthetic.tiny_params()["core"]
    optimizer = loop.make_optimizer(OptimConfig(learning_rate=0.03))
    return loop.TrainState(step=jax.numpy.zeros((), jax.numpy.int32), params=params,
                           opt_state=optimizer.init(params))


# ----------------------------------------------------------------- dataset generation
DATA_FLAGS = ["collision", "--num-pairs", "300", "--per-shard", "25", "--seed", "3",
              "--split", "test", "--no-progress"]

# `python -m train.data` whose write of shard argv[1] (0-based) leaves half a file under
# the temporary name and is SIGKILLed.
KILLED_DATA = textwrap.dedent("""
    import os, signal, sys
    from train.data import format as data_format, shards

    kill_shard = int(sys.argv[1])
    write_shard = shards.write_shard

    def write_then_die(path, arrays):
        if path.endswith(data_format.shard_name(kill_shard)):
            with open(path + ".tmp", "wb") as f:
                f.write(b"PK\\x03\\x04 half a shard")
            os.kill(os.getpid(), signal.SIGKILL)
        return write_shard(path, arrays)

    shards.write_shard = write_then_die
    from train.data import jobs
    jobs.main(sys.argv[2:])
""")


def dataset_hash(path: Path) -> str:
    """SHA-256 over every array (name, dtype, shape, bytes) of a complete dataset."""
    arrays = data_format.load_collision(str(path))
    digest = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{value.dtype.str}|{value.shape}|".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sigkilled_dataset_generation_resumes_to_the_same_dataset(tmp_path):
    straight, killed, timed = tmp_path / "straight", tmp_path / "killed", tmp_path / "timed"
    victim = subprocess.Popen([sys.executable, "-c", KILLED_DATA, "3",
                               *DATA_FLAGS, "--out", str(killed)],
                              cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    reference = subprocess.run([sys.executable, "-m", "train.data", *DATA_FLAGS,
                                "--out", str(straight)],
                               cwd=REPO, env=ENV, capture_output=True, text=True, timeout=280)
    _, stderr = victim.communicate(timeout=280)
    assert reference.returncode == 0, reference.stderr[-3000:]
    assert victim.returncode == -signal.SIGKILL, stderr[-3000:]
    meta = data_format.read_meta(str(killed))
    assert not meta["complete"] and len(meta["shards"]) == 3
    assert (killed / (data_format.shard_name(3) + ".tmp")).exists()
    with pytest.raises(ValueError, match="incomplete"):
        data_format.load_collision(str(killed))

    # the same command killed at a moment of the clock's choosing, while shards appear
    timed_proc = subprocess.Popen([sys.executable, "-m", "train.data", *DATA_FLAGS,
                                   "--out", str(timed)], cwd=REPO, env=ENV,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and timed_proc.poll() is None:
        meta_path = timed / data_format.META_FILE
        if meta_path.is_file() and len(json.loads(meta_path.read_text())["shards"]) >= 2:
            break
        time.sleep(0.01)
    timed_proc.send_signal(signal.SIGKILL)
    timed_proc.wait(timeout=60)
    assert timed_proc.returncode == -signal.SIGKILL  # it was still generating
    assert not data_format.read_meta(str(timed))["complete"]

    reruns = [subprocess.Popen([sys.executable, "-m", "train.data", *DATA_FLAGS, "--out",
                                str(out)], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True) for out in (killed, timed)]
    for proc in reruns:
        _, stderr = proc.communicate(timeout=280)
        assert proc.returncode == 0, stderr[-3000:]
    for out in (killed, timed):
        assert dataset_hash(out) == dataset_hash(straight)
        assert data_format.read_meta(str(out)) == data_format.read_meta(str(straight))
        assert not list(out.glob("*.tmp"))
