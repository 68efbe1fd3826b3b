"""Accuracy of the collision net u_xi on collision datasets, as the planner runs it.

    python -m eval.bench.bench_collision --data data/mixed/collision_test data/problem_pairs_test
    python -m eval.bench.bench_collision --data DIR --presets dense,gpu --out results/u_xi.json

For every dataset and planner preset (`nerp_jax.config.PRESETS`: the points per object and
the layers' dtype u_xi plans with; paper and dense plan u_xi alike) it prints accuracy,
precision and recall at probability 0.5, the accuracy within 5 mm of contact and farther, and the accuracy per
band of exact signed distance. Datasets are the synthetic contact pairs of
`train.data.collision` or the planner's queries of `train.data.problem_pairs`
(`python -m train.data problem_pairs`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from envs import cli
from eval.loop import cli as eval_cli
from eval.loop.metrics import text_table
from nerp_jax.checkpoint import load_model
from nerp_jax.collision_check import collision_logits
from nerp_jax.config import PRESETS, PlanConfig
from train.data import format as data_lib
from train.config import LossConfig
from train.losses import check_collisions, collision_metrics

# Signed-distance band edges (m): overlaps below 0, gaps above.
BAND_EDGES = (-0.005, -0.003, -0.002, -0.001, 0.0, 0.001, 0.002, 0.003, 0.005)


def band_names(edges=BAND_EDGES) -> list[str]:
    """Names of the len(edges) + 1 bands, in millimetres ("< -5", "-5..-3", ..., "> 5")."""
    mm = [f"{1000 * e:g}" for e in edges]
    return [f"< {mm[0]}"] + [f"{a}..{b}" for a, b in zip(mm, mm[1:])] + [f"> {mm[-1]}"]


def band_accuracy(predicted: np.ndarray, collides: np.ndarray, distance: np.ndarray,
                  edges=BAND_EDGES) -> tuple[list[int], list[float | None]]:
    """(pairs, accuracy) per signed-distance band of `edges` (m); None where a band is empty.

    predicted, collides bool[M]; distance f[M] (m). A pair on an edge joins the band above.
    """
    band = np.searchsorted(np.asarray(edges), np.asarray(distance), side="right")
    right = np.asarray(predicted) == np.asarray(collides)
    counts = np.bincount(band, minlength=len(edges) + 1)
    return counts.tolist(), [float(np.mean(right[band == k])) if counts[k] else None
                             for k in range(len(edges) + 1)]


def preset_logits(config: PlanConfig, params, points_a: np.ndarray, points_b: np.ndarray,
                  batch_size: int = 1024, progress: bool = True) -> np.ndarray:
    """f32[M] u_xi logits of M pairs f32[M,P,3], as `nerp_jax.plan` computes them."""
    if len(points_a) == 0:
        raise ValueError("no pairs to evaluate")
    run = jax.jit(lambda a, b: collision_logits(config, params, a, b))
    out = []
    for first in tqdm(range(0, len(points_a), batch_size), disable=not progress,
                      desc="u_xi", unit="batch"):
        a, b = points_a[first:first + batch_size], points_b[first:first + batch_size]
        pad = batch_size - len(a)  # one compiled shape: pad the last batch
        a, b = (np.concatenate([x, np.repeat(x[-1:], pad, 0)]) for x in (a, b))
        out.append(np.asarray(run(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)),
                              np.float32)[:batch_size - pad])
    return np.concatenate(out)


def evaluate(config: PlanConfig, params, data: dict, batch_size: int = 1024,
             progress: bool = True) -> dict:
    """Metrics of u_xi (planned with `config`) on a loaded collision dataset `data`."""
    logits = preset_logits(config, params, data["points_a"], data["points_b"], batch_size,
                           progress)
    if not np.all(np.isfinite(logits)):
        raise ValueError("u_xi returned non-finite logits")
    loss_config = LossConfig()  # threshold 0.5 and the 5 mm near-contact band
    metrics = collision_metrics(logits, data["collides"], loss_config, data["distance"])
    counts, accuracy = band_accuracy(logits > 0.0, data["collides"], data["distance"])
    near = np.abs(data["distance"]) <= loss_config.collision_near_band
    return metrics | {"pairs": int(len(logits)), "collide_rate": float(np.mean(data["collides"])),
                      "near_rate": float(np.mean(near)),
                      "bands": dict(zip(band_names(), zip(counts, accuracy)))}


def _fmt(value, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def format_tables(results: dict) -> str:
    """The metrics table and the per-band accuracy table of {(dataset, preset): metrics}."""
    header = ["dataset", "preset", "pairs", "collide", "near", "accuracy", "precision",
              "recall", "acc near", "acc far"]
    lines = [[d, p, str(m["pairs"]), _fmt(m["collide_rate"], 2), _fmt(m["near_rate"], 2),
              _fmt(m["collision_accuracy"]), _fmt(m["collision_precision"]),
              _fmt(m["collision_recall"]), _fmt(m["collision_accuracy_near"]),
              _fmt(m["collision_accuracy_far"])] for (d, p), m in results.items()]
    bands = band_names()
    band_lines = [[d, p, *(f"{_fmt(a)} ({n})" for n, a in m["bands"].values())]
                  for (d, p), m in results.items()]
    return (text_table(header, lines, "u_xi at probability 0.5") + "\n\n" +
            text_table(["dataset", "preset", *bands], band_lines,
                        "accuracy (pairs) by exact signed distance, mm (negative: overlap)"))


@dataclasses.dataclass(frozen=True)
class CollisionBench:
    """Accuracy of the collision net u_xi on collision datasets, as the planner runs it."""

    data: tuple[str, ...]  # collision dataset directories (train.data collision or problem_pairs)
    checkpoint: str | None = None  # exported model directory (None: the shipped model)
    presets: cli.Names = ("paper", "gpu")  # planner presets u_xi runs as (of PRESETS)
    batch_size: int = 1024  # pairs per u_xi call
    out: str | None = None  # write the metrics here as JSON (None: print only)
    progress: bool = True  # show a progress bar

    def __post_init__(self):
        unknown = sorted(set(self.presets) - set(PRESETS))
        if unknown or not self.presets:
            raise ValueError(f"presets must name some of {', '.join(PRESETS)}, got "
                             f"{self.presets!r}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {self.batch_size}")


def run(bench: CollisionBench) -> dict:
    """Metrics per (dataset, preset); prints the tables and writes `bench.out`."""
    params, model_config = load_model(bench.checkpoint)
    results = {}
    for directory in bench.data:
        data = data_lib.load_collision(directory)
        check_collisions(data)
        if "distance" not in data:
            raise ValueError(f"{directory!r} has no signed distances (the 'distance' array)")
        for name in bench.presets:
            config = getattr(PlanConfig, name)(model=model_config)
            results[(directory, name)] = evaluate(
                config, params["collision"], data, bench.batch_size, bench.progress)
    print(format_tables(results))
    if bench.out:
        Path(bench.out).parent.mkdir(parents=True, exist_ok=True)
        Path(bench.out).write_text(json.dumps(
            [{"dataset": d, "preset": p, **m} for (d, p), m in results.items()], indent=2))
    return results


PROG = "python -m eval.bench.bench_collision"


def parse_args(argv=None) -> CollisionBench:
    """The CollisionBench of a `python -m eval.bench.bench_collision` command line."""
    return cli.parse(CollisionBench, argv, prog=PROG)


def main(argv=None) -> dict:
    """Command line entry point (`python -m eval.bench.bench_collision --help`); a missing
    dataset or model directory: one line naming the flag, exit status 2."""
    bench = parse_args(argv)
    eval_cli.check_dirs(PROG, "--data", bench.data)
    eval_cli.check_model_dir(PROG, "--checkpoint", bench.checkpoint)
    return run(bench)


if __name__ == "__main__":
    main()
