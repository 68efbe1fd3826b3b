"""The whole closed loop on tiny problems: every planner, JSON, tables and plan strips."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from eval.loop import closed_loop, episode, executors, planners
from eval.loop.evaluate import EvalConfig, evaluate
from eval.loop.loop_config import ClosedLoopConfig
from eval.loop.metrics import FAILURE_CAUSES
from nerp_jax import checkpoint
from tests.train import synthetic
from envs.world import suites


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "tiny"
    checkpoint.save_model(path, synthetic.tiny_params(), synthetic.TINY_MODEL)
    return str(path)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_every_planner_runs_the_loop_and_writes_results(tiny_model, tmp_path):
    config = EvalConfig(object_counts=(3,), planners=tuple(planners.PLANNERS), problems=2,
                        seeds=(0,), checkpoint=tiny_model, n_rollouts=2, num_candidates=4,
                        out_dir=str(tmp_path), strips=1, progress=False,
                        loop=ClosedLoopConfig(plan_batch=2))
    result = evaluate(config)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    episodes = [json.loads(line) for line in lines]
    assert len(episodes) == 2 * len(planners.PLANNERS)
    for e in episodes:
        assert e["num_objects"] == 3 and e["optimal_length"] == 4  # derangement of 3: 3 + 1
        assert 0 <= e["steps"] <= 2 * 3
        assert e["failure"] is None or e["failure"] in FAILURE_CAUSES
        assert (e["failure"] is None) == (e["max_displacement_m"] <= 0.005)
    expert = [e for e in episodes if e["planner"] == "expert"]
    assert all(e["failure"] is None and e["steps"] == 4 for e in expert)  # optimal
    summary = json.loads((tmp_path / "summary.json").read_text())["summary"]
    assert summary["expert/3"]["success_rate_5mm"][0] == 100.0
    assert summary["expert/3"]["devices"] == ["cpu: cpu"]  # where the episodes were planned
    assert all(e["device"] == "cpu: cpu" for e in episodes)
    assert "Model-based expert" in result["tables"] and "w/o Dropout" in result["tables"]
    assert (tmp_path / "strip_expert_3obj_0.png").stat().st_size > 1000
    # A rerun finds every setting finished and re-plans nothing.
    again = evaluate(config)
    assert again["summary"] == result["summary"]
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == len(lines)


def test_physics_flag_picks_the_loop_backend():
    from eval.loop import rollout

    assert rollout.parse_args(["--physics", "c"]).loop.physics == "c"
    loop = ClosedLoopConfig(physics="mjx")
    assert loop.resolved_physics() == "mjx"
    assert loop.settle_config("mjx").backend == "mjx" and loop.panda_config("mjx").backend == "mjx"
    assert ClosedLoopConfig().resolved_physics() == "c"  # auto, on a CPU
    with pytest.raises(ValueError, match="resolved"):
        loop.settle_config("auto")
    # one physics setting: the nested settle and executor backends are not flags of it
    with pytest.raises(SystemExit) as err:
        rollout.parse_args(["--loop.settle.backend", "mjx"])
    assert err.value.code == 2
    with pytest.raises(SystemExit) as err:
        rollout.parse_args(["--physics", "warp"])
    assert err.value.code == 2
    with pytest.raises(ValueError, match="physics"):
        ClosedLoopConfig(physics="gpu")


def test_every_physics_entry_point_takes_the_flag():
    """--physics on train.data demos, eval.bench.bench_settle and eval.bench.bench_executor; a
    bad value exits with status 2."""
    from envs import cli
    from eval.bench import bench_executor, bench_settle
    from train.data import jobs

    parsers = {
        "train.data": lambda v: jobs.parse_args(["demos", "--out", "d", *v]).config.physics,
        "bench_settle": lambda v: cli.parse(bench_settle.SettleBench, v, "b").backends[0],
        "bench_executor": lambda v: bench_executor.parse_args(v).physics,
    }
    for name, parse in parsers.items():
        assert parse(["--physics", "mjx"]) == "mjx", name
        with pytest.raises(SystemExit) as err:
            parse(["--physics", "warp"])
        assert err.value.code == 2, name


def test_config_rejects_bad_settings():
    with pytest.raises(ValueError, match="unknown planners"):
        EvalConfig(planners=("nerp", "oracle"))
    with pytest.raises(ValueError, match="object counts"):
        EvalConfig(object_counts=(1,))
    with pytest.raises(ValueError, match="retry_pair_factor"):
        EvalConfig(retry_pair_factor=-2)


def test_chunked_run_resumes_where_it_stopped(tmp_path):
    config = EvalConfig(object_counts=(3,), planners=("expert",), problems=3, seeds=(1,),
                        chunk=2, out_dir=str(tmp_path / "full"), strips=0, progress=False)
    full = evaluate(config)
    lines = (tmp_path / "full" / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(line)["problem_id"] for line in lines] == [0, 1, 2]
    # Interrupted after the first chunk, with a line cut short and a duplicated episode.
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "episodes.jsonl").write_text("\n".join([lines[0], lines[1], lines[0],
                                                   lines[2][:20]]) + "\n")
    resumed = evaluate(dataclasses.replace(config, out_dir=str(cut)))
    ids = [json.loads(line)["problem_id"] for line in
           (cut / "episodes.jsonl").read_text().splitlines()[4:]]
    assert ids == [2]  # only the unfinished chunk's problem was run again
    # the cut directory was given no traces.jsonl, so its move classes cover the rerun only
    timeless = lambda r: {k: v for k, v in r["summary"]["expert/3"].items()  # noqa: E731
                          if k not in ("plan_time_per_step_s", "moves")}
    assert timeless(resumed) == timeless(full)


def _plan(obj, delta, points, mask, cost):
    """A one-row PlanResult that moves object `obj` by `delta`, with the placement
    `points`, their `mask` and `cost`."""
    from nerp_jax.types import PlanResult

    return PlanResult(
        object=np.array([obj], np.int32), delta=np.asarray(delta, np.float32)[None],
        placement_points=np.asarray(points, np.float32)[None],
        placement_mask=np.asarray(mask, bool)[None], cost_map=np.asarray(cost, np.float32)[None],
        predicted_error=np.zeros(1, np.float32), no_free_candidate=np.array([False]),
        done=np.array([False]), target_order=np.arange(2, dtype=np.int32)[None],
        rollout_errors=np.zeros((1, 1), np.float32), outside_workspace=np.array([False]))


def _observe(scene, positions):
    """The overhead camera's Observation of `scene`'s objects at `positions`, and its
    f64[N,3] object centroids."""
    from envs.world import camera

    observation = camera.observe_c(scene, positions, np.random.default_rng(0),
                                   camera.CameraConfig(), len(positions))
    return observation, np.asarray(observation.centroids(), np.float64)


def _plan_results(objects, n, done=False, k=4):
    """A batched PlanResult that moves objects[m] (row m) by zero, or says done."""
    from nerp_jax.types import PlanResult

    batch = len(objects)
    return PlanResult(
        object=np.asarray(objects, np.int32), delta=np.zeros((batch, 3), np.float32),
        placement_points=np.zeros((batch, k, 3), np.float32),
        placement_mask=np.zeros((batch, k), bool), cost_map=np.full((batch, k), np.inf, np.float32),
        predicted_error=np.zeros(batch, np.float32), no_free_candidate=np.zeros(batch, bool),
        done=np.full(batch, done), target_order=np.tile(np.arange(n, dtype=np.int32), (batch, 1)),
        rollout_errors=np.zeros((batch, 1), np.float32),
        outside_workspace=np.zeros(batch, bool))


@pytest.mark.parametrize("avoid_failed", [True, False])
def test_object_whose_execution_moved_nothing_is_avoided_until_the_scene_changes(
        monkeypatch, avoid_failed):
    """Panda executions that move nothing put the object in the next plan's `avoid`; one
    that moves an object clears it (unless `avoid_failed_objects` is off)."""
    from envs.robot import executor as panda_executor
    from envs.world.problems import generate_problem

    problem = generate_problem(3, 2, "test")
    seen, pending = [], [0, 1]  # avoid masks the planner got; objects not at their goal
    blocked_left = [2]  # object 0's path is blocked twice, then it is placed

    def first_allowed(current, target, keys, horizons, avoid, workspace):
        # the planner gets the problem's table top less the edge margin
        np.testing.assert_allclose(workspace[0], closed_loop.usable_workspace(problem, 0.03))
        seen.append(np.asarray(avoid)[0].tolist())
        allowed = [o for o in pending if not avoid[0, o]] or pending
        return _plan_results([allowed[0]], 2)

    def fake_execute_many(scenes, positions, objs, *args, **kwargs):
        pos = np.array(positions[0], np.float64)
        obj = objs[0]
        if obj == 0 and blocked_left[0]:
            blocked_left[0] -= 1
            reason = panda_executor.PATH_BLOCKED
        else:
            pos[obj] = problem.goal_pos[obj]
            pending.remove(obj)
            reason = panda_executor.OK
        return [panda_executor.ExecResult(pos, reason, 0, problem.goal_pos[obj], 0.0, 0, 0.0)]

    monkeypatch.setattr(executors.panda_executor, "execute_many", fake_execute_many)
    config = ClosedLoopConfig(plan_batch=1, executor="panda", avoid_failed_objects=avoid_failed)
    episodes, traces = closed_loop.run_learned(first_allowed, [problem], config,
                                               key=jax.random.key(0), max_objects=2)
    if avoid_failed:
        assert seen == [[False, False], [True, False], [False, False], [True, False]]
        assert traces[0].events == ("failed:path_blocked", "moved", "failed:path_blocked",
                                    "moved")
        assert traces[0].moved == (1, 0)
    else:  # the same blocked object is planned again until it goes
        assert seen == [[False, False]] * 4
        assert traces[0].moved == (0, 1)
    assert episodes[0].failure is None and episodes[0].steps == 2


@pytest.mark.parametrize("refusals", [1, 3])
def test_panda_failure_names_the_cause_only_when_the_failures_run_out(monkeypatch, refusals):
    """A dense-8 Panda episode refused a grasp once, then spent its 2K budget on moves
    landing off target: it failed on the budget, not on a physics-invalid placement (what
    every such episode was labelled). Refusals beyond the K tolerated end the episode as
    too many failed executions."""
    from envs.robot import executor as panda_executor
    from envs.world.problems import generate_problem

    problem = generate_problem(3, 2, "test")
    refused = [refusals]

    def plan_object_0(current, target, keys, horizons, avoid, workspace):
        return _plan_results([0], 2)

    def fake_execute_many(scenes, positions, objs, *args, **kwargs):
        pos = np.array(positions[0], np.float64)
        if refused[0]:
            refused[0] -= 1
            reason = panda_executor.HAND_BLOCKED
        else:  # placed 1 cm off its goal: never solved
            pos[objs[0]] = problem.goal_pos[objs[0]] + np.array([0.01, 0.0, 0.0])
            reason = panda_executor.OK
        return [panda_executor.ExecResult(pos, reason, 0, pos[objs[0]], 0.0, 0, 0.0)]

    monkeypatch.setattr(executors.panda_executor, "execute_many", fake_execute_many)
    config = ClosedLoopConfig(plan_batch=1, executor="panda", avoid_failed_objects=False)
    episodes, traces = closed_loop.run_learned(plan_object_0, [problem], config,
                                               key=jax.random.key(0), max_objects=2)
    if refusals == 1:  # K = 2 failures tolerated: the 2K = 4 steps are spent
        assert traces[0].events == ("failed:hand_blocked",) + ("moved",) * 4
        assert (episodes[0].steps, episodes[0].failure) == (4, "budget_spent")
    else:  # the third failure is one too many
        assert traces[0].events == ("failed:hand_blocked",) * 3
        assert (episodes[0].steps, episodes[0].failure) == (0, "physics_invalid_placement")
    assert episodes[0].rejections == {"hand_blocked": refusals if refusals == 1 else 3}


def _batch(problem_list, budget=4):
    """The EpisodeBatch at the start of `problem_list`'s episodes."""
    n = max(p.num_objects for p in problem_list)
    return episode.init(problem_list, [budget] * len(problem_list),
                        [p.num_objects for p in problem_list], 0.005, n)


