"""Settles of real multi-part objects: at rest on the table in C MuJoCo, and MJX agrees."""

from __future__ import annotations

import numpy as np
import pytest

from envs.physics import settle
from envs.world import scene as scene_lib
from envs.world import suites
from envs.world.problems import generate_problem
from envs.world.real_objects import sample_real_shape


def _start(backend: str, num_objects: int = 4, fast_compile: bool = False):
    """(problem, SettleResult of its start arrangement): the real suite's first test problem
    of 4 or more objects; fewer (below the suite's range): a problem of real test meshes."""
    if num_objects >= 4:
        problem = suites.make_problems("real", 0, 1, num_objects=num_objects)[0]
    else:
        rng = np.random.default_rng(0)
        shapes = [sample_real_shape(rng, "test") for _ in range(num_objects)]
        problem = generate_problem(0, num_objects, "test", shapes=shapes)
    scene = scene_lib.build_scene(problem)
    config = settle.SettleConfig(backend=backend, check_reachability=False,
                                 fast_compile=fast_compile)
    result = settle.settle_placements(scene, problem.start_pos[None], config,
                                      moved=np.array([-1]))
    return problem, result


def test_real_objects_rest_where_placed_c():
    problem, result = _start("c")
    assert result.reason_names() == ["ok"]
    assert np.abs(np.asarray(result.positions[0]) - problem.start_pos).max() < 2e-3
    assert float(result.penetration[0]) < 1e-3


@pytest.mark.parametrize("num_objects", [
    pytest.param(2, marks=[pytest.mark.mjx, pytest.mark.timeout(1200)]),  # small: the CPU's mjx tier
    pytest.param(4, marks=[pytest.mark.gpu, pytest.mark.timeout(1800)])])  # full size: GPU only
def test_mjx_settle_agrees_with_c_on_real_objects(num_objects):
    problem, c = _start("c", num_objects)
    _, m = _start("mjx", num_objects, fast_compile=num_objects < 4)
    assert m.reason_names() == c.reason_names() == ["ok"]
    assert np.abs(np.asarray(m.positions) - np.asarray(c.positions)).max() < 3e-3
