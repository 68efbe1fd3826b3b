"""Object families and user meshes, checked against independent geometry."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from envs.world.families import FAMILIES
from envs.world.mesh_shapes import load_mesh_shape
from envs.world.objects import MAX_VERTICES, ObjectShape, hull_shape, sample_shape


def _fan_centroid(poly):
    """Area centroid by triangle fan (independent of the shoelace code under test)."""
    a = poly[0]
    tris = [(a, poly[i], poly[i + 1]) for i in range(1, len(poly) - 1)]
    cross = lambda u, v: u[0] * v[1] - u[1] * v[0]
    areas = np.array([0.5 * cross(b - a, c - a) for a, b, c in tris])
    cents = np.array([(a + b + c) / 3.0 for a, b, c in tris])
    return (areas[:, None] * cents).sum(0) / areas.sum()


@pytest.mark.parametrize("split", ["train", "test"])
def test_families_sizes_convexity_and_frame(split):
    rng = np.random.default_rng(123)
    for family in FAMILIES[split]:
        for _ in range(8):
            s = sample_shape(rng, split, family)
            assert s.family == family
            assert 4 <= len(s.vertices) <= MAX_VERTICES
            fp = s.footprint()
            extent = fp.max(0) - fp.min(0)
            assert 0.03 - 1e-6 <= extent.max() <= 0.08 + 1e-6
            assert 0.03 - 1e-6 <= s.height <= 0.10 + 1e-6
            # Object frame: bottom at z=0 with a flat base, footprint centroid at origin.
            assert s.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
            assert np.sum(np.abs(s.vertices[:, 2]) < 1e-9) >= 3
            np.testing.assert_allclose(_fan_centroid(fp), 0.0, atol=1e-9)
            # Every vertex lies inside every face's half-space (convex, outward faces).
            tri = s.vertices[s.faces]
            normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            side = np.einsum("fk,vfk->vf", normals, s.vertices[:, None] - tri[None, :, 0])
            assert side.max() <= 1e-12
            # Faces close the hull: their volume equals scipy's hull volume.
            vol = np.einsum("fk,fk->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
            assert vol == pytest.approx(ConvexHull(s.vertices).volume, rel=1e-9)
            assert s.footprint_radius == pytest.approx(
                np.linalg.norm(s.vertices[:, :2], axis=1).max())


def test_splits_disjoint_and_reproducible():
    a = sample_shape(np.random.default_rng(7), "train")
    b = sample_shape(np.random.default_rng(7), "train")
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.rgba == b.rgba
    assert "frustum" not in FAMILIES["train"] and "frustum" in FAMILIES["test"]
    rng = np.random.default_rng(0)
    train_sides = {len(sample_shape(rng, "train", "prism").vertices) // 2 for _ in range(20)}
    test_sides = {len(sample_shape(rng, "test", "prism").vertices) // 2 for _ in range(20)}
    assert train_sides <= {8, 10} and test_sides <= {9, 11}
    aspect = lambda s: np.ptp(s.vertices[:, 0]) / np.ptp(s.vertices[:, 1])
    box_aspects = lambda split: [max(aspect(s), 1 / aspect(s)) for s in
                                 (sample_shape(rng, split, "box") for _ in range(20))]
    assert max(box_aspects("train")) < min(box_aspects("test"))


def test_bad_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="split"):
        sample_shape(rng, "val")
    with pytest.raises(ValueError, match="frustum"):
        sample_shape(rng, "train", "frustum")
    with pytest.raises(ValueError, match="vertices"):
        ObjectShape("x", "box", np.zeros((40, 3)), np.zeros((1, 3), int), (1, 0, 0, 1))
    with pytest.raises(ValueError, match="rgba"):
        ObjectShape("x", "box", np.eye(4, 3), np.array([[0, 1, 2]]), (2, 0, 0, 1))


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb"])
def test_user_mesh_formats(tmp_path, ext):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=2.0)  # 642 vertices, 2 m.
    mesh.apply_translation([5.0, -3.0, 1.0])
    path = tmp_path / f"ball.{ext}"
    mesh.export(path)
    s = load_mesh_shape(path, size=0.05, rgba=(0.1, 0.2, 0.3, 1.0))
    assert s.family == "mesh" and s.name == "ball" and s.rgba == (0.1, 0.2, 0.3, 1.0)
    assert len(s.vertices) <= MAX_VERTICES
    extent = s.vertices.max(0) - s.vertices.min(0)
    assert extent.max() == pytest.approx(0.05, rel=1e-9)
    assert s.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    # A 32-point hull of a sphere keeps most of its volume.
    assert s.volume() == pytest.approx(4 / 3 * np.pi * 0.025**3, rel=0.35)


def test_user_mesh_keeps_box_exactly(tmp_path):
    path = tmp_path / "brick.stl"
    trimesh.creation.box(extents=[4.0, 2.0, 1.0]).export(path)
    s = load_mesh_shape(path, size=0.08)
    np.testing.assert_allclose(s.vertices.max(0) - s.vertices.min(0), [0.08, 0.04, 0.02])
    assert s.volume() == pytest.approx(0.08 * 0.04 * 0.02)


def test_user_mesh_errors_name_the_file(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(ValueError, match="nope.obj"):
        load_mesh_shape(missing)
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.stl"):
        load_mesh_shape(empty)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"\x00\x01not a mesh at all\xff" * 10)
    with pytest.raises(ValueError, match="garbage.ply"):
        load_mesh_shape(garbage)
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    with pytest.raises(ValueError, match="flat.obj"):
        load_mesh_shape(flat)
    with pytest.raises(ValueError, match="size"):
        load_mesh_shape(flat, size=1.0)


def _standing_box(sx, sy, h, lean=0.0):
    """A box sx x sy x h (m) whose top is shifted by `lean` along x: a parallelepiped
    whose centre of mass lies lean/2 from the base centre (analytic)."""
    base = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2
    top = base + [lean, 0.0]
    v = np.vstack([np.c_[base, np.zeros(4)], np.c_[top, np.full(4, h)]])
    return hull_shape(v, "box", "box", (1.0, 0.0, 0.0, 1.0))


def test_standing_margin_against_the_analytic_centre_of_mass():
    from envs.world.objects import standing_margin

    # Upright box: the centre of mass is over the base centre, half the short side in.
    assert standing_margin(_standing_box(0.04, 0.02, 0.08)) == pytest.approx(0.01, abs=1e-9)
    # Leaning by 3 cm: the centre of mass is 1.5 cm along x, 0.5 cm inside the edge ...
    assert standing_margin(_standing_box(0.04, 0.06, 0.08, 0.03)) == pytest.approx(0.005)
    # ... by 6 cm it is 1 cm outside: the object falls over.
    assert standing_margin(_standing_box(0.04, 0.06, 0.08, 0.06)) == pytest.approx(-0.01)
    # A base of one point (a hull on its tip) cannot stand.
    tip = np.array([[0, 0, 0], [0.03, 0, 0.05], [-0.03, 0.02, 0.05], [0, -0.03, 0.05]])
    assert standing_margin(hull_shape(tip, "tip", "hull", (1.0, 0.0, 0.0, 1.0))) == -np.inf


def _tilt_after_3s(shape) -> float:
    """Tilt (deg) of `shape` after 3 s on a MuJoCo table box, released upright on it."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.02],
                            pos=[0, 0, -0.02])
    spec.add_mesh(name="m", uservert=shape.vertices.ravel().tolist(),
                  userface=shape.faces.ravel().tolist())
    body = spec.worldbody.add_body()
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="m")
    model = spec.compile()
    model.opt.timestep = 0.004
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=750)
    x, y = data.qpos[4:6]
    return float(np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1))))


@pytest.mark.parametrize("split", ["train", "test"])
def test_sampled_shapes_stand_where_rejected_hulls_fall_in_mujoco(split):
    """Every drawn shape stands (margin >= STAND_MARGIN, and upright after 3 s on a
    MuJoCo table); most random hulls that the check rejects fall over there."""
    from envs.world import families, objects

    rng = np.random.default_rng(7)
    shapes = [sample_shape(rng, split, "hull") for _ in range(12)]
    assert min(objects.standing_margin(s) for s in shapes) >= objects.STAND_MARGIN
    assert max(_tilt_after_3s(s) for s in shapes) < 5.0
    rejected = []
    while len(rejected) < 12:  # the hull generator alone, without the check
        points = families.GENERATORS["hull"](rng, split)
        raw = objects.hull_shape(points, "raw", "hull", (1, 0, 0, 1))
        if objects.standing_margin(raw) < 0.0:
            rejected.append(raw)
    assert sum(_tilt_after_3s(s) > 10.0 for s in rejected) >= 6