def _run_call(executor, batch, rows, results, observations):
    """`batch` after one plan call of problems `rows` (their one-row results), through
    `step` (the executor runs the actions together)."""
    from eval.loop.step import Planned, step

    merged = jax.tree.map(lambda *rows: np.concatenate(rows), *results)
    return step(batch, Planned(list(rows), merged, list(observations), 0.0, len(rows)),
                executor)


def _state(batch, m=0):
    """(positions, budget, failed, steps, failure, events) of problem m."""
    return (episode.row_positions(batch, m), int(batch.budget[m]), int(batch.failed[m]),
            int(batch.steps[m]), episode.failure_name(batch, m), batch.traces[m].events)


def test_panda_executor_moves_or_keeps_the_budget():
    from envs.world.problems import generate_problem
    from envs.world.scene import build_scene

    problem = generate_problem(3, 2)
    scene = build_scene(problem)
    panda = executors.make(ClosedLoopConfig(executor="panda"), [scene], "c")
    assert isinstance(panda, executors.Panda)
    lo = problem.table_center - problem.table_half_extents
    hi = problem.table_center + problem.table_half_extents
    free = np.array([hi[0] - 0.08, lo[1] + 0.1, problem.table_height])
    observation, _ = _observe(scene, problem.start_pos)

    def run(delta):
        start = _batch([problem])
        result = _plan(0, delta, np.zeros((4, 3)), np.zeros(4, bool), np.full(4, np.inf))
        after = _run_call(panda, start, [0], [result], [observation])
        assert start.traces[0].events == () and int(start.budget[0]) == 4  # step is pure
        return _state(after)

    pos, budget, failed, steps, failure, events = run(free - problem.start_pos[0])
    assert events == ("moved",) and (budget, failed, steps) == (3, 0, 1)
    assert np.linalg.norm(pos[0] - free) < 0.01
    # Out of reach (next to the base): not executed, h kept, nothing moves.
    near_base = np.array([lo[0] + 0.04, problem.table_center[1], problem.table_height])
    pos, budget, failed, steps, failure, events = run(near_base - problem.start_pos[0])
    assert events == ("failed:unreachable",) and (budget, failed, steps) == (4, 1, 0)
    assert failure is None  # one tolerated failure names no cause (the episode goes on)
    np.testing.assert_array_equal(pos, problem.start_pos)


