"""Trains NeRP from nothing: `python -m train.main [--flags]` (see `--help`).

`run(config)` is the library entry point. It generates any missing dataset under
`data.data_dir` (demos_train/, demos_test/, collision_train/, collision_test/; the
test splits use held-out object families), trains the core nets jointly and then u_xi,
each resumable from `run_dir/<task>/`, and exports the best-by-validation parameters of
both to `run_dir/model/` (loadable with `nerp_jax.checkpoint.load_model`). The run's
config is written to `run_dir/config.json`; rerunning in the same directory resumes and
fails with a ValueError if the config changed in a field that alters the result.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import jax
import numpy as np

from envs import cli
from nerp_jax.checkpoint import (MODEL_CONFIG_FILE, config_differences, is_model_dir, load_model,
                                 read_model_config, save_model)
from train.checkpoint import TrainCheckpointer
from nerp_jax.models import ModelConfig, init_params
from train import config as config_lib
from train import losses, sharding
from train.config import DataConfig, TrainConfig

CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.json"
MODEL_DIR = "model"


def dataset_dirs(data: DataConfig) -> dict[tuple[str, str], Path]:
    """{(task, split): dataset directory} under `data.data_dir`."""
    root = Path(data.data_dir)
    return {("core", "train"): root / "demos_train", ("core", "test"): root / "demos_test",
            ("collision", "train"): root / "collision_train",
            ("collision", "test"): root / "collision_test",
            ("collision", "queries"): root / "collision_queries_test"}


def _complete(path: Path) -> bool:
    meta = path / "meta.json"
    return meta.is_file() and json.loads(meta.read_text()).get("complete", False)


def ensure_dataset(task: str, split: str, data: DataConfig, progress: bool) -> Path:
    """Directory of the (task, split) dataset, generating or resuming it when allowed."""
    from train.data import demos as demo_data

    path = dataset_dirs(data)[(task, split)]
    if _complete(path):
        return path
    if not data.generate_if_missing:
        raise ValueError(f"no complete dataset at {path} and data.generate_if_missing is off")
    if task == "core":
        demo_config = demo_data.DemoConfig(seed=data.data_seed, split=split,
                                          num_objects=data.num_objects,
                                          min_objects=data.min_objects, physics=data.physics)
        count = data.train_problems if split == "train" else data.test_problems
        demo_data.generate_demos(str(path), demo_config, count, progress=progress,
                                workers=data.workers)
    elif split == "queries":
        from train.data.problem_pairs import ProblemPairsConfig, generate_problem_pairs

        pairs_config = ProblemPairsConfig(seed=data.data_seed, num_objects=data.num_objects,
                                          min_objects=data.min_objects or data.num_objects)
        generate_problem_pairs(str(path), pairs_config, data.collision_query_problems,
                               progress=progress, workers=data.workers)
    else:
        from train.data.collision import CollisionDataConfig, generate_collision

        count = data.collision_train_pairs if split == "train" else data.collision_test_pairs
        generate_collision(str(path), CollisionDataConfig(seed=data.data_seed, split=split),
                           count, progress=progress, workers=data.workers)
    return path


def load_task_data(task: str, data: DataConfig, progress: bool = False) -> tuple[dict, dict]:
    """(train, validation) arrays of `task`, restricted to what its loss reads."""
    splits = []
    for split in ("train", "test"):
        path = ensure_dataset(task, split, data, progress)
        splits.append(_demo_arrays(path) if task == "core"
                      else _collision_arrays(path, with_distance=split == "test"))
    return splits[0], splits[1]


def _demo_arrays(path: Path) -> dict:
    """A checked demonstration dataset, restricted to what the core nets' loss reads."""
    from train.data import format as data_format

    arrays = losses.with_select_options(data_format.load_demos(str(path)))
    losses.check_demos(arrays)
    return {k: np.asarray(arrays[k]) for k in losses.DEMO_KEYS}


def _collision_arrays(path: Path, with_distance: bool) -> dict:
    """A checked collision dataset, restricted to what u_xi's loss reads (plus the signed
    distances, when asked and present, for the banded validation metrics)."""
    from train.data import format as data_format

    arrays = data_format.load_collision(str(path))
    losses.check_collisions(arrays)
    keys = losses.COLLISION_KEYS
    if with_distance and "distance" in arrays:
        keys += ("distance",)
    return {k: np.asarray(arrays[k]) for k in keys}


def load_query_pairs(data: DataConfig, progress: bool = False) -> dict | None:
    """u_xi's second validation set: the planner's queries in `collision_query_problems`
    test problems (`train.data.problem_pairs`), or None when that is 0."""
    if data.collision_query_problems == 0:
        return None
    return _collision_arrays(ensure_dataset("collision", "queries", data, progress),
                             with_distance=True)


@functools.lru_cache(maxsize=4)
def initial_params(seed: int, model_config: ModelConfig) -> dict:
    """init_params(key(seed), model_config), computed once per process (read-only)."""
    return init_params(jax.random.key(seed), model_config)


