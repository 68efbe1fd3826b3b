"""Training checkpoints of one task: periodic and best-by-validation (orbax).

The directory layout and the integrity checks are described in `nerp_jax.checkpoint`,
which also holds the exported models that the planner loads.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Mapping

import jax
import orbax.checkpoint as ocp

from nerp_jax.checkpoint import (MODEL_CONFIG_FILE, abstract_tree, check_digests,
                                 check_model_config, file_digests, model_config_from_dict,
                                 model_config_to_dict, read_model_config, restore_or_raise,
                                 unreadable_error,
                                 write_json_atomic)
from nerp_jax.models import ModelConfig


STEP_DIGESTS_FILE = "digests.json"


def _write_step_digests(step_dir: Path) -> None:
    write_json_atomic(step_dir / STEP_DIGESTS_FILE,
                       {"sha256": file_digests(step_dir, skip=STEP_DIGESTS_FILE)})


def _check_step_digests(step_dir: Path) -> None:
    path = step_dir / STEP_DIGESTS_FILE
    if not path.is_file():
        return
    try:
        recorded = json.loads(path.read_text())["sha256"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError, KeyError) as err:
        raise ValueError(f"cannot restore checkpoint {step_dir}: it is corrupt, truncated "
                         f"or incomplete (cannot read {path}: {err})") from err
    check_digests(step_dir, recorded, path)


def _check_steps_visible(directory: Path, steps) -> None:
    """Raises ValueError naming the first step directory under `directory` (a name that
    is an integer) that is not among orbax's `steps`."""
    hidden = sorted(int(p.name) for p in directory.iterdir()
                    if p.is_dir() and p.name.isdigit() and int(p.name) not in set(steps)) \
        if directory.is_dir() else []
    if hidden:
        raise ValueError(f"cannot restore checkpoint {directory / str(hidden[0])}: it is "
                         "corrupt, truncated or incomplete (orbax does not list it as a "
                         "finished step)")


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
            check_model_config(read_model_config(config_path), model_config, str(self.directory))
        else:
            write_json_atomic(config_path, model_config_to_dict(model_config))

        def manager(name: str, keep: int) -> ocp.CheckpointManager:
            _remove_unfinished_saves(self.directory / name)
            options = ocp.CheckpointManagerOptions(
                max_to_keep=keep, create=True, cleanup_tmp_directories=True,
                enable_async_checkpointing=False)
            return ocp.CheckpointManager(self.directory / name, options=options)

        self._latest = manager("latest", max_to_keep)
        self._best = manager("best", 1)

    def latest_step(self) -> int | None:
        """Step of the newest complete periodic checkpoint, or None (no step saved).

        Raises ValueError when a step directory on disk is one orbax cannot see (damage
        hid it), rather than answering an older step or None."""
        _check_steps_visible(Path(self._latest.directory), self._latest.all_steps())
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
        stored = restore_or_raise(lambda: manager.restore(step, args=ocp.args.Composite(
            model_config=ocp.args.JsonRestore())), where)
        try:
            stored_config = model_config_from_dict(stored.model_config)
        except ValueError as err:
            if "model config" in str(err):
                raise
            raise unreadable_error(where, err) from err
        except Exception as err:  # a malformed stored config
            raise unreadable_error(where, err) from err
        check_model_config(stored_config, self.model_config, str(where))
        return restore_or_raise(lambda: manager.restore(step, args=ocp.args.Composite(**items)),
                                where)

    def restore(self, template: Any, step: int | None = None) -> Any:
        """The periodic checkpoint `step` (default: latest) shaped and placed like `template`.

        Raises ValueError when there is none, on config mismatch or unreadable data.
        """
        step = self.latest_step() if step is None else step
        if step is None or step not in self._latest.all_steps():
            raise ValueError(f"no checkpoint {step} in {self.directory / 'latest'}")
        restored = self._restore(self._latest, step,
                                 state=ocp.args.StandardRestore(abstract_tree(template)))
        return restored.state

    def best(self) -> tuple[int, dict] | None:
        """(step, metrics) of the best checkpoint so far, or None."""
        step = self._best.latest_step()
        if step is None:
            return None
        restored = restore_or_raise(lambda: self._best.restore(step, args=ocp.args.Composite(
            metrics=ocp.args.JsonRestore())), Path(self._best.directory) / str(step))
        return step, restored.metrics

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
                                 params=ocp.args.StandardRestore(abstract_tree(template)))
        return restored.params

    def close(self) -> None:
        """Waits for pending writes and releases the managers."""
        self._latest.close()
        self._best.close()


# ----------------------------------------------------------------------------- exported model


