"""Settles of real multi-part objects: at rest on the table in C MuJoCo, and MJX agrees."""

from __future__ import annotations

import numpy as np
import pytest

from envs.physics import settle
from envs.world import scene as scene_lib
from envs.world import suites


def _start(backend: str, num_objects: int = 4):
    problem = suites.make_problems("real", 0, 1, num_objects=num_objects)[0]
    scene = scene_lib.build_scene(problem)
    config = settle.SettleConfig(backend=backend, check_reachability=False)
    result = settle.settle_placements(scene, problem.start_pos[None], config,
                                      moved=np.array([-1]))
    return problem, result


def test_real_objects_rest_where_placed_c():
    problem, result = _start("c")
    assert result.reason_names() == ["ok"]
    assert np.abs(np.asarray(result.positions[0]) - problem.start_pos).max() < 2e-3
    assert float(result.penetration[0]) < 1e-3


@pytest.mark.gpu  # a 2 MB MJX program of a Panda scene: a quarter hour or more to compile on a CPU
def test_mjx_settle_agrees_with_c_on_real_objects():
    problem, c = _start("c", 4)
    _, m = _start("mjx", 4)
    assert m.reason_names() == c.reason_names() == ["ok"]
    assert np.abs(np.asarray(m.positions) - np.asarray(c.positions)).max() < 3e-3
