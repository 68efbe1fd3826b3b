"""Panda pick-and-place executor: grasp planning, placement choice, C backend, MJX opt-in."""


import numpy as np
import pytest

from envs.robot import executor, sim as executor_sim
from envs.world import camera, kinematics
from envs.sim.programs import signature
from envs.physics import world as world_lib
from envs.sim.mjx_stack import cached_canonical_model
from envs.world.problems import generate_problem
from envs.world.scene import build_scene


@pytest.fixture(scope="module")
def scene():
    return build_scene(generate_problem(3, 2))


@pytest.fixture(scope="module")
def spots(scene):
    """f64[3, 3] bottom centres: a free reachable spot, a second one, one out of reach."""
    p = scene.problem
    lo = p.table_center - p.table_half_extents
    hi = p.table_center + p.table_half_extents
    free = np.array([hi[0] - 0.08, lo[1] + 0.1, p.table_height])
    second = np.array([hi[0] - 0.12, lo[1] + 0.2, p.table_height])
    near_base = np.array([lo[0] + 0.04, p.table_center[1], p.table_height])
    return np.stack([free, second, near_base])


@pytest.fixture(scope="module")
def moved(scene, spots):
    return executor.execute(scene, scene.problem.start_pos, 0, spots[:1])


def test_reachable_move_places_object_within_1cm(scene, spots, moved):
    assert moved.reason_name == "ok", moved
    assert moved.placement == 0
    final = moved.positions
    assert np.linalg.norm(final[0] - spots[0]) < 0.01
    assert moved.error < 0.01
    # The other object stays put and everything rests on the table.
    np.testing.assert_allclose(final[1], scene.problem.start_pos[1], atol=3e-3)
    np.testing.assert_allclose(final[:, 2], scene.problem.table_height, atol=3e-3)


def test_unreachable_placement_moves_nothing(scene, spots):
    start = scene.problem.start_pos
    result = executor.execute(scene, start, 0, spots[2:3])
    assert result.reason_name == "unreachable"
    assert result.placement == -1 and result.steps == 0 and np.isnan(result.error)
    np.testing.assert_array_equal(result.positions, start)


def test_placement_inside_another_object_is_blocked(scene, spots):
    start = scene.problem.start_pos
    inside = start[1:2].copy()  # object 0 onto object 1's spot: IK fine, the path collides
    plan = executor.plan_execution(scene, start, 0, inside)
    assert executor.REASON_NAMES[plan.reason] == "hand_blocked"  # the clouds say so, before IK
    # object 1 unseen (no cloud to check against): the static path check blocks it
    seen = camera.observe_c(scene, start, np.random.default_rng(0))
    plan = executor.plan_execution(scene, start, 0, inside, clouds=np.asarray(seen.points),
                                   cloud_mask=np.array([True, False]))
    assert executor.REASON_NAMES[plan.reason] == "path_blocked"
    # with a free spot among the placements the blocked one is skipped, not fatal
    plan = executor.plan_execution(scene, start, 0, np.concatenate([inside, spots[:1]]))
    assert plan.reason == executor.OK and plan.placement == 1


def test_lowest_cost_reachable_placement_is_chosen(scene, spots):
    start = scene.problem.start_pos
    points = spots[[2, 0, 1]]  # out of reach (cost 0), free (cost 2), second (cost 1)
    cost = np.array([0.0, 2.0, 1.0], np.float32)
    plan = executor.plan_execution(scene, start, 0, points, np.ones(3, bool), cost)
    assert plan.reason == executor.OK and plan.placement == 2
    np.testing.assert_allclose(plan.target, spots[1])
    # A masked-out slot is never used, whatever its cost.
    mask = np.array([True, True, False])
    plan = executor.plan_execution(scene, start, 0, points, mask, cost)
    assert plan.placement == 1


def test_reference_point_translates_placements(scene, spots):
    # Placement points of the observed centroid: the bottom centre moves by point - reference.
    start = scene.problem.start_pos
    reference = start[0] + np.array([0.003, -0.002, 0.02])
    plan = executor.plan_execution(scene, start, 0, (spots[0] + reference - start[0])[None],
                                   reference=reference)
    np.testing.assert_allclose(plan.target, spots[0], atol=1e-9)


def test_grasp_closes_across_the_narrow_side():
    box = np.array([[x, y, z] for x in (-0.04, 0.04) for y in (-0.015, 0.015) for z in (0.4, 0.45)])
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    points = box @ rot.T + np.array([0.5, 0.1, 0.0])
    grasp = executor.plan_grasp(points, 0.4)
    assert grasp.width == pytest.approx(0.03, abs=1e-6)
    closing = np.array([np.sin(grasp.yaw), -np.cos(grasp.yaw)])
    assert abs(closing @ (rot[:2, :2] @ [0.0, 1.0])) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(grasp.centre[:2], [0.5, 0.1], atol=1e-6)
    # TCP below the top, finger tips above the table, the hand box above the top.
    assert 0.4 + executor.PAD_TIP_BELOW_TCP < grasp.centre[2] < 0.45
    assert grasp.centre[2] + 0.0434 > 0.45


