"""Checkpoint reliability: corrupted, truncated or foreign checkpoints give a clear error;
saves killed at random moments never leave a broken latest checkpoint or model behind.

(tests/train/test_checkpoint.py covers the round trips, a config mismatch, a truncated
training checkpoint and a save killed just before orbax commits it.)
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nerp_jax import checkpoint
from train import checkpoint as train_checkpoint
from tests.train import synthetic

REPO = Path(__file__).resolve().parents[2]
CONFIG = synthetic.TINY_MODEL
TRIED: collections.Counter = collections.Counter()
PROPERTY = settings(max_examples=30, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    yield
    if TRIED:
        print(f"\ncorrupted checkpoints tried: {sum(TRIED.values())} {dict(sorted(TRIED.items()))}")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A tiny exported model and its files (relative paths)."""
    root = tmp_path_factory.mktemp("export")
    path = checkpoint.save_model(root / "model", synthetic.tiny_params(), CONFIG)
    files = sorted(p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file())
    return path, files


def _equal_trees(a, b) -> bool:
    return (jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b) and all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b))))


def _corrupt(path: Path, how: str, data) -> None:
    """Damages one file; what is drawn does not depend on the file's content (hypothesis
    replays draws, and orbax names chunk files at random)."""
    raw = bytearray(path.read_bytes())
    where = data.draw(st.floats(0.0, 1.0, exclude_max=True), label="position")
    if how == "flip" and raw:
        raw[int(where * len(raw))] ^= data.draw(st.integers(1, 255), label="xor")
    elif how == "truncate":
        raw = raw[: int(where * len(raw))]
    elif how == "garbage":
        raw = bytearray(data.draw(st.binary(min_size=0, max_size=64), label="garbage"))
    if how == "delete":
        path.unlink()
    else:
        path.write_bytes(bytes(raw))


@PROPERTY
@given(data=st.data(), how=st.sampled_from(["flip", "truncate", "garbage", "delete"]))
def test_corrupted_export_is_an_error_or_loads_exactly(exported, tmp_path_factory, data, how):
    """Any one file of an exported model damaged: a ValueError naming the model, or (when
    the damage cannot matter) exactly the saved params. Never other params, never another
    exception type."""
    source, files = exported
    name = data.draw(st.sampled_from(files), label="file")
    copy = tmp_path_factory.mktemp("corrupt") / "model"
    shutil.copytree(source, copy)
    _corrupt(copy / name, how, data)
    TRIED[f"export/{how}"] += 1
    try:
        params, config = checkpoint.load_model(copy)
    except ValueError as err:
        assert str(copy) in str(err), err
        TRIED["export/-> ValueError"] += 1
        return
    TRIED["export/-> loaded"] += 1
    assert config == CONFIG
    assert _equal_trees(params, synthetic.tiny_params()), f"{how} of {name} changed the params"


def test_flipped_weight_byte_is_detected(exported, tmp_path):
    """orbax itself does not notice a changed byte inside a chunk: the digest does."""
    source, files = exported
    copy = tmp_path / "model"
    shutil.copytree(source, copy)
    chunks = [copy / f for f in files if "/d/" in f]
    biggest = max(chunks, key=lambda p: p.stat().st_size)
    raw = bytearray(biggest.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    biggest.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="does not match the SHA-256"):
        checkpoint.load_model(copy)


def test_model_from_another_config_is_refused(exported, tmp_path):
    source, _ = exported
    other = dataclasses.replace(CONFIG, hidden=64)
    with pytest.raises(ValueError, match="hidden: 32 != 64"):
        checkpoint.load_model(source, other)
    # the config file swapped for another config's: the digest, or without digests the
    # arrays of other shapes, refuse it
    for keep_digests in (True, False):
        copy = tmp_path / f"swapped_{keep_digests}"
        shutil.copytree(source, copy)
        (copy / checkpoint.MODEL_CONFIG_FILE).write_text(
            json.dumps(checkpoint.model_config_to_dict(other)))
        if not keep_digests:
            (copy / checkpoint.EXPORT_FILE).write_text('{"storage_dtype": "float32"}')
        with pytest.raises(ValueError, match=str(copy)):
            checkpoint.load_model(copy)
    # a training directory of another config
    task = tmp_path / "task"
    train_checkpoint.TrainCheckpointer(task, CONFIG).save(1, {"w": jnp.ones(2)})
    with pytest.raises(ValueError, match="hidden: 32 != 64"):
        train_checkpoint.TrainCheckpointer(task, other)


