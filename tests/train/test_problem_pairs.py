"""Tests of the planner-query collision pairs: exact labels, placements, clouds, files."""

import dataclasses

import numpy as np
import pytest

from envs.world import problems
from envs.world.camera import CameraConfig
from tests.train.test_collision_data import hulls_intersect_lp
from train.data import collision as cd
from train.data import format as data_format
from train.data import mix
from train.data import jobs as data_jobs
from train.data import problem_pairs as pp

SMALL = pp.ProblemPairsConfig(seed=5, num_objects=4, min_objects=3,
                              camera=CameraConfig(width=96, height=72, num_points=32))


@pytest.fixture(scope="module")
def items():
    return [pp.make_problem_pairs(SMALL, i) for i in range(3)]


def _problem(config, index):
    n = mix.objects_in_problem(index, config.min_objects, config.num_objects)
    return problems.generate_problem(config.seed + index, n, config.split, config.problem)


def test_labels_match_lp_intersection_oracle(items):
    checked = 0
    for index, item in enumerate(items):
        problem = _problem(SMALL, index)
        for i, j, delta, d in zip(item["moved_object"], item["other_object"], item["delta"],
                                  item["distance"]):
            va = cd.world_vertices(problem.shapes[i], problem.start_pos[i] + delta,
                                   problem.yaw[i])
            vb = cd.world_vertices(problem.shapes[j], problem.start_pos[j], problem.yaw[j])
            if abs(d) > 1e-5:
                assert hulls_intersect_lp(va, vb) == (d < 0.0), (index, i, j, d)
                checked += 1
        np.testing.assert_array_equal(item["collides"], item["distance"] < 0.0)
        assert np.all(item["distance"] <= SMALL.max_distance)
    assert checked >= 30


def test_every_goal_move_collides_with_the_object_on_the_goal(items):
    for index, item in enumerate(items):
        problem = _problem(SMALL, index)
        goal = item["placement"] == pp.PLACEMENTS.index("goal")
        for i in np.unique(item["moved_object"][goal]):
            # the object standing where i must go (the goal permutes the starts)
            occupant = int(np.argmin(np.linalg.norm(problem.start_pos - problem.goal_pos[i],
                                                    axis=1)))
            rows = goal & (item["moved_object"] == i) & (item["other_object"] == occupant)
            assert rows.sum() == 1 and item["collides"][rows].all()
            np.testing.assert_allclose(item["delta"][rows][0],
                                       problem.goal_pos[i] - problem.start_pos[i], atol=1e-6)


def test_clouds_are_the_observed_clouds_moved_by_the_delta(items):
    for index, item in enumerate(items):
        problem = _problem(SMALL, index)
        for a, b, i, j, delta in zip(item["points_a"], item["points_b"], item["moved_object"],
                                     item["other_object"], item["delta"]):
            for cloud, k, shift in ((a, i, delta), (b, j, 0.0)):
                offset = np.linalg.norm((cloud - shift - problem.start_pos[k])[:, :2], axis=1)
                assert offset.max() <= problem.shapes[k].footprint_radius + 1e-3
        assert item["points_a"].shape[1:] == (32, 3)


def test_placements_and_max_distance_filter(items):
    counts = np.bincount(np.concatenate([it["placement"] for it in items]), minlength=3)
    assert np.all(counts > 0)
    tight = dataclasses.replace(SMALL, max_distance=0.005)
    fewer = pp.make_problem_pairs(tight, 1)
    assert 0 < len(fewer["distance"]) < len(items[1]["distance"])
    assert np.all(fewer["distance"] <= 0.005)


def test_seeded_and_splits_differ(items):
    again = pp.make_problem_pairs(SMALL, 1)
    for k, v in items[1].items():
        np.testing.assert_array_equal(v, again[k])
    train = pp.make_problem_pairs(dataclasses.replace(SMALL, split="train"), 1)
    assert train["problem_seed"][0] == items[1]["problem_seed"][0]
    assert not np.array_equal(train["distance"], items[1]["distance"][:len(train["distance"])])


def test_cli_writes_a_collision_dataset(tmp_path):
    out = tmp_path / "pairs"
    meta = data_jobs.main(["problem_pairs", "--out", str(out), "--num-problems", "2",
                          "--objects", "3", "--min-objects", "3", "--per-shard", "1",
                          "--no-progress"])
    assert meta["kind"] == "collision" and meta["num_shards"] == 2
    arrays = data_format.load_collision(str(out))
    assert len(arrays["collides"]) == meta["num_samples"] == meta["summary"]["num_pairs"]
    np.testing.assert_array_equal(arrays["problem_num_objects"], [3, 3])
    assert sum(meta["summary"]["pairs_by_placement"].values()) == meta["num_samples"]


def test_config_validation():
    with pytest.raises(ValueError, match="split"):
        pp.ProblemPairsConfig(split="val")
    with pytest.raises(ValueError, match="min_objects"):
        pp.ProblemPairsConfig(min_objects=9)
    with pytest.raises(ValueError, match="near_goal"):
        pp.ProblemPairsConfig(near_goal=-1)
    with pytest.raises(ValueError, match="max_distance"):
        pp.ProblemPairsConfig(max_distance=0.0)