def test_teleport_falls_back_to_the_placement_points():
    from envs.world.problems import generate_problem
    from envs.world.scene import build_scene

    problem = generate_problem(3, 2)
    scene = build_scene(problem)
    hi = problem.table_center + problem.table_half_extents
    lo = problem.table_center - problem.table_half_extents
    free = np.array([hi[0] - 0.08, lo[1] + 0.1, problem.table_height])
    observation, centroids = _observe(scene, problem.start_pos)
    centroid = centroids[0]  # observed centroid of object 0
    onto_other = problem.start_pos[1] - problem.start_pos[0]  # inside object 1: rejected
    points = np.stack([centroid + onto_other, centroid + (free - problem.start_pos[0]),
                       np.zeros(3), np.zeros(3)])
    result = _plan(0, onto_other, points, [True, True, False, False], [0.0, 0.1, 9, 9])

    def run(fallbacks):
        teleport = executors.make(ClosedLoopConfig(placement_fallbacks=fallbacks), [scene], "c")
        return _state(_run_call(teleport, _batch([problem]), [0], [result], [observation]))

    pos, budget, failed, steps, failure, events = run(0)  # the paper: one try
    assert (budget, failed, steps, failure) == (4, 1, 0, "physics_invalid_placement")
    assert events == ("rejected:interpenetration",)
    np.testing.assert_array_equal(pos, problem.start_pos)
    pos, budget, failed, steps, failure, events = run(2)  # the next point by cost is free
    assert (budget, failed, steps, failure) == (3, 0, 1, None)
    assert events == ("rejected:interpenetration", "moved")
    assert np.linalg.norm(pos[0, :2] - free[:2]) < 0.005
    with pytest.raises(ValueError, match="placement_fallbacks"):
        ClosedLoopConfig(placement_fallbacks=-1)