@pytest.mark.parametrize("text", ["", "[1, 2]", '{"hidden": "wide"}', '{"sa1_widths": 3}',
                                  '{"width": 3}', "\xff\xfe", '{"hidden": 30}'])
def test_malformed_model_config_is_a_named_error(exported, tmp_path, text):
    source, _ = exported
    copy = tmp_path / "model"
    shutil.copytree(source, copy)
    (copy / checkpoint.EXPORT_FILE).write_text('{"storage_dtype": "float32"}')  # no digests
    (copy / checkpoint.MODEL_CONFIG_FILE).write_bytes(text.encode("latin-1"))
    with pytest.raises(ValueError, match=str(copy)):
        checkpoint.load_model(copy)
    task = tmp_path / "task"
    task.mkdir()
    (task / checkpoint.MODEL_CONFIG_FILE).write_bytes(text.encode("latin-1"))
    with pytest.raises(ValueError, match="model config"):
        train_checkpoint.TrainCheckpointer(task, CONFIG)


@pytest.mark.parametrize("text", ["[]", "{}", '{"storage_dtype": 16}', "not json",
                                  '{"storage_dtype": "float32", "sha256": "x"}'])
def test_malformed_export_file_is_a_named_error(exported, tmp_path, text):
    source, _ = exported
    copy = tmp_path / "model"
    shutil.copytree(source, copy)
    (copy / checkpoint.EXPORT_FILE).write_text(text)
    with pytest.raises(ValueError, match=str(copy)):
        checkpoint.load_model(copy)


@PROPERTY
@given(data=st.data(), how=st.sampled_from(["flip", "truncate", "garbage", "delete"]))
def test_damaged_training_checkpoint_is_an_error_or_restores_exactly(tmp_path_factory, data,
                                                                     how):
    """One file of a periodic training checkpoint (its digests file included) with a
    changed byte, truncated, overwritten or deleted."""
    root = tmp_path_factory.mktemp("train_ckpt")
    state = {"step": jnp.int32(3), "params": {"w": jnp.arange(12.0).reshape(3, 4)},
             "opt": {"acc": jnp.full((3, 4), 0.5)}}
    ckpt = train_checkpoint.TrainCheckpointer(root, CONFIG)
    ckpt.save(3, state)
    ckpt.close()
    # chunk files have random names: order them by folder and size, draw an index
    files = sorted((p for p in (root / "latest").rglob("*") if p.is_file()),
                   key=lambda p: (p.parent.as_posix(), p.stat().st_size))
    pick = data.draw(st.floats(0.0, 1.0, exclude_max=True), label="file")  # orbax writes
    name = files[int(pick * len(files))].relative_to(root)  # 15 or 16 files
    _corrupt(root / name, how, data)
    TRIED[f"train/{how}"] += 1
    template = jax.tree_util.tree_map(jnp.zeros_like, state)
    try:
        reopened = train_checkpoint.TrainCheckpointer(root, CONFIG)
        step = reopened.latest_step()
        restored = reopened.restore(template) if step is not None else None
    except ValueError as err:
        assert str(root) in str(err), err
        TRIED["train/-> ValueError"] += 1
        return
    # damage that hides the step from orbax must be a ValueError, never "no checkpoint"
    assert step is not None, f"{how} of {name} hid the step without an error"
    TRIED["train/-> restored"] += 1
    assert step == 3 and _equal_trees(restored, state), f"{how} of {name} changed the state"


def test_flipped_byte_in_a_training_checkpoint_is_detected(tmp_path):
    state = {"w": jnp.arange(4096.0)}
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path, CONFIG)
    ckpt.save(1, state)
    ckpt.save_best(1, state, {"val_loss": 1.0})
    for kind in ("latest", "best"):
        chunk = max((p for p in (tmp_path / kind / "1").rglob("*")
                     if p.is_file() and p.parent.name == "d"), key=lambda p: p.stat().st_size)
        raw = bytearray(chunk.read_bytes())
        raw[len(raw) // 2] ^= 0x10
        chunk.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="does not match the SHA-256"):
        ckpt.restore(state)
    with pytest.raises(ValueError, match="does not match the SHA-256"):
        ckpt.restore_best(state)


