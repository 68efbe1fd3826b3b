"""The world runner: C MuJoCo against plain mujoco loops (default tier), MJX against C
(mjx tier: even this tiny model compiles for about a minute on a 2-core CPU)."""

import mujoco
import numpy as np
import pytest

from envs.physics import backend, world

XML = """
<mujoco>
  <option timestep="0.005"/>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="a" pos="0 0 0.05"><freejoint/><geom type="box" size="0.05 0.05 0.05" mass="0.2"/></body>
    <body name="b" pos="0.3 0 0.05"><freejoint/><geom type="box" size="0.05 0.05 0.05" mass="0.2"/></body>
    <body name="pusher" pos="-0.3 0 0.05"><joint name="slide" type="slide" axis="1 0 0" damping="5"/>
      <geom type="sphere" size="0.03" mass="1"/><site name="tip" pos="0.03 0 0"/></body>
  </worldbody>
  <actuator><position joint="slide" kp="200"/></actuator>
</mujoco>"""
SPEC = world.RunSpec(max_steps=200, check_every=10, min_steps=20, fast_compile=True)


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(XML)


def _addresses(model):
    joints = [model.body_jntadr[model.body(name).id] for name in "ab"]
    return (np.array([model.jnt_qposadr[j] for j in joints]),
            np.array([model.jnt_dofadr[j] for j in joints]))


@pytest.fixture(scope="module")
def rows(model):
    """Three rows: both boxes at rest; box a dropped from 5 cm; box b moved 1 cm into a."""
    qadr, _ = _addresses(model)
    qpos = np.repeat(model.qpos0[None], 3, axis=0)
    qpos[1, qadr[0] + 2] += 0.05
    qpos[2, qadr[1]] = 0.09
    boxes = np.zeros(model.ngeom, bool)
    boxes[[1, 2]] = True
    return world.make_rows(np.zeros(3), qpos, np.zeros((3, 1)), np.repeat(boxes[None], 3, 0))


def _reference(model, qpos, spec, ctrl=None):
    """A plain mujoco loop: (steps until both boxes rest after a chunk, qpos, start depth)."""
    qadr, dadr = _addresses(model)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    depth = max([0.0] + [-c.dist for c in data.contact[: data.ncon]])
    t = 0
    while t < spec.max_steps:
        mujoco.mj_step(model, data, nstep=spec.check_every)
        t += spec.check_every
        v = np.array([data.qvel[d: d + 6] for d in dadr])
        rest = np.all((np.linalg.norm(v[:, :3], axis=1) < spec.rest_lin_vel)
                      & (np.linalg.norm(v[:, 3:], axis=1) < spec.rest_ang_vel))
        if t >= spec.min_steps and rest:
            break
    return t, data.qpos.copy(), depth


def test_c_rows_end_at_their_own_rest(model, rows):
    qadr, dadr = _addresses(model)
    out = world.run(world.make_world([model], [qadr], [dadr], "c"), rows, SPEC, "c")
    for r in range(3):
        steps, qpos, depth = _reference(model, rows.qpos[r], SPEC)
        assert out.steps[r] == steps
        np.testing.assert_allclose(out.qpos[r], qpos, atol=1e-9)
        assert out.start_depth[r] == pytest.approx(depth, abs=1e-9)
    assert out.steps[0] == SPEC.min_steps and out.steps[1] > out.steps[0]
    assert out.start_depth[2] == pytest.approx(0.01, abs=1e-6)
    assert out.depth.shape == (3, 0)  # nothing recorded


def test_c_records_a_control_schedule(model, rows):
    qadr, dadr = _addresses(model)
    schedule = np.linspace(0.0, 0.2, 60)[:, None]  # the pusher slides 20 cm
    one = world.make_rows([0], model.qpos0[None], schedule[None], rows.depth_a[:1],
                          body=[model.body("pusher").id], site=[model.site("tip").id])
    spec = world.RunSpec(max_steps=60, check_every=25, stop_at_rest=False, record=True)
    out = world.run(world.make_world([model], [qadr], [dadr], "c"), one, spec, "c")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for t in range(60):
        data.ctrl[:] = schedule[t]
        mujoco.mj_step(model, data)
        np.testing.assert_allclose(out.site_pos[0, t], data.site_xpos[0], atol=1e-12)
        np.testing.assert_allclose(out.body_pos[0, t], data.xpos[3], atol=1e-12)
    assert out.steps[0] == 60 and out.site_pos.shape == (1, 60, 3)


def test_rejects_bad_input(model, rows):
    qadr, dadr = _addresses(model)
    c_world = world.make_world([model], [qadr], [dadr], "c")
    other = mujoco.MjModel.from_xml_string(XML.replace('<body name="b"', '<body name="c" '
                                                       'pos="0 0.3 0.05"><freejoint/><geom '
                                                       'type="sphere" size="0.02"/></body>'
                                                       '<body name="b"'))
    with pytest.raises(ValueError, match="one layout"):
        world.make_world([model, other], [qadr, qadr], [dadr, dadr], "c")
    with pytest.raises(ValueError, match="backend"):
        world.run(c_world, rows, SPEC, "gpu")
    with pytest.raises(ValueError, match="C backend"):
        world.run(c_world, rows, SPEC, "mjx")
    bad = rows.replace(qpos=np.where(np.arange(model.nq) == 0, np.nan, rows.qpos))
    with pytest.raises(ValueError, match="NaN"):
        world.run(c_world, bad, SPEC, "c")
    with pytest.raises(ValueError, match="Rows.qpos"):
        world.run(c_world, rows.replace(qpos=rows.qpos[:, 1:]), SPEC, "c")
    with pytest.raises(ValueError, match="scene"):
        world.run(c_world, rows.replace(scene=rows.scene + 1), SPEC, "c")