def test_teleports_verified_together_equal_problem_by_problem():
    """One plan call's teleports of three problems (a free spot, a rejected delta with a
    free fallback, a rejected delta whose fallbacks fail too), verified in one batched
    call and in two (C), give each problem the state and events of its own call."""
    from envs.world.problems import generate_problem
    from envs.world.scene import build_scene

    problem_list = [generate_problem(s, 2) for s in (3, 5, 3)]
    scenes = [build_scene(p) for p in problem_list]
    config = ClosedLoopConfig(placement_fallbacks=2, physics="c")
    observations, results = [], []
    for i, problem in enumerate(problem_list):
        hi = problem.table_center + problem.table_half_extents
        lo = problem.table_center - problem.table_half_extents
        free = np.array([hi[0] - 0.08, lo[1] + 0.1, problem.table_height]) - problem.start_pos[0]
        onto_other = problem.start_pos[1] - problem.start_pos[0]
        off_table = np.array([0.0, 2.0, 0.0])
        observation, centroids = _observe(scenes[i], problem.start_pos)
        centroid = centroids[0]
        observations.append(observation)
        delta, second = [(free, off_table), (onto_other, free), (onto_other, off_table)][i]
        points = np.stack([centroid + onto_other + [0.0, 0.01, 0.0], centroid + second,
                           np.zeros(3), np.zeros(3)])
        results.append(_plan(0, delta, points, [True, True, False, False],
                                  [0.0, 0.1, 9, 9]))

    alone = _batch(problem_list)
    for i in range(3):
        teleport = executors.Teleport(scenes, config, "c")
        alone = _run_call(teleport, alone, [i], [results[i]], [observations[i]])
    for together in (True, False):
        teleport = executors.Teleport(scenes, config, "c", together)
        requests = [teleport.candidates(executors.action(i, results[i], 0, observations[i]))
                    for i in range(3)]
        assert [len(r.deltas) for r in requests] == [3, 3, 3]
        batch = _run_call(teleport, _batch(problem_list), range(3), results, observations)
        for i in range(3):
            got, ref = _state(batch, i), _state(alone, i)
            np.testing.assert_array_equal(got[0], ref[0])
            assert got[1:] == ref[1:]
    assert [t.events for t in alone.traces] == [
        ("moved",), ("rejected:interpenetration", "moved"),
        ("rejected:interpenetration", "rejected:interpenetration")]


