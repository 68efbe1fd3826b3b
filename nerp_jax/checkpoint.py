"""Exported NeRP models: `save_model` and `load_model` (orbax), and the checks they share
with the training checkpointer (`train.checkpoint.TrainCheckpointer`).

A training task directory (train.checkpoint) holds:
  model_config.json   the `ModelConfig` its parameters belong to;
  latest/<step>/      periodic checkpoints (orbax `CheckpointManager`): item "state"
                      (any pytree: step, params, optimiser state) and "model_config";
  best/<step>/        the best-by-validation parameters: items "params", "metrics" and
                      "model_config".
orbax writes each step into a temporary directory and renames it when complete, so a
save killed midway leaves no step behind (its temporary directory is removed the next
time the directory is opened) and `latest` stays the previous, complete checkpoint.
After a step is complete its files' SHA-256 digests are written into it
(`<step>/digests.json`) and checked before it is restored: orbax itself does not notice a
changed byte inside an array chunk. A step saved without digests (killed between the
two, or written by an older version) restores unchecked.

An exported model (what the planner loads) is a directory with `model_config.json`,
`params/` (an orbax pytree of {"core": ..., "collision": ...} variables) and `export.json`
(the storage dtype and the SHA-256 of every other file of the model); it is written
beside its final place and renamed into it. `load_model` checks those digests before restoring,
because orbax does not notice a flipped byte inside an array chunk (it would load wrong
weights silently); a model written without digests (older exports, the shipped model)
loads unchecked. `load_model()` without a path loads the model shipped inside this
package (`nerp_jax/default_model`).

Everything that restores checks the stored model config against the expected one first
and raises ValueError listing the fields that differ; a checkpoint that cannot be read
(truncated, corrupt, a malformed JSON file, or arrays of other shapes) raises ValueError
naming its path.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import hashlib
import json
import os
import shutil
import sys
import time
import uuid
import weakref
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import orbax.checkpoint as ocp

from nerp_jax.models import ModelConfig, init_params

MODEL_CONFIG_FILE = "model_config.json"
EXPORT_FILE = "export.json"  # how an exported model's arrays are stored
STORAGE_DTYPES = ("float32", "bfloat16")
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "default_model"
ABANDONED_READS_TIMEOUT_S = 5.0  # the longest a failed restore waits for the reads it abandoned


def is_model_dir(path) -> bool:
    """Whether `path` is an exported model directory (it holds MODEL_CONFIG_FILE, as
    `save_model` writes it)."""
    return (Path(path) / MODEL_CONFIG_FILE).is_file()


# ----------------------------------------------------------------------------- model config


def model_config_to_dict(config: ModelConfig) -> dict:
    """JSON-able dict of a ModelConfig."""
    if not isinstance(config, ModelConfig):
        raise ValueError(f"expected a ModelConfig, got {type(config).__name__}")
    return json.loads(json.dumps(dataclasses.asdict(config)))


def model_config_from_dict(values: Mapping[str, Any]) -> ModelConfig:
    """ModelConfig from `model_config_to_dict` output; ValueError on unknown fields."""
    fields = {f.name: f for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"stored model config has fields this ModelConfig lacks: {unknown}")
    defaults = ModelConfig()
    kwargs = {k: tuple(v) if isinstance(getattr(defaults, k), tuple) else v
              for k, v in values.items()}
    return ModelConfig(**kwargs)


def config_differences(stored: ModelConfig, expected: ModelConfig) -> list[str]:
    """'field: stored != expected' for every field that differs."""
    a, b = dataclasses.asdict(stored), dataclasses.asdict(expected)
    return [f"{k}: {a[k]!r} != {b[k]!r}" for k in a if a[k] != b[k]]


def check_model_config(stored: ModelConfig, expected: ModelConfig, where: str) -> None:
    """Raises ValueError listing the differing fields unless `stored == expected`."""
    diffs = config_differences(stored, expected)
    if diffs:
        raise ValueError(
            f"model config of checkpoint {where} does not match the expected one "
            f"(stored != expected): {'; '.join(diffs)}"
        )


def write_json_atomic(path: Path, values: Mapping) -> None:
    tmp = path.with_name(f"{path.name}.tmp-{uuid.uuid4().hex}")
    tmp.write_text(json.dumps(values, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def read_model_config(path: Path) -> ModelConfig:
    try:
        values = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read model config {path}: {err}") from err
    if not isinstance(values, dict):
        raise ValueError(f"model config {path} must hold a JSON object, got "
                         f"{type(values).__name__}")
    try:
        return model_config_from_dict(values)
    except ValueError as err:
        raise ValueError(f"model config {path} is invalid: {err}") from err
    except (TypeError, AttributeError) as err:  # e.g. a string where a number belongs
        raise ValueError(f"model config {path} is invalid: {type(err).__name__}: {err}") from err


def file_digests(directory: Path, skip: str) -> dict[str, str]:
    """{path relative to directory: SHA-256 hex} of every file below `directory` but `skip`."""
    digests = {}
    for path in sorted(directory.rglob("*")):
        if path.is_file() and path.name != skip:
            digests[path.relative_to(directory).as_posix()] = hashlib.sha256(
                path.read_bytes()).hexdigest()
    return digests


def check_digests(directory: Path, recorded: Any, where: Path) -> None:
    """Raises ValueError naming the first file under `directory` that differs from `recorded`."""
    if not isinstance(recorded, dict):
        raise ValueError(f"{where}: sha256 must map file names to digests")
    for name, digest in sorted(recorded.items()):
        path = directory / name
        if not path.is_file():
            raise ValueError(f"cannot restore checkpoint {where.parent}: it is corrupt, "
                             f"truncated or incomplete ({path} is missing)")
        if hashlib.sha256(path.read_bytes()).hexdigest() != digest:
            raise ValueError(f"cannot restore checkpoint {where.parent}: it is corrupt, "
                             f"truncated or changed since it was saved ({path} does not "
                             f"match the SHA-256 recorded in {where.name})")


def abstract_tree(tree: Any) -> Any:
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)


def unreadable_error(where: Path, err: Exception) -> ValueError:
    return ValueError(
        f"cannot restore checkpoint {where}: it is corrupt, truncated, or holds arrays "
        f"of other shapes than expected ({type(err).__name__}: {str(err)[:300]})"
    )


def _is_abandoned_read(unraisable) -> bool:
    """Whether an unraisable-exception report is of an orbax array read that a failed
    restore abandoned: when TensorStore ends its I/O, it cannot wake the read on
    orbax's closed event loop ("Event loop is closed"); when the read is collected, its
    coroutine gets GeneratorExit, which orbax's `except BaseException` turns into
    "Encountered error while reading array index" (nothing is lost: the restore has
    already failed)."""
    exc = unraisable.exc_value
    if isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed":
        return True
    return (isinstance(exc, Exception) and isinstance(exc.__cause__, GeneratorExit)
            and "while reading array index" in str(exc))


def _pending_tasks(err: BaseException) -> list[weakref.ref]:
    """The asyncio tasks still pending on the event loops that the frames of `err` (a
    failed orbax restore) ran: orbax runs the array reads of a restore as tasks of a
    loop of its own and closes it when the first read fails, leaving the others."""
    loops, tb = {}, err.__traceback__.tb_next  # past the frame that caught it, still running
    while tb is not None:
        for value in tb.tb_frame.f_locals.values():
            if isinstance(value, asyncio.AbstractEventLoop):
                loops[id(value)] = value
        tb = tb.tb_next
    return [weakref.ref(task) for loop in loops.values() for task in asyncio.all_tasks(loop)]


def _collect(tasks: Sequence[weakref.ref], timeout: float = ABANDONED_READS_TIMEOUT_S
             ) -> None:
    """Collects the garbage until `tasks` are gone: TensorStore holds an abandoned read
    until its I/O ends (at most `timeout` s waited)."""
    deadline = time.monotonic() + timeout
    gc.collect()
    while any(t() is not None for t in tasks) and time.monotonic() < deadline:
        time.sleep(0.005)
        gc.collect()


def restore_or_raise(restore, where: Path):
    """`restore()` (an orbax restore), or the ValueError of `unreadable_error` naming
    `where` if it raises. The reads of other arrays that a failed restore abandons end
    and are collected here (`_collect`), and their "Exception ignored" reports dropped
    (every other report still reaches `sys.unraisablehook`)."""
    previous = sys.unraisablehook

    def hook(unraisable):
        if not _is_abandoned_read(unraisable):
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        try:
            return restore()
        except Exception as err:  # orbax/tensorstore raise many kinds
            error = unreadable_error(where, err)  # not chained: err holds the reads
            abandoned = _pending_tasks(err)
        _collect(abandoned)
    finally:
        sys.unraisablehook = previous
    raise error


def save_model(directory, params: Mapping[str, Any], config: ModelConfig,
               storage_dtype: str = "float32") -> Path:
    """Exports {"core", "collision"} variables with their config to `directory`, atomically.

    An existing model there is replaced only once the new one is completely written.
    `storage_dtype="bfloat16"` halves the files (the paper-sized model is about 25 MB in
    float32); `load_model` casts the stored arrays back to float32.
    """
    expected = abstract_tree(jax.eval_shape(lambda: init_params(jax.random.key(0), config)))
    if jax.tree_util.tree_structure(expected) != jax.tree_util.tree_structure(params):
        raise ValueError("params do not have the structure init_params(config) gives")
    if storage_dtype not in STORAGE_DTYPES:
        raise ValueError(f"storage_dtype must be one of {STORAGE_DTYPES}, got {storage_dtype!r}")
    params = jax.tree_util.tree_map(lambda x: jax.numpy.asarray(x, storage_dtype), params)
    directory = Path(directory).resolve()
    directory.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex
    staging = directory.with_name(f"{directory.name}.tmp-{tag}")
    staging.mkdir()
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(staging / "params", params)
    checkpointer.wait_until_finished()
    checkpointer.close()
    # orbax's completion marker names the absolute staging path; a portable model drops it
    (staging / "params" / "commit_success.txt").unlink(missing_ok=True)
    write_json_atomic(staging / MODEL_CONFIG_FILE, model_config_to_dict(config))
    write_json_atomic(staging / EXPORT_FILE, {
        "storage_dtype": storage_dtype, "sha256": file_digests(staging, skip=EXPORT_FILE)})
    old = directory.with_name(f"{directory.name}.old-{tag}")
    if directory.exists():
        os.replace(directory, old)
    os.replace(staging, directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory


def verify_model_dir(directory) -> tuple[str, ModelConfig]:
    """(storage dtype, ModelConfig) of an exported model directory, checked without
    restoring its arrays: the config, export.json and every file's SHA-256.

    Raises ValueError naming the directory or file, as `load_model` does.
    """
    directory = Path(directory)
    config_path = directory / MODEL_CONFIG_FILE
    if not config_path.is_file() or not (directory / "params").is_dir():
        raise ValueError(f"no exported model at {directory} (needs {MODEL_CONFIG_FILE} and params/)")
    export_path = directory / EXPORT_FILE
    try:
        export = (json.loads(export_path.read_text()) if export_path.is_file()
                  else {"storage_dtype": "float32"})
        if not isinstance(export, dict):
            raise TypeError(f"{EXPORT_FILE} must hold a JSON object")
        storage_dtype = export["storage_dtype"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError, KeyError) as err:
        raise unreadable_error(directory, err) from err
    if not isinstance(storage_dtype, str) or storage_dtype not in STORAGE_DTYPES:
        raise ValueError(f"{export_path}: unknown storage_dtype {storage_dtype!r}")
    if "sha256" in export:
        check_digests(directory, export["sha256"], export_path)
    return storage_dtype, read_model_config(config_path)


def load_model(directory=None, config: ModelConfig | None = None) -> tuple[dict, ModelConfig]:
    """Loads an exported model: ({"core": ..., "collision": ...} variables, ModelConfig).

    Args:
      directory: made by `save_model`; None loads the model shipped with the package.
      config: when given, the stored config must equal it (ValueError otherwise).

    Raises:
      ValueError naming the directory or file: no model there, a malformed or mismatching
      config, a file missing or changed since `save_model` (SHA-256), or arrays orbax
      cannot read.
    """
    directory = DEFAULT_MODEL_DIR if directory is None else Path(directory).resolve()
    storage_dtype, stored = verify_model_dir(directory)
    if config is not None:
        check_model_config(stored, config, str(directory))
    template = jax.eval_shape(lambda: init_params(jax.random.key(0), stored))
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    abstract = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, storage_dtype, sharding=device), template)
    checkpointer = ocp.StandardCheckpointer()
    try:
        params = restore_or_raise(lambda: checkpointer.restore(directory / "params", abstract),
                                  directory)
    finally:
        checkpointer.close()
    params = jax.tree_util.tree_map(lambda x, t: jax.numpy.asarray(x, t.dtype), params, template)
    return params, stored
