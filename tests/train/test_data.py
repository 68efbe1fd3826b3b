"""Tests of the dataset format: shard round trip, resume, meta.json, demo generation."""

import dataclasses
import json
import os

import numpy as np
import pytest

from train.data import format as data_format
from train.data import demos as demo_data
from train.data import shards


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    seed: int = 5  # seed of item 0
    max_objects: int = 3  # padded slots


def toy_item(config, i):
    """A synthetic problem: 0-3 samples drawn only from seed + i."""
    rng = np.random.default_rng(config.seed + i)
    s = int(rng.integers(0, 4))
    return {
        "nodes": rng.normal(size=(s, config.max_objects, 6)).astype(np.float32),
        "selected": rng.integers(0, config.max_objects, size=s).astype(np.int32),
        "cur_points": rng.normal(size=(s, config.max_objects, 4, 3)).astype(np.float16),
        "problem_id": np.full(s, i, np.int32),
        "problem_index": np.array([i], np.int32),
        "problem_success": np.array([s > 0]),
    }


def make(out, config=ToyConfig(), num_items=7, per_shard=3, fail_at=None):
    def make_item(i):
        if fail_at is not None and i == fail_at:
            raise KeyboardInterrupt("simulated interruption")
        return toy_item(config, i)

    return shards.generate_sharded(
        str(out), kind="demos", split="train", config=config, num_items=num_items,
        items_per_shard=per_shard, make_item=make_item, progress=False,
        summarize=lambda a: {"success_rate": float(np.mean(a["problem_success"]))})


def test_shard_round_trip(tmp_path):
    arrays = toy_item(ToyConfig(), 2)
    path = str(tmp_path / data_format.shard_name(0))
    data_format.write_shard(path, arrays)
    assert not os.path.exists(path + ".tmp")
    back = data_format.read_shard(path)
    assert back.keys() == arrays.keys()
    for k in arrays:
        assert back[k].dtype == arrays[k].dtype
        np.testing.assert_array_equal(back[k], arrays[k])


def test_generate_and_load_concatenates_in_item_order(tmp_path):
    meta = make(tmp_path)
    assert meta["complete"] and meta["num_shards"] == 3
    assert sorted(os.listdir(tmp_path)) == ["meta.json"] + [data_format.shard_name(k) for k in range(3)]
    assert [s["items"] for s in meta["shards"]] == [[0, 3], [3, 6], [6, 7]]
    loaded = data_format.load_demos(str(tmp_path))
    expected = data_format.stack_items([toy_item(ToyConfig(), i) for i in range(7)])
    for k in expected:
        np.testing.assert_array_equal(loaded[k], expected[k])
    assert meta["num_samples"] == len(loaded["selected"])
    assert meta["summary"]["success_rate"] == pytest.approx(np.mean(expected["problem_success"]))
    on_disk = json.loads((tmp_path / "meta.json").read_text())
    assert on_disk["config"] == {"seed": 5, "max_objects": 3} and on_disk["split"] == "train"


def test_resume_equals_uninterrupted_run(tmp_path):
    full, resumed = tmp_path / "full", tmp_path / "resumed"
    make(full)
    with pytest.raises(KeyboardInterrupt):
        make(resumed, fail_at=4)  # dies inside shard 1
    meta = data_format.read_meta(str(resumed))
    assert not meta["complete"] and len(meta["shards"]) == 1
    with pytest.raises(ValueError, match="incomplete"):
        data_format.load_demos(str(resumed))
    # A half-written shard file (only the temporary name) must be regenerated.
    (resumed / (data_format.shard_name(1) + ".tmp")).write_bytes(b"garbage")
    first_shard_mtime = os.path.getmtime(resumed / data_format.shard_name(0))
    make(resumed)
    assert os.path.getmtime(resumed / data_format.shard_name(0)) == first_shard_mtime  # skipped
    assert not any(f.endswith(".tmp") for f in os.listdir(resumed))
    a, b = data_format.load_demos(str(full)), data_format.load_demos(str(resumed))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert data_format.read_meta(str(full)) == data_format.read_meta(str(resumed))


def test_resume_with_other_settings_is_refused(tmp_path):
    make(tmp_path, num_items=3)
    with pytest.raises(ValueError, match=r"other settings \(config\.seed: 5 -> 6\)"):
        make(tmp_path, config=ToyConfig(seed=6), num_items=3)
    with pytest.raises(ValueError, match="num_items"):
        make(tmp_path, num_items=4)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="positive"):
        make(tmp_path, num_items=0)
    with pytest.raises(ValueError, match="missing"):
        data_format.load_demos(str(tmp_path / "nowhere"))
    make(tmp_path / "d", num_items=2)
    with pytest.raises(ValueError, match="not a collision dataset"):
        data_format.load_collision(str(tmp_path / "d"))


# ---------------------------------------------------------------- demonstrations
DEMO_CONFIG = demo_data.DemoConfig(seed=40, split="test", num_objects=3, max_objects=4,
                              points_store=16)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    demo_data.generate_demos(str(out), DEMO_CONFIG, num_problems=2, problems_per_shard=1,
                        progress=False)
    return out