def test_episode_batch_is_a_pytree_of_rows():
    from envs.world.problems import generate_problem

    problem_list = [generate_problem(3, 2), generate_problem(4, 3)]
    batch = _batch(problem_list)
    assert batch.positions.shape == (2, 3, 3) and batch.avoid.shape == (2, 3)
    np.testing.assert_array_equal(episode.row_positions(batch, 0), problem_list[0].start_pos)
    assert not batch.positions[0, 2].any()  # padding
    doubled = jax.tree.map(lambda x: x, batch)
    assert type(doubled) is episode.EpisodeBatch
    assert len(jax.tree.leaves(batch.budget)) == 1
    moved = episode.executed(batch, [1], [problem_list[1].goal_pos], [2])
    np.testing.assert_array_equal(episode.solved(moved, [0, 1]), [False, True])
    assert not episode.solved(batch, [1])[0]
    assert (int(moved.budget[1]), int(batch.budget[1])) == (3, 4)
    assert moved.traces[1].moved == (2,) and batch.traces[1].moved == ()
    # one update of several rows: one value for all, or one per row
    failed = episode.rejected(moved, [0, 1], ["failed:a", "failed:b"], moved=[None, 0])
    assert [t.events for t in failed.traces] == [("failed:a",), ("moved", "failed:b")]
    assert failed.traces[0].moved == () and failed.traces[1].moved == (2, 0)
    assert failed.failed.tolist() == [1, 1] and moved.failed.tolist() == [0, 0]
    assert [episode.failure_name(failed, m) for m in (0, 1)] == ["physics_invalid_placement"] * 2
    ended = episode.end(failed, [1])
    assert ended.active.tolist() == [True, False] and failed.active.all()