def _check_stored_config(run_dir: Path, config: TrainConfig) -> None:
    """Raises ValueError when `run_dir` holds a run whose config differs from `config`
    in a field that alters the result."""
    path = run_dir / CONFIG_FILE
    if path.is_file():
        stored = config_lib.load_json(path)
        diffs = config_lib.differences(stored, config, ignore=config_lib.RESUMABLE_FIELDS)
        if diffs:
            raise ValueError(f"{run_dir} holds a run with another config (stored != given): "
                             f"{'; '.join(diffs)}; use a new --run-dir")


def _check_run_config(run_dir: Path, config: TrainConfig) -> None:
    _check_stored_config(run_dir, config)
    if jax.process_index() == 0:
        config_lib.save_json(run_dir / CONFIG_FILE, config)


def check_flags(config: TrainConfig) -> None:
    """The checks of `run` that need no work: raises ValueError naming the flag whose
    value cannot run (an --init-model that is no exported model, a --run-dir holding
    another run)."""
    if config.init_model and not is_model_dir(config.init_model):
        raise ValueError(f"--init-model: no exported model at {config.init_model}")
    if config.init_model:  # its nets must fit this run's model, told before any work
        stored = read_model_config(Path(config.init_model) / MODEL_CONFIG_FILE)
        if stored != config.model:
            raise ValueError(f"--init-model: {config.init_model} was built with another "
                             f"model config than this run's (--model.*): "
                             f"{'; '.join(config_differences(stored, config.model))}")
    try:
        _check_stored_config(Path(config.run_dir), config)
    except ValueError as err:
        raise ValueError(f"--run-dir: {err}") from None


def _stand_in_params(config: TrainConfig) -> dict:
    """Params of `config.init_model` by task ({} when unset); its model config must match."""
    if not config.init_model:
        return {}
    params, model_config = load_model(config.init_model)
    if model_config != config.model:
        raise ValueError(f"init_model {config.init_model!r} has another model config than this "
                         f"run: {config_lib.differences(model_config, config.model)}")
    return jax.tree.map(lambda x: np.asarray(x, np.float32), params)


def run(config: TrainConfig, mesh=None) -> dict:
    """Trains (or resumes) every task of `config`; exports the model; returns a summary."""
    from train import loop

    config_lib.validate(config)
    run_dir = Path(config.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    _check_run_config(run_dir, config)
    mesh = sharding.data_mesh() if mesh is None else mesh
    initial = initial_params(config.seed, config.model)
    stand_in = _stand_in_params(config)
    exported, summary = {}, {"devices": mesh.size, "backend": jax.default_backend(),
                             "tasks": {}}
    for name in config_lib.TASKS:
        directory = run_dir / name
        if name not in config.tasks:
            checkpointer = TrainCheckpointer(directory, config.model)
            trained = checkpointer.best() is not None
            exported[name] = (checkpointer.restore_best(initial[name]) if trained
                              else stand_in.get(name, initial[name]))
            summary["tasks"][name] = {"trained_in_this_call": False,
                                      "has_trained_params": trained or name in stand_in}
            if not trained and name in stand_in:
                summary["tasks"][name]["params_from"] = config.init_model
            continue
        train_data, val_data = load_task_data(name, config.data, config.progress)
        queries = (load_query_pairs(config.data, config.progress) if name == "collision"
                   else None)
        extra_val = {} if queries is None else {"queries": queries}
        loop_config = getattr(config, name)
        task = (loop.core_task(config.model, config.loss, loop_config.eval_batch_size,
                               config.seed, config.core.buckets or None) if name == "core" else
                loop.collision_task(config.model, config.loss, loop_config.eval_batch_size))
        began = time.perf_counter()
        start = stand_in[name] if config.finetune else initial[name]
        result = loop.fit(task, start, train_data, val_data, loop=loop_config,
                          optim=config.optim, seed=config.seed, directory=directory,
                          model_config=config.model, mesh=mesh, progress=config.progress,
                          extra_val=extra_val)
        exported[name] = sharding.to_host(result.best_params)
        epochs = result.epoch_seconds
        summary["tasks"][name] = {
            "trained_in_this_call": True, "has_trained_params": result.best_step is not None,
            **({"finetuned_from": config.init_model} if config.finetune else {}),
            "num_train": len(next(iter(train_data.values()))),
            "num_val": len(next(iter(val_data.values()))),
            **{f"num_val_{k}": len(v["collides"]) for k, v in extra_val.items()},
            **({"bucket_counts": result.bucket_counts} if result.bucket_counts else {}),
            "steps_per_epoch": result.steps_per_epoch, "best_step": result.best_step,
            "best_metrics": result.best_metrics, "seconds": time.perf_counter() - began,
            # the first epoch of a call includes compilation
            "first_epoch_seconds": epochs[0] if epochs else None,
            "later_epoch_seconds_mean": float(np.mean(epochs[1:])) if len(epochs) > 1 else None,
        }
    if jax.process_index() == 0:
        save_model(run_dir / MODEL_DIR, sharding.to_host(exported), config.model,
                   storage_dtype=config.export_dtype)
        (run_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: Sequence[str] | None = None) -> dict:
    """Parses flags (`--help` lists them), trains, prints the summary as JSON. A bad flag
    exits with status 2 and one line on stderr, before any work."""
    config = cli.checked(config_lib.PROG, check_flags, config_lib.parse_args(argv))
    sharding.maybe_initialize_distributed()
    summary = run(config)
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
