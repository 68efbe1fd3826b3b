"""The demo command runs end to end with tiny settings and reports the expected outcomes."""

import dataclasses

import numpy as np
import pytest

from envs.physics import demo
from tests.cli_checks import assert_one_line_error
from envs.world.problems import generate_problem


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_demo_runs_and_classifies(tmp_path, capsys):
    out = tmp_path / "demo.png"
    demo.main(["--objects", "3", "--seed", "1", "--out", str(out), "--backend", "c"])
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = capsys.readouterr().out.splitlines()
    rows = {line[:16].strip(): line.split()[-1] for line in lines
            if line[:16].strip() in demo.CANDIDATE_NAMES}
    assert rows == {
        "free spot": "ok",
        "inside object 1": "interpenetration",
        "off the table": "fell_off_table",
        "out of reach": "unreachable",
        "unchanged": "ok",
    }


def test_free_spot_is_free_and_on_table():
    problem = generate_problem(1, 3)
    cands = demo.demo_candidates(problem, np.random.default_rng(0))
    spot = cands[0, 0]
    assert np.all(np.abs(spot[:2] - problem.table_center) < problem.table_half_extents)
    assert np.linalg.norm(spot[:2] - problem.start_pos[1, :2]) > 0.03
    two = generate_problem(1, 2)
    one = dataclasses.replace(two, shapes=two.shapes[:1], start_pos=two.start_pos[:1],
                              goal_pos=two.goal_pos[:1], yaw=two.yaw[:1], groups=two.groups[:1])
    with pytest.raises(ValueError, match="at least 2"):
        demo.demo_candidates(one, np.random.default_rng(0))


@pytest.mark.parametrize("argv, flag", [
    (["--objects", "1"], "--objects"), (["--objects", "x"], "--objects"),
    (["--physics", "gpu"], "--physics"), (["--split", "val"], "--split"),
    (["--seed", "-1"], "--seed"), (["--no-such-flag"], "--no-such-flag")])
def test_bad_flags_exit_2_with_one_line(argv, flag, capsys):
    assert_one_line_error(demo.main, argv, capsys, flag)