@pytest.mark.slow  # a Panda episode; the executor's own tests stay in the default tier
@pytest.mark.timeout(600)
def test_closed_loop_with_the_panda_executor(tiny_model, tmp_path):
    config = EvalConfig(object_counts=(3,), planners=("nerp", "expert"), problems=2,
                        seeds=(0,), checkpoint=tiny_model, n_rollouts=2, num_candidates=4,
                        out_dir=str(tmp_path), strips=0, progress=False,
                        loop=ClosedLoopConfig(plan_batch=2, executor="panda"))
    evaluate(config)
    episodes = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 4
    for e in episodes:
        assert 0 <= e["steps"] <= 2 * 3
        assert e["failure"] is None or e["failure"] in FAILURE_CAUSES
    assert all(e["failure"] is None for e in episodes if e["planner"] == "expert")


def test_rollout_executor_flag():
    from eval.loop.rollout import parse_args

    config = parse_args(["--executor", "panda", "--objects", "3"])
    assert config.loop.executor == "panda" and config.output_dir() == "results/eval_panda"
    assert config.loop.executor_config.backend == "c"
    default = parse_args([])
    assert default.loop.executor == "teleport" and default.output_dir() == "results/eval"
    with pytest.raises(ValueError, match="executor"):
        ClosedLoopConfig(executor="robot")
    assert default.loop.placement_fallbacks == 4 and default.pair_budget is None
    assert default.compile_cache is None
    assert parse_args(["--compile-cache", "xla"]).compile_cache == "xla"
    assert default.loop.avoid_failed_objects
    assert not parse_args(["--loop.no-avoid-failed-objects"]).loop.avoid_failed_objects
    with pytest.raises(ValueError, match="avoid_failed_objects must be a bool"):
        ClosedLoopConfig(avoid_failed_objects="yes")


def test_rollout_seeds_flag_lists_the_seeds():
    from eval.loop.rollout import parse_args

    assert parse_args([]).seeds == (0, 1, 2)
    assert parse_args(["--seeds", "3", "4"]).seeds == (3, 4)
    with pytest.raises(SystemExit):
        parse_args(["--seeds"])


def test_split_flag_picks_the_object_split_of_the_problems():
    from envs.world.problems import generate_problem
    from eval.loop.rollout import parse_args

    assert parse_args([]).split == "test"
    assert parse_args(["--split", "train"]).split == "train"
    with pytest.raises(SystemExit):
        parse_args(["--split", "val"])
    names = {}
    for split in ("train", "test"):
        problem = suites.make_problems(1, 2, 3, first=1, split=split)[0]
        reference = generate_problem(suites.problem_seed(1, 1), 3, split)
        np.testing.assert_array_equal(problem.start_pos, reference.start_pos)
        names[split] = [s.name for s in problem.shapes]
        assert names[split] == [s.name for s in reference.shapes]
    assert names["train"] != names["test"]


def test_plan_overrides_reach_the_plan_config():
    from eval.loop.evaluate import plan_config
    from eval.loop.rollout import parse_args
    from nerp_jax.models import ModelConfig

    config = parse_args(["--pair-budget", "32", "--placement-fallbacks", "0"])
    assert config.loop.placement_fallbacks == 0
    plan = plan_config(config, ModelConfig(), 8)
    assert plan.collision.pair_budget == 32 and plan.sizes.num_candidates == 16  # the cpu preset otherwise
    assert plan_config(parse_args([]), ModelConfig(), 8).collision.pair_budget == 16
    assert parse_args([]).retry_pair_factor == 8
    assert parse_args(["--retry-pairs", "0"]).retry_pair_factor == 0


