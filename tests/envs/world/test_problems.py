"""Problem generator properties and the exact footprint overlap test."""


import numpy as np
import pytest

from envs.world.objects import sample_shape
from envs.world.problem_files import load_problem, save_problem
from envs.world.problems import (ProblemConfig, footprint_inside_table, generate_problem,
                                 objects_overlap, placed_footprint)


def _clip(subject, clipper):
    """Sutherland-Hodgman: subject polygon clipped by a convex CCW clipper (oracle)."""
    out = list(subject)
    for a, b in zip(clipper, np.roll(clipper, -1, axis=0)):
        inside = lambda p: (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0
        src, out = out, []
        for p, q in zip(src, src[1:] + src[:1]):
            if inside(q):
                if not inside(p):
                    out.append(_intersect(p, q, a, b))
                out.append(q)
            elif inside(p):
                out.append(_intersect(p, q, a, b))
        if not out:
            return []
    return out


def _intersect(p, q, a, b):
    d1, d2 = q - p, b - a
    t = ((a[0] - p[0]) * d2[1] - (a[1] - p[1]) * d2[0]) / (d1[0] * d2[1] - d1[1] * d2[0])
    return p + t * d1


def _area(poly):
    if len(poly) < 3:
        return 0.0
    p = np.array(poly)
    q = np.roll(p, -1, axis=0)
    return 0.5 * abs(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))


