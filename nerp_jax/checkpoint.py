"""Checkpoints of NeRP: training checkpoints (orbax) and exported models.

A training task directory holds:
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

import dataclasses
import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Mapping

import jax
import orbax.checkpoint as ocp

from nerp_jax.models import ModelConfig, init_params

MODEL_CONFIG_FILE = "model_config.json"
EXPORT_FILE = "export.json"  # how an exported model's arrays are stored
STORAGE_DTYPES = ("float32", "bfloat16")
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "default_model"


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


def _write_json_atomic(path: Path, values: Mapping) -> None:
    tmp = path.with_name(f"{path.name}.tmp-{uuid.uuid4().hex}")
    tmp.write_text(json.dumps(values, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _read_model_config(path: Path) -> ModelConfig:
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


def _file_digests(directory: Path, skip: str) -> dict[str, str]:
    """{path relative to directory: SHA-256 hex} of every file below `directory` but `skip`."""
    digests = {}
    for path in sorted(directory.rglob("*")):
        if path.is_file() and path.name != skip:
            digests[path.relative_to(directory).as_posix()] = hashlib.sha256(
                path.read_bytes()).hexdigest()
    return digests


def _check_digests(directory: Path, recorded: Any, where: Path) -> None:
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


STEP_DIGESTS_FILE = "digests.json"


def _write_step_digests(step_dir: Path) -> None:
    _write_json_atomic(step_dir / STEP_DIGESTS_FILE,
                       {"sha256": _file_digests(step_dir, skip=STEP_DIGESTS_FILE)})


def _check_step_digests(step_dir: Path) -> None:
    path = step_dir / STEP_DIGESTS_FILE
    if not path.is_file():
        return
    try:
        recorded = json.loads(path.read_text())["sha256"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError, KeyError) as err:
        raise ValueError(f"cannot restore checkpoint {step_dir}: it is corrupt, truncated "
                         f"or incomplete (cannot read {path}: {err})") from err
    _check_digests(step_dir, recorded, path)


def _abstract(tree: Any) -> Any:
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)


def _unreadable(where: Path, err: Exception) -> ValueError:
    return ValueError(
        f"cannot restore checkpoint {where}: it is corrupt, truncated, or holds arrays "
        f"of other shapes than expected ({type(err).__name__}: {str(err)[:300]})"
    )


# ----------------------------------------------------------------------------- training


def _remove_unfinished_saves(directory: Path) -> None:
    """Deletes the temporary step directories a killed save left behind.

    orbax's own `cleanup_tmp_directories` did not always remove them when the manager was
    opened (seen inside a long test session), so they are removed here explicitly.
    """
    if directory.is_dir():
        for entry in directory.iterdir():
            if entry.is_dir() and ".orbax-checkpoint-tmp" in entry.name:
                shutil.rmtree(entry, ignore_errors=True)


class TrainCheckpointer:
    """Periodic and best-by-validation checkpoints of one training task.

    Args:
      directory: the task directory (created if missing).
      model_config: config of the parameters; if the directory already holds another
        one, construction raises ValueError.
      max_to_keep: periodic checkpoints kept (the best is kept separately).
    """

    def __init__(self, directory, model_config: ModelConfig, max_to_keep: int = 2):
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, got {max_to_keep}")
        self.directory = Path(directory).resolve()
        self.model_config = model_config
        self.directory.mkdir(parents=True, exist_ok=True)
        config_path = self.directory / MODEL_CONFIG_FILE
        if config_path.exists():
            check_model_config(_read_model_config(config_path), model_config, str(self.directory))
        else:
            _write_json_atomic(config_path, model_config_to_dict(model_config))

        def manager(name: str, keep: int) -> ocp.CheckpointManager:
            _remove_unfinished_saves(self.directory / name)
            options = ocp.CheckpointManagerOptions(
                max_to_keep=keep, create=True, cleanup_tmp_directories=True,
                enable_async_checkpointing=False)
            return ocp.CheckpointManager(self.directory / name, options=options)

        self._latest = manager("latest", max_to_keep)
        self._best = manager("best", 1)

    def latest_step(self) -> int | None:
        """Step of the newest complete periodic checkpoint, or None."""
        return self._latest.latest_step()

    def save(self, step: int, state: Any) -> None:
        """Saves `state` (a pytree) as the periodic checkpoint of `step`."""
        self._latest.save(int(step), args=ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            model_config=ocp.args.JsonSave(model_config_to_dict(self.model_config))),
            force=True)
        self._latest.wait_until_finished()
        if jax.process_index() == 0:
            _write_step_digests(Path(self._latest.directory) / str(int(step)))

    def _restore(self, manager: ocp.CheckpointManager, step: int, **items) -> Any:
        where = Path(manager.directory) / str(step)
        _check_step_digests(where)
        try:
            stored = manager.restore(step, args=ocp.args.Composite(
                model_config=ocp.args.JsonRestore()))
            stored_config = model_config_from_dict(stored.model_config)
        except ValueError as err:
            if "model config" in str(err):
                raise
            raise _unreadable(where, err) from err
        except Exception as err:  # orbax/tensorstore raise many kinds
            raise _unreadable(where, err) from err
        check_model_config(stored_config, self.model_config, str(where))
        try:
            return manager.restore(step, args=ocp.args.Composite(**items))
        except Exception as err:
            raise _unreadable(where, err) from err

    def restore(self, template: Any, step: int | None = None) -> Any:
        """The periodic checkpoint `step` (default: latest) shaped and placed like `template`.

        Raises ValueError when there is none, on config mismatch or unreadable data.
        """
        step = self.latest_step() if step is None else step
        if step is None or step not in self._latest.all_steps():
            raise ValueError(f"no checkpoint {step} in {self.directory / 'latest'}")
        restored = self._restore(self._latest, step,
                                 state=ocp.args.StandardRestore(_abstract(template)))
        return restored.state

    def best(self) -> tuple[int, dict] | None:
        """(step, metrics) of the best checkpoint so far, or None."""
        step = self._best.latest_step()
        if step is None:
            return None
        try:
            metrics = self._best.restore(step, args=ocp.args.Composite(
                metrics=ocp.args.JsonRestore())).metrics
        except Exception as err:
            raise _unreadable(Path(self._best.directory) / str(step), err) from err
        return step, metrics

    def save_best(self, step: int, params: Any, metrics: Mapping[str, Any]) -> None:
        """Replaces the best checkpoint with `params` of `step` and its `metrics`."""
        if int(step) in self._best.all_steps():
            self._best.delete(int(step))  # a resumed run re-saving the same epoch
        self._best.save(int(step), args=ocp.args.Composite(
            params=ocp.args.StandardSave(params),
            metrics=ocp.args.JsonSave(dict(metrics)),
            model_config=ocp.args.JsonSave(model_config_to_dict(self.model_config))),
            force=True)
        self._best.wait_until_finished()
        if jax.process_index() == 0:
            _write_step_digests(Path(self._best.directory) / str(int(step)))

    def restore_best(self, template: Any) -> Any:
        """Parameters of the best checkpoint, shaped and placed like `template`."""
        found = self.best()
        if found is None:
            raise ValueError(f"no best checkpoint in {self.directory / 'best'}")
        restored = self._restore(self._best, found[0],
                                 params=ocp.args.StandardRestore(_abstract(template)))
        return restored.params

    def close(self) -> None:
        """Waits for pending writes and releases the managers."""
        self._latest.close()
        self._best.close()


# ----------------------------------------------------------------------------- exported model


def save_model(directory, params: Mapping[str, Any], config: ModelConfig,
               storage_dtype: str = "float32") -> Path:
    """Exports {"core", "collision"} variables with their config to `directory`, atomically.

    An existing model there is replaced only once the new one is completely written.
    `storage_dtype="bfloat16"` halves the files (the paper-sized model is about 25 MB in
    float32); `load_model` casts the stored arrays back to float32.
    """
    expected = _abstract(jax.eval_shape(lambda: init_params(jax.random.key(0), config)))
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
    _write_json_atomic(staging / MODEL_CONFIG_FILE, model_config_to_dict(config))
    _write_json_atomic(staging / EXPORT_FILE, {
        "storage_dtype": storage_dtype, "sha256": _file_digests(staging, skip=EXPORT_FILE)})
    old = directory.with_name(f"{directory.name}.old-{tag}")
    if directory.exists():
        os.replace(directory, old)
    os.replace(staging, directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory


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
        raise _unreadable(directory, err) from err
    if not isinstance(storage_dtype, str) or storage_dtype not in STORAGE_DTYPES:
        raise ValueError(f"{export_path}: unknown storage_dtype {storage_dtype!r}")
    if "sha256" in export:
        _check_digests(directory, export["sha256"], export_path)
    stored = _read_model_config(config_path)
    if config is not None:
        check_model_config(stored, config, str(directory))
    template = jax.eval_shape(lambda: init_params(jax.random.key(0), stored))
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    abstract = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, storage_dtype, sharding=device), template)
    checkpointer = ocp.StandardCheckpointer()
    try:
        params = checkpointer.restore(directory / "params", abstract)
    except Exception as err:
        raise _unreadable(directory, err) from err
    finally:
        checkpointer.close()
    params = jax.tree_util.tree_map(lambda x, t: jax.numpy.asarray(x, t.dtype), params, template)
    return params, stored
