"""Validation of exported models per suite: `python -m train.validate`.

    python -m train.validate --models shipped=nerp_jax/default_model,tuned=runs/ft/model \
        --data data/mix/demos_test --out docs/results/validation_suites.json

Scores the core nets (f_Theta, h_Phi, pi_Omega, r_Psi) of each model on the samples of a
demonstration dataset, split by the suite of each sample's problem (`problem_suite`, see
`train.data`), with the metrics of `train.losses.core_metrics` (deterministic: dropout
off). Prints a table and writes it as a JSON table that `eval.report` renders.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
from pathlib import Path

import jax
import numpy as np

from envs import cli
from envs.world import suites
from nerp_jax.checkpoint import is_model_dir, load_model
from train.data import format as data_format
from train import losses
from train.config import LossConfig

PROG = "python -m train.validate"
# (metric key of core_metrics, column label, format)
METRICS = (("selection_accuracy", "selection accuracy", "{:.3f}"),
           ("goal_auc", "goal AUC", "{:.3f}"),
           ("delta_l2_goal", "delta L2, goal moves (cm)", "{:.2f}"),
           ("val_loss", "loss", "{:.3f}"))


@dataclasses.dataclass(frozen=True)
class ValidateArgs:
    """Which models are scored on which demonstrations."""

    models: cli.Names = ("shipped=nerp_jax/default_model",)  # NAME=EXPORTED_MODEL_DIR, one column group each
    data: str = "data/mix/demos_test"  # demonstration dataset (with problem_suite)
    eval_batch_size: int = 64  # samples per vmapped batch
    out: str = ""  # JSON table ("": print only)
    device: str = ""  # the machine named in the JSON ("": jax's default device kind)

    def __post_init__(self):
        for spec in self.models:
            name, sep, path = spec.partition("=")
            if not sep or not name or not path:
                raise ValueError(f"models entry {spec!r} is not NAME=DIRECTORY")
        if self.eval_batch_size < 1:
            raise ValueError(f"eval_batch_size must be >= 1, got {self.eval_batch_size}")


def split_by_suite(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """{suite: bool[S]} the samples of each suite present (problem_suite of problem_id)."""
    if "problem_suite" not in arrays:
        raise ValueError("the dataset has no problem_suite (made before --mix existed)")
    suite_of_problem = dict(zip(arrays["problem_index"].tolist(),
                                arrays["problem_suite"].tolist()))
    sample_suite = np.array([suite_of_problem[int(p)] for p in arrays["problem_id"]])
    names = list(suites.SUITES)
    return {names[k]: sample_suite == k for k in sorted(set(sample_suite.tolist()))}


def score(model_dir: str, arrays: dict[str, np.ndarray], rows: dict[str, np.ndarray],
          batch_size: int) -> dict[str, dict]:
    """{suite: core_metrics} of the model in `model_dir` on each suite's samples."""
    from train.loop import core_task

    params, model_config = load_model(model_dir)
    task = core_task(model_config, LossConfig(), batch_size, 0)
    out = {}
    for suite, keep in rows.items():
        subset = {k: arrays[k][keep] for k in losses.DEMO_KEYS}
        out[suite] = task.eval_fn(params["core"], subset) | {"samples": int(keep.sum())}
    return out


def run(args: ValidateArgs) -> dict:
    """Scores every model; prints the table and returns it (written to args.out if set)."""
    arrays = losses.with_select_options(data_format.load_demos(args.data))
    rows = split_by_suite(arrays)
    models = [spec.partition("=")[::2] for spec in args.models]
    scores = {name: score(path, arrays, rows, args.eval_batch_size) for name, path in models}
    columns = ["suite", "samples"] + [f"{label} ({name})" for _, label, _ in METRICS
                                      for name, _ in models]
    table = []
    for suite in rows:
        cells = [suite, str(scores[models[0][0]][suite]["samples"])]
        for key, _, fmt in METRICS:
            for name, _ in models:
                value = scores[name][suite][key]
                value = value * 100 if key == "delta_l2_goal" and value is not None else value
                cells.append("-" if value is None else fmt.format(value))
        table.append(cells)
    meta = data_format.read_meta(args.data)
    result = {
        "measured_on": datetime.date.today().isoformat(),
        "device": args.device or jax.devices()[0].device_kind,
        "source": f"python -m train.validate --data {args.data} --models "
                  f"{','.join(args.models)}",
        "notes": f"{meta['num_items']} {meta['split']}-split problems of the mixture "
                 f"{meta['config'].get('mix')!r}; core nets, dropout off",
        "columns": columns, "rows": table,
    }
    print(" | ".join(columns))
    for cells in table:
        print(" | ".join(cells))
    if args.out:
        tmp = args.out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(result, f, indent=1)
        os.replace(tmp, args.out)
    return result


def check_flags(args: ValidateArgs) -> None:
    """Raises ValueError naming the flag whose path holds nothing to score: a --models
    directory that is no exported model, a --data directory that is no demonstration
    dataset."""
    for spec in args.models:
        path = Path(spec.partition("=")[2])
        if not is_model_dir(path):
            raise ValueError(f"--models: no exported model at {path} (entry {spec!r})")
    try:
        kind = data_format.read_meta(args.data).get("kind")
    except (ValueError, OSError, json.JSONDecodeError) as err:
        raise ValueError(f"--data: {err}") from None
    if kind != "demos":
        raise ValueError(f"--data: {args.data!r} is not a demonstration dataset ({kind!r})")


def main(argv=None) -> dict:
    """Command line entry point (`python -m train.validate --help`); a bad flag exits
    with status 2 and one line on stderr, before any model is loaded."""
    return run(cli.checked(PROG, check_flags, cli.parse(
        ValidateArgs, argv, prog=PROG, description="Scores exported models per suite.")))


if __name__ == "__main__":
    main()