def test_object_out_of_view_ends_the_episode():
    from envs.world.problems import generate_problem

    problem = generate_problem(3, 2, "test")
    start = problem.start_pos.copy()
    start[1, :2] = problem.table_center + problem.table_half_extents + 1.0  # off the table
    lost = dataclasses.replace(problem, start_pos=start)

    def never_plans(*args):
        raise AssertionError("the planner must not see an observation with a missing object")

    episodes, traces = closed_loop.run_learned(
        never_plans, [lost], ClosedLoopConfig(plan_batch=2), key=jax.random.key(0),
        max_objects=2)
    assert episodes[0].failure == "object_lost" and episodes[0].steps == 0
    assert traces[0].events == ("object_lost",)


def test_planner_stopping_off_target_is_its_own_failure_cause():
    """A planner that declares the problem done while an object is truly 8 mm off its target
    fails as `stopped_off_target`, not as a spent budget."""
    from envs.world.problems import generate_problem
    from nerp_jax.types import PlanResult

    problem = generate_problem(3, 2, "test")
    start = problem.goal_pos.copy()
    start[0, 0] += 0.008
    near = dataclasses.replace(problem, start_pos=start)
    batch, n = 2, 2
    calls = []

    def says_done(current, target, keys, horizons, avoid, workspace):
        calls.append(1)
        return _plan_results(np.full(batch, -1), n, done=True)

    episodes, traces = closed_loop.run_learned(
        says_done, [near], ClosedLoopConfig(plan_batch=batch), key=jax.random.key(0),
        max_objects=n)
    assert len(calls) == 1
    assert episodes[0].failure == "stopped_off_target" and episodes[0].steps == 0
    assert abs(episodes[0].max_displacement_m - 0.008) < 1e-9
    assert traces[0].events == ("planner_done",)
    assert "stopped_off_target" in FAILURE_CAUSES


def test_camera_flag_sets_the_loop_camera_resolution():
    from eval.loop.rollout import parse_args

    default = parse_args([]).loop.camera
    assert (default.width, default.height) == (128, 96)
    camera = parse_args(["--camera", "256x192"]).loop.camera
    assert (camera.width, camera.height) == (256, 192)
    for bad in ("256", "256x", "1x96", "ax96", "-256x192"):
        with pytest.raises(SystemExit):
            parse_args(["--camera", bad])


def test_usable_workspace_reach_is_where_the_panda_reaches():
    """The workspace's reach ring holds every start and goal centre of the problems, and
    on the table it agrees with the Panda's top-down IK (envs.physics.reach) away from its
    rim: inside, reachable; nearer the base, not."""
    import jax.numpy as jnp

    from envs.physics.reach import reach_grasps

    for problem in suites.make_problems("paper", 0, 4, num_objects=8):
        ws = closed_loop.usable_workspace(problem, 0.03)
        assert ws.shape == (6,)
        for pos in (problem.start_pos, problem.goal_pos):
            dist = np.linalg.norm(pos[:, :2], axis=-1)
            assert np.all((dist >= ws[4]) & (dist <= ws[5]))
        xs, ys = np.meshgrid(np.linspace(ws[0], ws[1], 24), np.linspace(ws[2], ws[3], 24))
        xy = np.stack([xs.ravel(), ys.ravel()], -1)
        dist = np.linalg.norm(xy, axis=-1)
        pos = np.concatenate([xy, np.full((len(xy), 1), problem.table_height)], -1)
        ok = np.asarray(reach_grasps(
            jnp.asarray(pos, jnp.float32), jnp.full(len(xy), 0.06, jnp.float32),
            jnp.zeros(len(xy), jnp.float32), jnp.array([0.0, 0.0, problem.table_height]),
            jnp.eye(3), 0.02, 0.10))
        inside = (dist >= ws[4] + 0.01) & (dist <= ws[5] - 0.01)
        assert np.all(ok[inside]) and not np.any(ok[dist < ws[4] - 0.02])
        assert np.any(dist < ws[4] - 0.02)  # the table does reach nearer the base