def test_too_wide_object_is_not_grasped(scene, spots):
    start = scene.problem.start_pos
    wide = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05)
                     for z in (0.4, 0.45)]) + [start[0, 0], start[0, 1], 0.0]
    result = executor.execute(scene, start, 0, spots[:1], points=wide)
    assert result.reason_name == "too_wide"
    np.testing.assert_array_equal(result.positions, start)


def test_waypoints_agree_with_kinematics(scene, spots):
    plan = executor.plan_execution(scene, scene.problem.start_pos, 0, spots[:1])
    base = np.array([0.0, 0.0, scene.problem.table_height])
    # Every IK point of the path puts the TCP on the straight Cartesian path.
    import jax

    tcp = np.asarray(jax.vmap(lambda q: kinematics.fk_tcp(q)[0])(plan.path_q)) + base
    per = executor.ExecutorConfig().waypoints_per_segment
    keys = plan.keys
    np.testing.assert_allclose(tcp[0], keys[0], atol=2e-3)  # pre-grasp
    np.testing.assert_allclose(tcp[per], keys[1], atol=2e-3)  # grasp
    np.testing.assert_allclose(tcp[4 * per], keys[4], atol=2e-3)  # place
    assert plan.ctrl.shape == (plan.phase_end[-1], 9)
    # The simulated Panda reaches the pre-grasp at the end of the approach phase.
    engine = executor_sim.executor_model(scene, executor.ExecutorConfig())
    from envs.world.scene import object_qpos

    ctrl = plan.ctrl[: plan.phase_end[0]]
    qpos0 = object_qpos(scene, scene.problem.start_pos)
    _, _, sim_tcp, depth = executor_sim.run_c(engine, scene, qpos0, ctrl, 0)
    np.testing.assert_allclose(sim_tcp[-1], keys[0], atol=5e-3)
    assert depth.max() == 0.0


def test_rejects_bad_input(scene, spots):
    start = scene.problem.start_pos
    with pytest.raises(ValueError, match="positions"):
        executor.execute(scene, start[:1], 0, spots[:1])
    with pytest.raises(ValueError, match="obj must be an object index"):
        executor.execute(scene, start, 2, spots[:1])
    with pytest.raises(ValueError, match="obj must be an object index"):
        executor.execute(scene, start, -1, spots[:1])
    with pytest.raises(ValueError, match="placement_points"):
        executor.execute(scene, start, 0, spots[0])
    bad = spots[:2].copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        executor.execute(scene, start, 0, bad)
    with pytest.raises(ValueError, match="placement_mask"):
        executor.execute(scene, start, 0, spots[:2], np.ones(3, bool))
    with pytest.raises(ValueError, match="placement_mask marks no"):
        executor.execute(scene, start, 0, spots[:2], np.zeros(2, bool))
    with pytest.raises(ValueError, match="cost_map"):
        executor.execute(scene, start, 0, spots[:2], np.ones(2, bool), np.zeros(3))
    with pytest.raises(ValueError, match="backend"):
        executor.execute(scene, start, 0, spots[:1], config=executor.ExecutorConfig(backend="gpu"))
    # A NaN in a masked-out slot is ignored (planner padding).
    plan = executor.plan_execution(scene, start, 0, bad, np.array([True, False]))
    assert plan.reason == executor.OK


# MJX rollouts of Panda scenes (about 2 MB of HLO): a quarter hour and more of compiling on
# a CPU, so they run in the gpu tier (tests/envs/physics/test_world.py is the mjx tier's).
needs_gpu = pytest.mark.gpu


@needs_gpu
@pytest.mark.timeout(1800)
def test_mjx_backend_agrees_with_c(scene, spots, moved):
    config = executor.ExecutorConfig(backend="mjx", fast_compile=True)
    start = scene.problem.start_pos
    results = executor.execute_batch(scene, np.stack([start, start]), [0, 0],
                                     np.stack([spots[:1], spots[1:2]]), config=config)
    assert [r.reason_name for r in results] == ["ok", "ok"]
    np.testing.assert_allclose(results[0].positions, moved.positions, atol=5e-3)
    assert results[1].error < 0.01


