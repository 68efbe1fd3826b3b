"""Tests of the dataset format: shard round trip, resume, meta.json, demo generation."""

import dataclasses
import json
import os

import numpy as np
import pytest

from train import data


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

    return data.generate_sharded(
        str(out), kind="demos", split="train", config=config, num_items=num_items,
        items_per_shard=per_shard, make_item=make_item, progress=False,
        summarize=lambda a: {"success_rate": float(np.mean(a["problem_success"]))})


def test_shard_round_trip(tmp_path):
    arrays = toy_item(ToyConfig(), 2)
    path = str(tmp_path / data.shard_name(0))
    data.write_shard(path, arrays)
    assert not os.path.exists(path + ".tmp")
    back = data.read_shard(path)
    assert back.keys() == arrays.keys()
    for k in arrays:
        assert back[k].dtype == arrays[k].dtype
        np.testing.assert_array_equal(back[k], arrays[k])


def test_generate_and_load_concatenates_in_item_order(tmp_path):
    meta = make(tmp_path)
    assert meta["complete"] and meta["num_shards"] == 3
    assert sorted(os.listdir(tmp_path)) == ["meta.json"] + [data.shard_name(k) for k in range(3)]
    assert [s["items"] for s in meta["shards"]] == [[0, 3], [3, 6], [6, 7]]
    loaded = data.load_demos(str(tmp_path))
    expected = data.stack_items([toy_item(ToyConfig(), i) for i in range(7)])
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
    meta = data.read_meta(str(resumed))
    assert not meta["complete"] and len(meta["shards"]) == 1
    with pytest.raises(ValueError, match="incomplete"):
        data.load_demos(str(resumed))
    # A half-written shard file (only the temporary name) must be regenerated.
    (resumed / (data.shard_name(1) + ".tmp")).write_bytes(b"garbage")
    first_shard_mtime = os.path.getmtime(resumed / data.shard_name(0))
    make(resumed)
    assert os.path.getmtime(resumed / data.shard_name(0)) == first_shard_mtime  # skipped
    assert not any(f.endswith(".tmp") for f in os.listdir(resumed))
    a, b = data.load_demos(str(full)), data.load_demos(str(resumed))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert data.read_meta(str(full)) == data.read_meta(str(resumed))


def test_resume_with_other_settings_is_refused(tmp_path):
    make(tmp_path, num_items=3)
    with pytest.raises(ValueError, match="different settings.*config"):
        make(tmp_path, config=ToyConfig(seed=6), num_items=3)
    with pytest.raises(ValueError, match="num_items"):
        make(tmp_path, num_items=4)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="positive"):
        make(tmp_path, num_items=0)
    with pytest.raises(ValueError, match="missing"):
        data.load_demos(str(tmp_path / "nowhere"))
    make(tmp_path / "d", num_items=2)
    with pytest.raises(ValueError, match="not a collision dataset"):
        data.load_collision(str(tmp_path / "d"))


# ---------------------------------------------------------------- camera twin
@pytest.mark.timeout(300)
def test_c_observer_sees_the_same_pixels_as_the_mjx_camera():
    import jax

    from envs import camera, problems, scene as scene_lib

    problem = problems.generate_problem(2, 3, "test")
    scene = scene_lib.build_scene(problem)
    config = camera.CameraConfig(width=48, height=48)
    points, mask = data.observe_points_c(scene, problem.start_pos[None],
                                         np.random.default_rng(0), config, 4)
    obs = camera.observe(scene, scene_lib.object_qpos(scene, problem.start_pos),
                         jax.random.key(0), config, 4)
    np.testing.assert_array_equal(mask[0], np.asarray(obs.mask))
    for k in range(3):
        ours = np.unique(np.round(points[0, k], 4), axis=0)
        theirs = np.unique(np.round(np.asarray(obs.points[k]), 4), axis=0)
        # Both resample the same pixel hits with replacement; with P >> pixels nearly
        # every pixel shows up in both, and every point is a hit of the other's set.
        dist = np.linalg.norm(ours[:, None] - theirs[None], axis=-1).min(axis=1)
        assert np.max(dist) < 2e-4 and abs(len(ours) - len(theirs)) <= 2