def _boundary_distance(pa, pb, samples=400):
    """Min distance between densely sampled polygon boundaries (oracle, ~1e-4 m)."""
    def dense(p):
        t = np.linspace(0, 1, samples // len(p), endpoint=False)[:, None, None]
        return (p[None] + t * (np.roll(p, -1, axis=0) - p)[None]).reshape(-1, 2)
    da, db = dense(pa), dense(pb)
    return np.linalg.norm(da[:, None] - db[None], axis=-1).min()


@pytest.fixture(scope="module")
def problems():
    return [generate_problem(seed, n, split) for seed, n, split in
            [(0, 2, "train"), (1, 4, "train"), (2, 6, "test"), (3, 8, "train"),
             (4, 12, "test"), (5, 12, "train"), (6, 5, "test"), (7, 10, "train")]]


def test_objects_overlap_matches_clipping_oracle():
    rng = np.random.default_rng(0)
    checked_margin = 0
    for _ in range(150):
        a, b = sample_shape(rng, "train"), sample_shape(rng, "test")
        pos_a = np.r_[rng.uniform(-0.05, 0.05, 2), 0.4]
        pos_b = np.r_[rng.uniform(-0.05, 0.05, 2), 0.4]
        ya, yb = rng.uniform(-np.pi, np.pi, 2)
        pa, pb = placed_footprint(a, pos_a, ya), placed_footprint(b, pos_b, yb)
        area = _area(_clip(list(pa), pb))
        if 1e-9 < area or _boundary_distance(pa, pb) > 1e-3:  # Skip grazing contacts.
            assert objects_overlap(a, pos_a, ya, b, pos_b, yb) == (area > 1e-9)
        if area <= 1e-9:
            dist = _boundary_distance(pa, pb)
            for margin in (0.01, 0.03):
                if abs(dist - margin) > 1e-3:
                    checked_margin += 1
                    assert objects_overlap(a, pos_a, ya, b, pos_b, yb, margin) == (dist < margin)
    assert checked_margin > 50
    with pytest.raises(ValueError, match="margin"):
        objects_overlap(a, pos_a, ya, b, pos_b, yb, margin=-1.0)


def test_layout_properties(problems):
    cfg = ProblemConfig()
    for p in problems:
        n = p.num_objects
        assert p.start_pos.shape == p.goal_pos.shape == (n, 3) and p.yaw.shape == (n,)
        np.testing.assert_allclose(p.start_pos[:, 2], p.table_height)
        np.testing.assert_allclose(p.goal_pos[:, 2], p.table_height)
        # Table lies in front of the base, fully within reach.
        near = p.table_center[0] - p.table_half_extents[0]
        assert near == pytest.approx(cfg.table_near_edge_x)
        corner = np.abs(p.table_center) + p.table_half_extents
        assert np.linalg.norm(corner) <= cfg.max_reach + 1e-9
        # Goals are a derangement of the start placements.
        match = np.linalg.norm(p.goal_pos[:, None] - p.start_pos[None], axis=-1) < 1e-12
        sigma = np.argmax(match, axis=1)
        assert np.all(match.sum(1) == 1) and sorted(sigma) == list(range(n))
        assert np.all(sigma != np.arange(n))
        for layout in (p.start_pos, p.goal_pos):
            for i in range(n):
                assert footprint_inside_table(p.table_center, p.table_half_extents,
                                              p.shapes[i], layout[i], p.yaw[i], cfg.edge_margin)
                assert np.linalg.norm(layout[i, :2]) >= cfg.min_reach
                for j in range(i):  # Brute-force oracle: clipped area and boundary gap.
                    pa = placed_footprint(p.shapes[i], layout[i], p.yaw[i])
                    pb = placed_footprint(p.shapes[j], layout[j], p.yaw[j])
                    assert _area(_clip(list(pa), pb)) == 0.0
                    assert _boundary_distance(pa, pb, 160) >= cfg.clearance - 1e-3
        # Every goal is blocked by another object at the start.
        for i in range(n):
            blockers = [j for j in range(n) if j != i and objects_overlap(
                p.shapes[i], p.goal_pos[i], p.yaw[i], p.shapes[j], p.start_pos[j], p.yaw[j])]
            assert sigma[i] in blockers


def test_reproducible_and_split_streams():
    a, b = generate_problem(11, 6, "train"), generate_problem(11, 6, "train")
    np.testing.assert_array_equal(a.start_pos, b.start_pos)
    np.testing.assert_array_equal(a.goal_pos, b.goal_pos)
    assert [s.name for s in a.shapes] == [s.name for s in b.shapes]
    c = generate_problem(11, 6, "test")
    assert not np.allclose(a.start_pos, c.start_pos)
    assert all("_test_" in s.name for s in c.shapes)
    assert all("_train_" in s.name for s in a.shapes)
    assert not np.allclose(generate_problem(12, 6, "train").start_pos, a.start_pos)


def test_user_shapes(problems):
    shapes = problems[1].shapes
    p = generate_problem(3, len(shapes), "test", shapes=shapes)
    assert p.shapes == shapes
    with pytest.raises(ValueError, match="shapes"):
        generate_problem(3, 5, shapes=shapes)


def test_save_load_roundtrip(tmp_path, problems):
    for k, p in enumerate(problems[:3]):
        path = tmp_path / f"p{k}.npz"
        save_problem(path, p)
        q = load_problem(path)
        for name in ("table_half_extents", "table_center", "start_pos", "goal_pos", "yaw"):
            np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
        assert (q.seed, q.split, q.table_height) == (p.seed, p.split, p.table_height)
        _assert_same_shapes(p, q)
    with pytest.raises(ValueError, match="missing.npz"):
        load_problem(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(ValueError, match="bad.npz"):
        load_problem(bad)


def _assert_same_shapes(p, q):
    for s, t in zip(p.shapes, q.shapes, strict=True):
        assert (s.name, s.family, s.rgba, s.has_color) == (t.name, t.family, t.rgba, t.has_color)
        for a, b in [(s.vertices, t.vertices), (s.faces, t.faces),
                     *zip(s.parts, t.parts, strict=True), *zip(s.visual or (), t.visual or ())]:
            np.testing.assert_array_equal(a, b)
        assert len(s.parts) == len(t.parts) and (s.visual is None) == (t.visual is None)


def test_a_real_object_keeps_its_parts_and_visual_mesh(tmp_path):
    """Real objects (convex parts, a visual mesh) and a shape without a colour round-trip
    whole; a file written without parts and visual meshes still loads, with neither."""
    import dataclasses

    from envs.world import suites

    p = suites.make_problems("real", 0, 1, num_objects=4)[0]
    p = dataclasses.replace(p, shapes=(dataclasses.replace(p.shapes[0], has_color=False),
                                       *p.shapes[1:]))
    assert all(s.parts and s.visual is not None for s in p.shapes)
    save_problem(tmp_path / "real.npz", p)
    q = load_problem(tmp_path / "real.npz")
    _assert_same_shapes(p, q)
    np.testing.assert_array_equal(q.start_pos, p.start_pos)
    with np.load(tmp_path / "real.npz") as z:  # the arrays of a file from before
        old = {k: z[k] for k in ("header", "table_half_extents", "table_center", "start_pos",
                                 "goal_pos", "yaw", "groups", "vertex_counts", "face_counts",
                                 "vertices", "faces")}
    np.savez(tmp_path / "old.npz", **old)
    r = load_problem(tmp_path / "old.npz")
    assert all(not s.parts and s.visual is None for s in r.shapes)
    np.testing.assert_array_equal(r.shapes[1].vertices, p.shapes[1].vertices)


def test_impossible_requests_fail_fast(monkeypatch):
    """Impossible requests end after `max_attempts` resamples; a density the scatter cannot
    reach skips the search altogether (no scatter is tried)."""
    from envs.world import problems

    calls = []
    scatter = problems.scatter
    monkeypatch.setattr(problems, "scatter", lambda *a, **k: calls.append(1) or scatter(*a, **k))
    with pytest.raises(ValueError, match="could not fit 60 objects"):
        generate_problem(0, 60, config=ProblemConfig(max_attempts=4))
    assert not calls
    cfg = ProblemConfig(table_depth_range=(0.2, 0.2), table_width_range=(0.3, 0.3),
                        max_attempts=5)
    with pytest.raises(ValueError, match="could not fit 12 objects"):
        generate_problem(0, 12, config=cfg)
    assert len(calls) <= 5


@pytest.mark.parametrize("kwargs, match", [
    (dict(seed=-1, num_objects=3), "seed"),
    (dict(seed=1.5, num_objects=3), "seed"),
    (dict(seed=0, num_objects=1), "num_objects"),
    (dict(seed=0, num_objects=3, split="val"), "split"),
    (dict(seed=0, num_objects=3, config=ProblemConfig(clearance=-0.1)), "clearance"),
    (dict(seed=0, num_objects=3, config=ProblemConfig(table_depth_range=(0.5, 0.3))),
     "table_depth_range"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        generate_problem(**kwargs)


def test_render_panels(tmp_path, problems):
    """Footprints land where the problem says, in the object's colour (envs.world.render)."""
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    from envs.world.render import draw_arrangement, save_strip

    p = problems[3]
    fig, ax = plt.subplots(figsize=(4, 4), dpi=100)
    draw_arrangement(ax, p, p.goal_pos, labels=False)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3] / 255.0
    for i, s in enumerate(p.shapes):  # Panel coordinates are (-y, x).
        u, v = ax.transData.transform([-p.goal_pos[i, 1], p.goal_pos[i, 0]])
        pixel = image[image.shape[0] - int(round(v)), int(round(u))]
        np.testing.assert_allclose(pixel, s.rgba[:3], atol=0.02)
    plt.close(fig)
    path = save_strip(tmp_path / "strip.png", [
        dict(problem=p, outline_positions=p.goal_pos, title="start"),
        dict(problem=p, positions=p.goal_pos, highlight=1,
             moves=[[p.start_pos[1, :2], p.goal_pos[1, :2]]], title="goal")],
        panel_size=2.0, dpi=50)
    assert mpimg.imread(path).shape[:2] == (100, 200)
    with pytest.raises(ValueError, match="highlight"):
        save_strip(tmp_path / "x.png", [dict(problem=p, highlight=99)])
    with pytest.raises(ValueError, match="positions"):
        save_strip(tmp_path / "x.png", [dict(problem=p, positions=np.zeros((2, 3)))])
    with pytest.raises(ValueError, match="panel"):
        save_strip(tmp_path / "x.png", [])


@pytest.mark.timeout(120)
def test_every_placement_is_top_down_reachable(problems):
    """The Panda's IK reaches a grasp and a pre-grasp 10 cm above every object."""
    import jax
    import jax.numpy as jnp

    from envs.world.kinematics import reachable_top_down

    targets, yaws = [], []
    for p in problems:
        for i, s in enumerate(p.shapes):
            grasp = p.start_pos[i] + [0.0, 0.0, s.height - min(0.02, s.height / 2)]
            grasp[2] -= p.table_height  # Base frame: the base sits at the table height.
            targets += [grasp, grasp + [0.0, 0.0, 0.10]]
            yaws += [p.yaw[i]] * 2
    ok = jax.jit(jax.vmap(reachable_top_down))(jnp.asarray(np.array(targets), jnp.float32),
                                               jnp.asarray(np.array(yaws), jnp.float32))
    assert bool(np.all(np.asarray(ok)))