def test_outcome_rules_on_synthetic_records(scene, spots):
    """classify: ok, grasp_slipped, dropped_early, arm_collided and nan from the records."""
    from envs.world.scene import object_qpos

    config = executor.ExecutorConfig()
    engine = executor_sim.executor_model(scene, config)
    plan = executor.plan_execution(scene, scene.problem.start_pos, 0, spots[:1])
    ends = dict(zip(executor.PHASES, plan.phase_end))
    steps = plan.phase_end[-1]
    start = scene.problem.start_pos
    t = np.arange(steps)
    tcp = np.zeros((steps, 3))
    tcp[:, 2] = np.interp(t, [ends["close"], ends["lift"]], [0.0, 0.1])  # lifted 10 cm
    held = tcp + [0.0, 0.0, -0.02]
    qpos = object_qpos(scene, start)
    depth = np.zeros(steps)

    def reason(obj_pos, tcp=tcp, depth=depth, qpos=qpos):
        out, _ = executor.classify(engine, start, qpos, 0, obj_pos, tcp, depth, plan.phase_end,
                                   config, scene)
        return executor.REASON_NAMES[out]

    assert reason(held) == "ok"
    assert reason(np.repeat(held[:1], steps, axis=0)) == "grasp_slipped"  # never rose
    dropped = held.copy()
    dropped[ends["lift"] + 10:, 2] -= 0.05  # fell out during the transfer
    assert reason(dropped) == "dropped_early"
    slid = held.copy()
    slid[ends["lift"] + 10:, 0] += 0.02  # slid sideways in the hand
    assert reason(slid) == "dropped_early"
    hit = depth.copy()
    hit[ends["transfer"] - 5] = 0.01
    assert reason(held, depth=hit) == "arm_collided"
    pushed = qpos.copy()
    pushed[scene.obj_qpos_adr[1]] += 0.03  # the other object was shoved 3 cm
    assert reason(held, qpos=pushed) == "arm_collided"
    broken = qpos.copy()
    broken[0] = np.nan
    assert reason(held, qpos=broken) == "nan"


def _second_scene():
    """Another two-object problem (other meshes, same layout) and a free reachable spot."""
    other = build_scene(generate_problem(5, 2))
    p = other.problem
    lo, hi = p.table_center - p.table_half_extents, p.table_center + p.table_half_extents
    return other, np.array([[hi[0] - 0.08, lo[1] + 0.1, p.table_height]])


def test_execute_many_runs_each_row_in_its_scene(scene, spots, moved):
    other, free = _second_scene()
    results = executor.execute_many([scene, other], [scene.problem.start_pos,
                                                     other.problem.start_pos],
                                    [0, 0], [spots[:1], free])
    np.testing.assert_allclose(results[0].positions, moved.positions, atol=1e-9)  # C: exact
    alone = executor.execute(other, other.problem.start_pos, 0, free)
    np.testing.assert_allclose(results[1].positions, alone.positions, atol=1e-9)
    with pytest.raises(ValueError, match="one entry per row"):
        executor.execute_many([scene, other], [scene.problem.start_pos], [0, 0],
                              [spots[:1], free])


def test_mjx_program_is_one_for_any_mix_of_scenes(scene):
    """The rollout's arguments have one signature (so one compiled program) whether a
    call's rows come from one, two or three scenes; each row indexes its own scene."""
    config = executor.ExecutorConfig()
    others = [build_scene(generate_problem(s, 2)) for s in (5, 6)]
    engines = {k: executor_sim.executor_model(s, config) for k, s in
               enumerate([scene] + others)}
    nq = engines[0].model.nq
    ctrls = [np.zeros((3, 9))] * 3
    keys = []
    for mix in ([0, 0, 0], [0, 1, 1], [0, 1, 2], [2]):
        rows = [engines[k] for k in mix]
        unique = list({id(e): e for e in rows}.values())
        world = executor_sim.executor_world(unique, "mjx", rows=4)
        batch = executor_sim.execution_rows(rows, unique, np.zeros((len(rows), nq)), ctrls[: len(rows)],
                                   [0] * len(rows))
        args = world_lib.mjx_arguments(world, batch, 4)
        keys.append(signature(*args))
        models, index = args[0], np.asarray(args[3].scene)
        for r, k in enumerate(mix):  # the row's gathered model is its own scene's
            np.testing.assert_array_equal(
                np.asarray(models.body_mass)[index[r]],
                np.asarray(cached_canonical_model(engines[k].model).body_mass))
    assert len(set(keys)) == 1


@needs_gpu
@pytest.mark.timeout(1800)
def test_mjx_rollout_over_two_scenes_agrees_with_c(scene, spots, moved):
    other, free = _second_scene()
    config = executor.ExecutorConfig(backend="mjx", fast_compile=True)
    results = executor.execute_many([scene, other], [scene.problem.start_pos,
                                                     other.problem.start_pos],
                                    [0, 0], [spots[:1], free], config=config)
    alone = executor.execute(other, other.problem.start_pos, 0, free)
    assert [r.reason_name for r in results] == ["ok", alone.reason_name]
    np.testing.assert_allclose(results[0].positions, moved.positions, atol=5e-3)
    np.testing.assert_allclose(results[1].positions, alone.positions, atol=5e-3)
