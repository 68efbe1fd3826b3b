"""The episode video's command line, its closed-loop episode and its writer (no OpenGL)."""

import numpy as np
import pytest
from PIL import Image

from envs.robot import video
from envs.world import problems, suites
from tests.cli_checks import assert_one_line_error


def test_config_takes_a_suite_and_checks_it(capsys):
    def same(a, b):
        np.testing.assert_array_equal(a.start_pos, b.start_pos)
        np.testing.assert_array_equal(a.goal_pos, b.goal_pos)
        assert [s.name for s in a.shapes] == [s.name for s in b.shapes]

    same(video.VideoConfig(suite="dense", objects=8, seed=2).problem(),
         suites.make_problems("dense", 0, 3, num_objects=8)[2])
    same(video.VideoConfig(objects=4, seed=1).problem(),  # the paper problems as before
         problems.generate_problem(suites.problem_seed(0, 1), 4, "test"))
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        video.VideoConfig(suite="nope")
    with pytest.raises(ValueError, match="suite 'dense' has 5..10 objects per problem, got 3"):
        video.VideoConfig(suite="dense", objects=3)
    with pytest.raises(SystemExit) as exit_:
        video.main(["--suite", "nope"])
    assert exit_.value.code == 2 and "unknown suite" in capsys.readouterr().err


@pytest.mark.slow  # a Panda episode; test_closed_loop runs the Panda executor by default
def test_episode_runs_the_expert_moves_with_the_panda():
    problem = suites.make_problems("small", 0, 1, num_objects=2)[0]
    calls = []
    episode = video.run_episode(problem, on_step=lambda t, m, d: calls.append(t), max_moves=1)
    assert episode.reasons == ("ok",) and len(episode.moved) == 1
    assert episode.steps == len(calls) > 0 and episode.errors[0] < 0.01
    moved = int(episode.moved[0])
    others = np.arange(problem.num_objects) != moved
    np.testing.assert_allclose(episode.positions[others], problem.start_pos[others], atol=3e-3)


def test_gif_is_written_beside_an_mp4_request_without_pyav(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_av(name, *args, **kwargs):
        if name == "av":
            raise ImportError("no PyAV")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_av)
    frames = [np.full((8, 10, 3), k * 40, np.uint8) for k in range(4)]
    path = video.write_video(frames, tmp_path / "clip.mp4", fps=10)
    assert path == tmp_path / "clip.gif"
    with Image.open(path) as gif:
        assert gif.n_frames == 4 and gif.size == (10, 8)


@pytest.mark.parametrize("argv, flag", [
    (["--suite", "nosuch"], "suite 'nosuch'"), (["--objects", "abc"], "--objects"),
    (["--seed", "-1"], "seed"), (["--fps", "0"], "fps"), (["--bogus", "1"], "--bogus")])
def test_bad_flags_exit_2_with_one_line(argv, flag, capsys):
    assert_one_line_error(video.main, argv, capsys, flag)
