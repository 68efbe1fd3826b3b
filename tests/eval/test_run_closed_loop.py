"""`eval.run_closed_loop` on problems a user made: episodes independent of the plan batch."""

from __future__ import annotations

import dataclasses

import pytest
import trimesh

from envs.world.mesh_shapes import load_mesh_shape
from envs.world.problems import generate_problem
from eval import EvalConfig, run_closed_loop
from eval.loop.loop_config import ClosedLoopConfig
from eval.loop.step import plan_rows
from nerp_jax import checkpoint
from tests.train import synthetic


@pytest.fixture(scope="module")
def tiny_model():
    return synthetic.tiny_params(), synthetic.TINY_MODEL


@pytest.fixture(scope="module")
def own_problems(tmp_path_factory):
    """Three 2-object problems whose objects are meshes from files."""
    root = tmp_path_factory.mktemp("meshes")
    paths = []
    for k, mesh in enumerate((trimesh.creation.box((0.05, 0.04, 0.06)),
                              trimesh.creation.cylinder(0.025, 0.05, sections=10))):
        paths.append(root / f"object{k}.obj")
        mesh.export(paths[-1])
    shapes = [load_mesh_shape(p, size=0.06) for p in paths]
    return [generate_problem(seed, 2, "test", shapes=shapes) for seed in (11, 12, 13)]


class _CountingBar:
    """Stands in for a tqdm bar: records every update."""

    def __init__(self):
        self.updates = []

    def update(self, n):
        self.updates.append(n)


def _comparable(episodes):
    """Episodes without wall-clock time, distances rounded to 1e-6 m: with the batched
    verification, a problem's final positions differ with the plan batch at float32
    rounding (<= 6e-8 m seen); steps, moves, events and failures must be equal."""
    def rounded(value):
        return None if value is None else round(value, 6)

    return [dataclasses.replace(e, plan_time_s=0.0,
                                max_displacement_m=rounded(e.max_displacement_m),
                                final_error_m=rounded(e.final_error_m)) for e in episodes]


def test_plan_rows_are_the_next_power_of_two_up_to_the_batch():
    assert [plan_rows(n, 16) for n in (1, 2, 3, 4, 5, 9, 16)] == [1, 2, 4, 4, 8, 16, 16]
    assert plan_rows(11, 12) == 12 and plan_rows(1, 1) == 1


@pytest.mark.slow  # three plan batches compiled
@pytest.mark.timeout(600)
def test_episodes_do_not_depend_on_the_plan_batch(tiny_model, own_problems):
    """The same problems with plan batch 1 (one problem per call) and 4 (all three in one
    call, padded to 4): the same episodes and traces."""
    runs, bars = {}, {}
    for batch in (1, 4):
        config = EvalConfig(n_rollouts=2, num_candidates=4,
                            loop=ClosedLoopConfig(plan_batch=batch))
        bars[batch] = _CountingBar()
        runs[batch] = run_closed_loop(own_problems, "nerp", config, seed=5, model=tiny_model,
                                      progress=bars[batch])
    (episodes, traces), (batched, batched_traces) = runs[1], runs[4]
    for bar in bars.values():  # in plan steps: each episode is worth its 2K budget
        assert sum(bar.updates) == 3 * 4 and len(bar.updates) > 3
    assert [e.problem_id for e in episodes] == [0, 1, 2]
    assert sum(len(t.events) for t in traces) > 3  # planned more than once per problem
    assert _comparable(episodes) == _comparable(batched)
    assert [(t.moved, t.events) for t in traces] == [(t.moved, t.events)
                                                     for t in batched_traces]


def test_expert_and_first_problem_ids(own_problems):
    bar = _CountingBar()
    episodes, traces = run_closed_loop(own_problems[:1], "expert", first_problem=7,
                                       progress=bar)
    assert bar.updates == [4]
    assert episodes[0].problem_id == 7 and episodes[0].planner == "expert"
    assert len(traces[0].moved) == episodes[0].steps
    assert run_closed_loop([], "nerp") == ([], [])


@pytest.mark.slow
def test_a_saved_model_is_loaded_from_the_config(tiny_model, own_problems, tmp_path):
    checkpoint.save_model(tmp_path / "tiny", *tiny_model)
    config = EvalConfig(checkpoint=str(tmp_path / "tiny"), n_rollouts=2, num_candidates=4)
    episodes, _ = run_closed_loop(own_problems[:1], "random", config)
    assert episodes[0].planner == "random" and episodes[0].num_objects == 2
