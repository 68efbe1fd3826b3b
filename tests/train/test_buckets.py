"""Object-count buckets: split, schedule, equal losses, bad input, a bucketed run resumes."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.models import ModelConfig, NeRPCore
from tests.train import synthetic
from train import buckets, loop, losses
from train.config import LossConfig, TrainConfig, TrainLoopConfig, validate


def scattered_demos(seed: int, num: int, slots: int, counts) -> dict[str, np.ndarray]:
    """Random demonstrations whose valid slots are scattered over `slots` slots."""
    rng = np.random.default_rng(seed)
    count = rng.choice(counts, num)
    mask = np.zeros((num, slots), bool)
    for row, c in zip(mask, count):
        row[rng.choice(slots, c, replace=False)] = True
    selected = np.array([rng.choice(np.flatnonzero(row)) for row in mask], np.int32)
    options = (np.arange(slots) == selected[:, None]) | (mask & (rng.uniform(size=mask.shape) < 0.3))
    nodes = rng.uniform(-0.3, 0.6, (num, slots, 6)).astype(np.float32)
    return {"nodes": np.where(mask[..., None], nodes, 0.0).astype(np.float32), "mask": mask,
            "selected": selected, "select_options": options,
            "delta": rng.normal(0.0, 0.1, (num, 3)).astype(np.float32),
            "goal_reached": rng.uniform(size=num) < 0.5}


def test_split_keeps_every_sample_with_its_valid_slots_first():
    data = scattered_demos(0, 60, 12, [1, 3, 4, 6, 9, 12])
    split = buckets.split_buckets(data, (3, 5, 8, 12), 12)
    counts = buckets.valid_counts(data["mask"])
    assert split.slots == (3, 5, 8, 12)
    assert sum(split.sizes) == 60
    np.testing.assert_array_equal(np.sort(np.concatenate(split.sources)), np.arange(60))
    assert split.counts() == {"3": int(np.sum(counts <= 3)), "5": int(np.sum((counts > 3) & (counts <= 5))),
                              "8": int(np.sum((counts > 5) & (counts <= 8))), "12": int(np.sum(counts > 8))}
    for slots, part, source in zip(split.slots, split.parts, split.sources):
        assert part["nodes"].shape == (len(source), slots, 6)
        for row, i in enumerate(source):
            valid = data["mask"][i]
            n = valid.sum()
            np.testing.assert_array_equal(part["mask"][row], np.arange(slots) < n)
            np.testing.assert_array_equal(part["nodes"][row, :n], data["nodes"][i, valid])
            np.testing.assert_array_equal(part["select_options"][row, :n],
                                          data["select_options"][i, valid])
            np.testing.assert_array_equal(part["nodes"][row, part["selected"][row]],
                                          data["nodes"][i, data["selected"][i]])
            assert part["delta"][row].tolist() == data["delta"][i].tolist()
        losses.check_demos(part)


def test_default_buckets_fit_the_model_and_explicit_ones_are_kept():
    assert TrainConfig().core.buckets == buckets.DEFAULT_BUCKETS == (3, 5, 8, 10, 12)
    for size, fitted in ((4, (3, 4)), (3, (3,)), (2, (2,)), (9, (3, 5, 8, 9)),
                         (16, (3, 5, 8, 10, 12, 16))):
        config = TrainConfig(model=ModelConfig(max_objects=size))
        assert config.core.buckets == fitted
        validate(config)
    explicit = TrainConfig(model=ModelConfig(max_objects=16), core=TrainLoopConfig(buckets=(4, 9)))
    assert explicit.core.buckets == (4, 9)
    with pytest.raises(ValueError, match="core.buckets.*5 slots.*max_objects=4"):
        TrainConfig(model=ModelConfig(max_objects=4), core=TrainLoopConfig(buckets=(2, 5)))


def test_bad_buckets_and_oversized_samples_raise():
    data = scattered_demos(1, 20, 6, [2, 6])
    with pytest.raises(ValueError, match="6 valid objects.*max_objects=5"):
        buckets.split_buckets(data, (2, 5), 5)
    with pytest.raises(ValueError, match=r"do not cover.*6 valid objects.*largest bucket's 4"):
        buckets.split_buckets(data, (2, 4), 8)
    for bad in ((), (3, 3), (5, 2), (0, 4)):
        with pytest.raises(ValueError, match="strictly increasing"):
            buckets.check_buckets(bad, 12)
    with pytest.raises(ValueError, match="core.buckets.*13 slots.*max_objects=12"):
        validate(dataclasses.replace(TrainConfig(), core=TrainLoopConfig(buckets=(5, 13))))
    with pytest.raises(ValueError, match="collision.buckets"):
        validate(dataclasses.replace(TrainConfig(), collision=TrainLoopConfig(buckets=(5,))))


def test_epoch_schedule_visits_every_sample_once_as_a_function_of_seed_and_epoch():
    sizes, batch = (7, 16, 1), 4
    part, index, weight = buckets.epoch_schedule(0, 1, 3, sizes, batch)
    assert len(part) == buckets.steps_per_epoch(sizes, batch) == 2 + 4 + 1
    for p, n in enumerate(sizes):
        visited = index[part == p][weight[part == p] > 0]
        np.testing.assert_array_equal(np.sort(visited), np.arange(n))
    again = buckets.epoch_schedule(0, 1, 3, sizes, batch)
    for a, b in zip((part, index, weight), again):
        np.testing.assert_array_equal(a, b)
    for other in (buckets.epoch_schedule(0, 1, 4, sizes, batch),
                  buckets.epoch_schedule(1, 1, 3, sizes, batch)):
        assert not np.array_equal(other[1], index)


SMALL = ModelConfig(hidden=16, max_objects=12, gnn_layers_per_level=1)


def test_bucketed_loss_equals_the_loss_padded_to_12_slots():
    model = NeRPCore(SMALL)
    graph = scene_graph_from_nodes(np.zeros((12, 6), np.float32), np.ones(12, bool))
    params = jax.tree.map(lambda x: x + 0.03, model.init(jax.random.key(0), graph))
    config = LossConfig()
    loss = jax.jit(lambda b, k: losses.core_loss(model, params, b, k, config)[1])
    # the reference: the code before buckets (12 slots, one scene at a time, segment max)
    padded_loss = jax.jit(lambda b, k: losses.core_loss(
        NeRPCore(SMALL, aggregation="segment"), params, b, k, config)[1])
    data = scattered_demos(2, 24, 12, [2, 3, 4, 5, 7, 8])
    key = jax.random.key(5)
    for slots, part, source in zip(*dataclasses.astuple(buckets.split_buckets(data, (5, 8), 12))):
        padded = {k: v[source] for k, v in data.items()}
        expected, got = padded_loss(padded, key), loss(part, key)
        assert part["nodes"].shape[1] == slots < 12
        for name in expected:
            np.testing.assert_allclose(got[name], expected[name], rtol=2e-5, err_msg=name)
        if slots != 5:
            continue
        # a filler of weight 0 leaves the pooled losses as they are
        filled = {k: np.concatenate([v, v[:1]]) for k, v in part.items()}
        filled["weight"] = np.r_[np.ones(len(source)), 0.0].astype(np.float32)
        weighted = loss(filled, jax.random.key(5))
        np.testing.assert_allclose(weighted["select_loss"], got["select_loss"], rtol=2e-5)
        np.testing.assert_allclose(weighted["goal_loss"], got["goal_loss"], rtol=2e-5)


class Interrupt(Exception):
    pass


def _bucketed_fit(directory, data, on_chunk=None):
    config = synthetic.tiny_train_config("unused", "unused", epochs=2)
    loop_config = dataclasses.replace(config.core, batch_size=8, log_every=2,
                                      checkpoint_every=2, eval_batch_size=16)
    task = loop.core_task(config.model, config.loss, 16, config.seed, buckets=(2, 4))
    return loop.fit(task, synthetic.tiny_params()["core"], *data, loop=loop_config,
                    optim=config.optim, seed=config.seed, directory=directory,
                    model_config=config.model, on_chunk=on_chunk)


@pytest.fixture(scope="module")
def tiny_data():
    return scattered_demos(3, 30, 4, [1, 2, 3, 4]), scattered_demos(4, 10, 4, [2, 4])


@pytest.mark.slow
def test_bucketed_run_resumes_exactly_logs_counts_and_validates_all_buckets(tmp_path,
                                                                            tiny_data):
    full = _bucketed_fit(tmp_path / "full", tiny_data)
    counts = buckets.valid_counts(tiny_data[0]["mask"])
    expected = {"2": int(np.sum(counts <= 2)), "4": int(np.sum(counts > 2))}
    assert full.bucket_counts["train"] == expected
    assert full.steps_per_epoch == buckets.steps_per_epoch(expected.values(), 8)
    records = [json.loads(line) for line in (tmp_path / "full" / loop.METRICS_FILE).open()]
    assert records[0]["kind"] == "buckets" and records[0]["train"] == expected
    assert sum(records[0]["val"].values()) == 10
    assert [r["step"] for r in records if r["kind"] == "val"] == [full.steps_per_epoch,
                                                                   2 * full.steps_per_epoch]

    def stop(step):
        if step == 4:
            raise Interrupt

    with pytest.raises(Interrupt):
        _bucketed_fit(tmp_path / "cut", tiny_data, on_chunk=stop)
    resumed = _bucketed_fit(tmp_path / "cut", tiny_data)
    assert int(resumed.state.step) == int(full.state.step) == 2 * full.steps_per_epoch
    for a, b in zip(jax.tree_util.tree_leaves(resumed.state.params),
                    jax.tree_util.tree_leaves(full.state.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    assert resumed.best_step == full.best_step
