"""The product's closed loop with the shipped model: camera -> `nerp_jax.plan` (given the
table) -> teleport and C physics settle, until every object is at its target. One small
swap and one paper problem of 5 objects here, one dense table in the slow tier."""

from __future__ import annotations

import pytest

from envs.world import suites
from eval import EvalConfig, run_closed_loop
from nerp_jax.checkpoint import load_model


def _solves(suite: str, objects: int, index: int):
    problem = suites.make_problems(suite, 0, 1, objects, index)
    config = EvalConfig(suite=suite, object_counts=(objects,), progress=False)
    episodes, traces = run_closed_loop(problem, "nerp", config, seed=0, first_problem=index,
                                       model=load_model())
    episode = episodes[0]
    assert episode.failure is None, (episode, traces[0].events)
    assert episode.max_displacement_m <= 0.005
    return episode


@pytest.mark.timeout(600)
@pytest.mark.parametrize("suite,objects,index", [
    ("small", 2, 0), pytest.param("paper", 5, 0, marks=pytest.mark.slow)])
def test_shipped_model_solves_in_the_closed_loop(suite, objects, index):
    _solves(suite, objects, index)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_shipped_model_solves_a_dense_table():
    _solves("dense", 8, 0)