def test_physics_resolver():
    assert backend.resolve_physics("c") == "c" and backend.resolve_physics("mjx") == "mjx"
    import jax

    accelerator = jax.default_backend() in ("gpu", "tpu")
    for job, on_accelerator in (("settle", "c"), ("demos", "c"), ("executor", "mjx")):
        assert backend.resolve_physics("auto", job) == (on_accelerator if accelerator else "c")
    assert backend.resolve_physics("auto") == backend.resolve_physics("auto", "executor")
    with pytest.raises(ValueError, match="auto, mjx, c"):
        backend.resolve_physics("warp")
    with pytest.raises(ValueError, match="physics job"):
        backend.resolve_physics("auto", "render")


@pytest.mark.mjx
@pytest.mark.timeout(900)
def test_mjx_agrees_with_c_row_by_row(model, rows):
    qadr, dadr = _addresses(model)
    c_out = world.run(world.make_world([model], [qadr], [dadr], "c"), rows, SPEC, "c")
    mjx_world = world.make_world([model], [qadr], [dadr], "mjx")
    out = world.run(mjx_world, rows, SPEC, "mjx")
    np.testing.assert_array_equal(out.steps, c_out.steps)
    np.testing.assert_allclose(out.qpos, c_out.qpos, atol=2e-3)
    np.testing.assert_allclose(out.start_depth, c_out.start_depth, atol=1e-4)
    # A row's result does not depend on its batch (rows that ended are frozen).
    alone = world.run(mjx_world, rows.replace(**{k: getattr(rows, k)[:1] for k in (
        "scene", "qpos", "ctrl", "fallen_z", "depth_a", "depth_b", "body", "site")}), SPEC,
        "mjx")
    np.testing.assert_allclose(alone.qpos[0], out.qpos[0], atol=1e-6)
    assert alone.steps[0] == out.steps[0]


def test_max_geom_pairs_limits_the_narrowphase(model):
    """The canonical model's `max_geom_pairs` keeps MJX's pair culling (looked up by name)."""
    from envs.sim import mjx_stack
    from envs.sim.mjx_import import mjx

    full = mjx.make_data(mjx_stack.canonical_model(model))
    culled = mjx.make_data(mjx_stack.canonical_model(model, max_geom_pairs=1))
    # pairs: 3 with the plane (never culled), box-box, 2 sphere-box (one kept of each type)
    assert culled._impl.ncon < full._impl.ncon
    assert mjx_stack.canonical_model(model, max_geom_pairs=1).names == b"max_geom_pairs\x00"


@pytest.mark.mjx
@pytest.mark.timeout(900)
def test_mjx_records_a_control_schedule_like_c(model, rows):
    """The executor's kind of rows (a control schedule, per-step records, no early end)."""
    qadr, dadr = _addresses(model)
    schedule = np.linspace(0.0, 0.35, 90)[:, None]  # the pusher reaches box a
    pusher = np.zeros(model.ngeom, bool)
    pusher[3] = True
    two = world.make_rows([0, 0], rows.qpos[:2], np.repeat(schedule[None], 2, 0),
                          np.repeat(pusher[None], 2, 0), body=[1, 3],
                          site=[model.site("tip").id] * 2)
    spec = world.RunSpec(max_steps=90, check_every=40, stop_at_rest=False, record=True,
                         fast_compile=True)
    ref = world.run(world.make_world([model], [qadr], [dadr], "c"), two, spec, "c")
    out = world.run(world.make_world([model], [qadr], [dadr], "mjx"), two, spec, "mjx")
    np.testing.assert_array_equal(out.steps, ref.steps)
    for name in ("qpos", "body_pos", "site_pos"):
        np.testing.assert_allclose(getattr(out, name), getattr(ref, name), atol=3e-3)
    np.testing.assert_allclose(out.depth, ref.depth, atol=1e-3)
    assert ref.depth.max() > 0  # the pusher touched box a


def test_merged_mesh_pairs_form_one_group_per_type_pair():
    """An 8-object settle model: MJX's 45 collision groups (one per pair of meshes) become
    one per geom-type pair with the same pairs and contacts; max_geom_pairs then culls."""
    from mujoco.mjx._src import collision_driver

    from envs.physics import settle
    from envs.sim import mjx_stack
    from envs.sim.mjx_import import mjx
    from envs.world.problems import generate_problem
    from envs.world.scene import build_scene

    engine = settle.model_of(build_scene(generate_problem(0, 8)), settle.SettleConfig())
    models = [mjx_stack.canonical_model(engine.model, merge_mesh_pairs=m) for m in (False, True)]
    groups = [collision_driver._geom_groups(m) for m in models]
    assert len(groups[1]) < len(groups[0]) and len(groups[1]) <= 6
    pairs = [sorted(p for v in g.values() for p in v) for g in groups]
    assert pairs[0] == pairs[1]
    ncon = [mjx.make_data(m)._impl.ncon for m in models]
    assert ncon[0] == ncon[1]
    culled = mjx_stack.canonical_model(engine.model, max_geom_pairs=8, merge_mesh_pairs=True)
    assert mjx.make_data(culled)._impl.ncon < ncon[1]
