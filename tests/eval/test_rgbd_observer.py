"""eval.loop.rgbd_observer: the RGB-D observer's bookkeeping, and its flags."""

import numpy as np
import pytest

from envs.world import camera, problems, scene as scene_lib
from eval.loop import episode
from eval.loop.loop_config import ClosedLoopConfig
from eval.loop.observations import Observer, make_observer
from eval.loop.step import Targets


@pytest.fixture(scope="module")
def problem_and_scene():
    problem = problems.generate_problem(3, 5, "test")
    return problem, scene_lib.build_scene(problem)


def test_without_noise_slot_k_is_object_k_as_on_the_direct_path(problem_and_scene):
    problem, scene = problem_and_scene
    config = camera.CameraConfig()
    rgbd = make_observer("rgbd", [scene], 0, [0], config, 5)
    direct = make_observer("direct", [scene], 0, [0], config, 5)
    assert isinstance(direct, Observer) and direct.owners([0]) is None
    assert not rgbd.second_opinion and not getattr(direct, "second_opinion", False)  # as before
    targets = Targets([rgbd.observe(0, problem.goal_pos)], [None], None)
    batch = episode.init([problem], [10], [5], 0.005, 5)
    rows, current, call_targets, lost = rgbd.views(batch, [0], targets)
    assert rows == [0] and not lost
    np.testing.assert_array_equal(rgbd.owners([0])[0], np.arange(5))
    reference = direct.observe(0, problem.start_pos)
    gap = np.linalg.norm(np.asarray(current[0].centroids()) - np.asarray(reference.centroids()),
                         axis=1)
    assert gap.max() < 0.006  # within a pixel's footprint
    goal_gap = np.asarray(call_targets.observations[0].centroids()) - np.asarray(
        direct.observe(0, problem.goal_pos).centroids())
    assert np.abs(goal_gap).max() < 0.006


def test_noisy_slots_name_the_objects_they_cover(problem_and_scene):
    problem, scene = problem_and_scene
    rgbd = make_observer("rgbd", [scene], 1, [0], camera.CameraConfig(), 5, "harsh")
    assert rgbd.slots == 8  # spare slots for extra segments
    assert rgbd.second_opinion  # nudges reconsidered (eval.loop.nudges)
    targets = Targets([rgbd.observe(0, problem.goal_pos)], [None], None)
    batch = episode.init([problem], [10], [5], 0.005, 5)
    for _ in range(3):
        rows, current, _, _ = rgbd.views(batch, [0], targets)
        owners, obs = rgbd.owners([0])[0], current[0]
        mask = np.asarray(obs.mask)
        assert np.all(owners[~mask] == -1)
        slots = np.flatnonzero(mask & (owners >= 0))
        truth = np.asarray(problem.start_pos)[owners[slots], :2]
        assert np.all(np.linalg.norm(np.asarray(obs.centroids())[slots, :2] - truth, axis=1) < 0.1)


def test_observer_flags():
    assert ClosedLoopConfig(observer="rgbd", segmentation_noise="realistic").observer == "rgbd"
    with pytest.raises(ValueError, match="--observer rgbd"):
        ClosedLoopConfig(segmentation_noise="mild")
    with pytest.raises(ValueError, match="one of"):
        ClosedLoopConfig(observer="rgbd", segmentation_noise="awful")
    with pytest.raises(ValueError, match="observer must be one of"):
        ClosedLoopConfig(observer="lidar")


def test_rollout_takes_the_flags():
    from eval.loop import rollout

    loop = rollout.parse_args(["--observer", "rgbd", "--segmentation-noise", "harsh"]).loop
    assert (loop.observer, loop.segmentation_noise) == ("rgbd", "harsh")
