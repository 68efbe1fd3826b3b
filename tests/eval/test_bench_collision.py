"""Tests of the u_xi benchmark: band accuracies, batching and padding, the entry point."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from eval.bench import bench_collision as bc
from nerp_jax.checkpoint import load_model
from nerp_jax.collision_check import collision_logits
from nerp_jax.config import PlanConfig
from train.data import format as data_lib
from train.data import jobs as data_jobs

# u_xi accuracy on the planner's queries, gpu and paper presets (docs/benchmarks.md)
DOCUMENTED_QUERY_ACCURACY = (0.975, 0.978)


def test_band_accuracy_matches_a_loop():
    rng = np.random.default_rng(0)
    distance = np.concatenate([rng.uniform(-0.01, 0.01, 300), np.asarray(bc.BAND_EDGES)])
    collides = distance < 0.0
    predicted = rng.random(len(distance)) < 0.7
    counts, accuracy = bc.band_accuracy(predicted, collides, distance)
    edges = [-np.inf, *bc.BAND_EDGES, np.inf]
    for k in range(len(edges) - 1):
        rows = [m for m, d in enumerate(distance) if edges[k] <= d < edges[k + 1]]
        assert counts[k] == len(rows)
        assert accuracy[k] == pytest.approx(np.mean([predicted[m] == collides[m] for m in rows]))
    counts, accuracy = bc.band_accuracy(np.ones(2, bool), np.ones(2, bool), [-0.02, -0.01])
    assert counts[0] == 2 and accuracy[0] == 1.0 and accuracy[1] is None
    assert bc.band_names()[0] == "< -5" and bc.band_names()[5] == "0..1"
    assert len(bc.band_names()) == len(bc.BAND_EDGES) + 1


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("pairs") / "problem_pairs"
    data_jobs.main(["problem_pairs", "--out", str(out), "--num-problems", "2",
                   "--objects", "3", "--min-objects", "3", "--no-progress"])
    return str(out)


@pytest.mark.slow
def test_batched_padded_logits_equal_one_call(dataset):
    params, model_config = load_model()
    data = data_lib.load_collision(dataset)
    config = PlanConfig.cpu(model=model_config)
    batched = bc.preset_logits(config, params["collision"], data["points_a"], data["points_b"],
                               batch_size=7, progress=False)
    whole = collision_logits(config, params["collision"], jnp.asarray(data["points_a"]),
                             jnp.asarray(data["points_b"]))
    np.testing.assert_allclose(batched, np.asarray(whole), rtol=1e-4, atol=1e-4)


def test_main_prints_and_writes_the_metrics(dataset, tmp_path, capsys):
    out = tmp_path / "u_xi.json"
    results = bc.main(["--data", dataset, "--presets", "cpu", "--batch-size", "16",
                       "--out", str(out), "--no-progress"])
    printed = capsys.readouterr().out
    assert "u_xi at probability 0.5" in printed and "signed distance" in printed
    (row,) = json.loads(out.read_text())
    data = data_lib.load_collision(dataset)
    assert row["preset"] == "cpu" and row["pairs"] == len(data["collides"])
    assert sum(n for n, _ in row["bands"].values()) == row["pairs"]
    assert results[(dataset, "cpu")]["collision_accuracy"] == row["collision_accuracy"]
    # The shipped u_xi on the planner's queries: accuracy 0.975 (gpu) to 0.978 (paper) over
    # 19,465 pairs (docs/benchmarks.md, results:u-xi-queries). This set is small: allow
    # three binomial standard errors of its pair count around that band.
    lo, hi = DOCUMENTED_QUERY_ACCURACY
    spread = 3 * np.sqrt(lo * (1 - lo) / row["pairs"])
    assert lo - spread <= row["collision_accuracy"] <= min(1.0, hi + spread), row


def test_bad_input_is_rejected(dataset, tmp_path):
    with pytest.raises(SystemExit):
        bc.main(["--data", dataset, "--presets", "fast"])
    with pytest.raises(SystemExit) as exit_info:  # at the command line: before any loading
        bc.main(["--data", str(tmp_path / "missing"), "--presets", "cpu"])
    assert exit_info.value.code == 2
    with pytest.raises(ValueError, match="no dataset"):
        bc.run(bc.CollisionBench(data=(str(tmp_path / "missing"),), presets=("cpu",)))
    with pytest.raises(ValueError, match="no pairs"):
        bc.preset_logits(PlanConfig.cpu(), {}, np.zeros((0, 8, 3)), np.zeros((0, 8, 3)))