# ----------------------------------------------------------------- saves killed mid-write
SAVE_FOREVER = textwrap.dedent("""
    import sys
    import jax.numpy as jnp
    from nerp_jax import checkpoint
    from train import checkpoint as train_checkpoint
    from tests.train import synthetic

    ckpt = train_checkpoint.TrainCheckpointer(sys.argv[1], synthetic.TINY_MODEL, max_to_keep=2)
    step = (ckpt.latest_step() or 0) + 1
    while True:
        ckpt.save(step, {"step": jnp.int32(step), "w": jnp.full((64, 64), float(step))})
        print("saved", step, flush=True)
        step += 1
""")

EXPORT_FOREVER = textwrap.dedent("""
    import sys
    import jax
    import numpy as np
    from nerp_jax import checkpoint
    from train import checkpoint as train_checkpoint
    from nerp_jax.models import init_params
    from tests.train import synthetic

    # the tiny model's structure without running its initialisation (no compile)
    shapes = jax.eval_shape(lambda: init_params(jax.random.key(0), synthetic.TINY_MODEL))
    version = 0
    while True:
        version += 1
        params = jax.tree_util.tree_map(lambda s: np.full(s.shape, version, s.dtype), shapes)
        checkpoint.save_model(sys.argv[1], params, synthetic.TINY_MODEL)
        print("saved", version, flush=True)
""")


def _run_and_kill(script: str, directory: Path, after_lines: int, delay: float) -> int:
    """Starts `script`, waits for `after_lines` completed saves plus `delay` seconds (mid
    save), SIGKILLs it; returns the last save it reported complete."""
    proc = subprocess.Popen([sys.executable, "-c", script, str(directory)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        last, seen = None, 0
        while seen < after_lines:
            line = proc.stdout.readline()
            assert line, proc.stderr.read()[-3000:]
            if line.startswith("saved "):  # other lines: import chatter
                last, seen = int(line.split()[1]), seen + 1
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return last


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_training_saves_killed_at_random_moments_keep_a_valid_latest(tmp_path):
    """Kill the saving process at several moments inside a save; every reopen finds a
    complete latest checkpoint no older than the last reported save, restores it exactly,
    and leaves no unfinished step directory; the next run continues after it."""
    rng = np.random.default_rng(0)
    reported = 0
    for attempt in range(2):
        last = _run_and_kill(SAVE_FOREVER, tmp_path, after_lines=2,
                             delay=float(rng.uniform(0.0, 0.15)))
        reported = max(reported, last)
        if [p for p in (tmp_path / "latest").iterdir() if "tmp" in p.name]:
            TRIED["train/killed inside a save"] += 1  # its unfinished step is left behind
        ckpt = train_checkpoint.TrainCheckpointer(tmp_path, CONFIG)
        step = ckpt.latest_step()
        assert step is not None and step >= reported
        restored = ckpt.restore({"step": jnp.int32(0), "w": jnp.zeros((64, 64))})
        assert int(restored["step"]) == step
        np.testing.assert_array_equal(np.asarray(restored["w"]), float(step))
        assert not [p for p in (tmp_path / "latest").iterdir() if "tmp" in p.name]
        ckpt.close()
        TRIED["train/killed save"] += 1


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_export_killed_at_random_moments_keeps_a_loadable_model(tmp_path):
    """An export killed mid-write leaves the previous complete model in place."""
    rng = np.random.default_rng(1)
    target = tmp_path / "model"
    for attempt in range(2):
        last = _run_and_kill(EXPORT_FOREVER, target, after_lines=2,
                             delay=float(rng.uniform(0.0, 0.2)))
        if [p for p in tmp_path.iterdir() if ".tmp-" in p.name or ".old-" in p.name]:
            TRIED["export/killed inside a save"] += 1
        params, config = checkpoint.load_model(target)
        values = {float(np.asarray(x).ravel()[0]) for x in jax.tree_util.tree_leaves(params)}
        assert len(values) == 1 and values.pop() >= last  # one complete version, not older
        TRIED["export/killed save"] += 1


def test_a_step_orbax_cannot_see_is_an_error(tmp_path, monkeypatch):
    """A step directory on disk that orbax does not list (damage hid it) is a ValueError
    naming it, not "no checkpoint" (which would restart training from step 0)."""
    ckpt = train_checkpoint.TrainCheckpointer(tmp_path, CONFIG)
    ckpt.save(3, {"w": jnp.arange(4.0)})
    monkeypatch.setattr(ckpt._latest, "all_steps", lambda *a, **k: [])
    monkeypatch.setattr(ckpt._latest, "latest_step", lambda *a, **k: None)
    with pytest.raises(ValueError, match=r"latest/3"):
        ckpt.latest_step()
    ckpt.close()