@pytest.mark.timeout(300)
def test_demo_samples_follow_the_expert(demo_dir):
    meta = data_format.read_meta(str(demo_dir))
    d = data_format.load_demos(str(demo_dir))
    s = meta["num_samples"]
    assert meta["complete"] and meta["summary"]["num_problems"] == 2 and s == len(d["selected"])
    assert d["nodes"].shape == (s, 4, 6) and d["mask"].shape == (s, 4)
    assert d["cur_points"].shape == (s, 4, 16, 3) and d["cur_points"].dtype == np.float16
    assert d["tgt_points"].shape == (s, 4, 16, 3)
    # Padding slot: masked, all zeros.
    assert not d["mask"][:, 3].any() and not np.any(d["nodes"][:, 3]) \
        and not np.any(d["cur_points"][:, 3])
    assert d["mask"][:, :3].all()
    ok = d["problem_success"]
    assert np.sum(d["problem_num_steps"][ok]) == s  # failed problems store no samples
    assert np.all(d["problem_num_steps"][ok] >= d["problem_optimal_length"][ok])
    for pid in np.unique(d["problem_id"]):
        rows = np.flatnonzero(d["problem_id"] == pid)
        np.testing.assert_array_equal(d["step"][rows], np.arange(len(rows)))
        pos, goal = d["true_pos"][rows], d["goal_pos"][rows]
        sel = d["selected"][rows]
        after = np.concatenate([pos[1:], goal[:1]])  # the last move reaches the goal layout
        moved_after = after[np.arange(len(rows)), sel]
        np.testing.assert_allclose(pos[np.arange(len(rows)), sel] + d["delta"][rows],
                                   moved_after, atol=0.006)
        reached = np.linalg.norm(moved_after - goal[np.arange(len(rows)), sel], axis=1) < 0.0051
        np.testing.assert_array_equal(d["goal_reached"][rows], reached)
        assert d["goal_reached"][rows][-1]
    # Observed centroids sit above the true bottom-centres (partial top-down clouds).
    valid = d["mask"]
    err = np.linalg.norm(d["nodes"][..., :2] - d["true_pos"][..., :2], axis=-1)[valid]
    assert np.max(err) < 0.02
    err_t = np.linalg.norm(d["nodes"][..., 3:5] - d["goal_pos"][..., :2], axis=-1)[valid]
    assert np.max(err_t) < 0.02
    assert np.all(d["nodes"][..., 2][valid] > 0.4)


@pytest.mark.timeout(300)
def test_demo_resume_equals_uninterrupted(demo_dir, tmp_path, monkeypatch):
    original = demo_data.make_demo_items

    def dies_on_second(config, first, stop, bar=None):
        if first <= 1 < stop:
            raise KeyboardInterrupt("simulated interruption")
        return original(config, first, stop, bar)

    monkeypatch.setattr(demo_data, "make_demo_items", dies_on_second)
    with pytest.raises(KeyboardInterrupt):
        demo_data.generate_demos(str(tmp_path), DEMO_CONFIG, 2, 1, progress=False)
    monkeypatch.setattr(demo_data, "make_demo_items", original)
    demo_data.generate_demos(str(tmp_path), DEMO_CONFIG, 2, 1, progress=False)
    a, b = data_format.load_demos(str(demo_dir)), data_format.load_demos(str(tmp_path))
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.timeout(300)
def test_lockstep_items_equal_one_at_a_time(demo_dir):
    lockstep = demo_data.make_demo_items(DEMO_CONFIG, 0, 2)  # both problems in one lockstep
    stored = data_format.load_demos(str(demo_dir))  # shards of one problem each
    for index, item in enumerate(lockstep):
        alone = demo_data.make_demo_item(DEMO_CONFIG, index)
        assert item.keys() == alone.keys()
        for k in item:
            np.testing.assert_array_equal(item[k], alone[k], err_msg=k)
        rows = stored["problem_id"] == index
        np.testing.assert_array_equal(item["selected"], stored["selected"][rows])


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_mjx_observer_agrees_with_c(demo_dir):
    config = dataclasses.replace(DEMO_CONFIG, observer="mjx")
    mjx_item = demo_data.make_demo_item(config, 0)
    c = data_format.load_demos(str(demo_dir))
    rows = c["problem_id"] == 0
    np.testing.assert_array_equal(mjx_item["selected"], c["selected"][rows])
    np.testing.assert_array_equal(mjx_item["mask"], c["mask"][rows])
    np.testing.assert_allclose(mjx_item["delta"], c["delta"][rows], atol=1e-6)
    # Same pixels, different resampling of them: centroids agree to a few millimetres.
    np.testing.assert_allclose(mjx_item["nodes"], c["nodes"][rows], atol=0.006)


@pytest.mark.timeout(300)
def test_mixed_object_counts_cycle_and_pad():
    config = dataclasses.replace(DEMO_CONFIG, min_objects=2)
    assert [config.objects_of(i) for i in range(5)] == [2, 3, 2, 3, 2]
    assert [DEMO_CONFIG.objects_of(i) for i in range(3)] == [3, 3, 3]
    item = demo_data.make_demo_item(config, 2)  # a 2-object problem in 4 slots
    assert item["problem_num_objects"].tolist() == [2]
    assert len(item["selected"]) >= 2 and item["nodes"].shape[1:] == (4, 6)
    assert item["mask"][:, :2].all() and not item["mask"][:, 2:].any()
    assert set(item["selected"].tolist()) <= {0, 1}


def test_demo_config_validation():
    with pytest.raises(ValueError, match="max_objects"):
        demo_data.DemoConfig(num_objects=5, max_objects=3)
    with pytest.raises(ValueError, match="min_objects"):
        demo_data.DemoConfig(num_objects=5, min_objects=6)
    with pytest.raises(ValueError, match="min_objects"):
        demo_data.DemoConfig(num_objects=5, min_objects=1)
    with pytest.raises(ValueError, match="physics"):
        demo_data.DemoConfig(physics="gpu")
    with pytest.raises(ValueError, match="split"):
        demo_data.DemoConfig(split="val")
