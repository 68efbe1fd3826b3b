"""Bring your own mesh: resting on the most stable face, simplification that keeps the
base, the standing check of generate_problem, colours from the file or distinct ones."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from envs.world import hull_geometry, mesh_shapes, objects
from envs.world.mesh_shapes import load_mesh_shape
from envs.world.objects import STAND_MARGIN, standing_margin
from envs.world.problems import generate_problem


def _export(mesh, path):
    mesh.export(path)
    return path


def _tilted_box(dims=(0.06, 0.04, 0.02), angle=0.5):
    box = trimesh.creation.box(dims)
    box.apply_transform(trimesh.transformations.rotation_matrix(angle, [1.0, 0.3, 0.0]))
    return box


def test_a_tilted_box_rests_on_its_largest_face(tmp_path):
    """A 6 x 4 x 2 cm box tipped 29 degrees: as loaded it stands on an edge, which
    generate_problem refuses; turned onto its most stable face it lies on the 6 x 4
    face (tipping angle atan(2 / 1) against atan(1 / 2) and atan(1 / 3))."""
    path = _export(_tilted_box(), tmp_path / "tilted.stl")
    as_is = load_mesh_shape(path, size=0.06)
    assert standing_margin(as_is) < STAND_MARGIN
    box = objects.sample_shape(np.random.default_rng(0), "test", "box")
    with pytest.raises(ValueError, match=r"shapes\[0\] \('tilted'\) cannot stand"):
        generate_problem(1, 2, "test", shapes=[as_is, box])
    rested = load_mesh_shape(path, size=0.06, rest_on_stable_face=True)
    assert rested.height == pytest.approx(0.02, abs=1e-6)
    footprint = ConvexHull(rested.footprint()).volume
    assert footprint == pytest.approx(0.06 * 0.04, rel=1e-4)
    assert standing_margin(rested) == pytest.approx(0.02, abs=1e-6)  # half the short side
    problem = generate_problem(1, 2, "test", shapes=[rested, box])
    assert problem.shapes[0].height == pytest.approx(0.02, abs=1e-6)


def test_the_chosen_face_has_the_largest_tipping_angle():
    """Against a brute force over every face of random hulls: turn the hull onto that
    face and measure the centre of mass's margin inside its base and its height."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        hull = trimesh.convex.convex_hull(rng.normal(size=(40, 3)) * [0.03, 0.02, 0.015])
        best = -np.inf
        for n in hull.face_normals:
            rot = hull_geometry.rotation_to_down(n)
            v = hull.vertices @ rot.T
            np.testing.assert_allclose(rot @ n, [0, 0, -1], atol=1e-12)
            v[:, 2] -= v[:, 2].min()
            base = v[v[:, 2] <= 1e-9, :2]
            if len(base) < 3:
                continue
            try:
                eq = ConvexHull(base).equations
            except Exception:
                continue
            com = np.asarray(hull.center_mass) @ rot.T
            com_h = com[2] - (hull.vertices @ rot.T)[:, 2].min()
            margin = -(eq[:, :2] @ com[:2] + eq[:, 2]).max()
            best = max(best, np.arctan2(margin, com_h))
        _, angles = mesh_shapes.tipping_angles(hull)
        assert angles.max() == pytest.approx(best, abs=1e-9)


def test_simplification_keeps_the_base(tmp_path):
    """A mushroom: a 48-sided foot (radius 1.5 cm) under a wide dome of many vertices.
    Farthest-point sampling alone keeps the dome; the kept base stands as the full mesh."""
    foot = trimesh.creation.cylinder(radius=0.015, height=0.03, sections=48)
    foot.apply_translation([0, 0, 0.015])
    dome = trimesh.creation.icosphere(subdivisions=3, radius=0.035)
    dome.apply_translation([0, 0, 0.06])
    mesh = trimesh.util.concatenate([foot, dome])
    path = _export(mesh, tmp_path / "mushroom.ply")
    shape = load_mesh_shape(path, size=0.07)
    assert len(shape.vertices) <= objects.MAX_VERTICES
    scale = 0.07 / (mesh.bounds[1] - mesh.bounds[0]).max()
    base = shape.vertices[shape.vertices[:, 2] <= 1e-9]
    assert len(base) == hull_geometry.MAX_BASE_VERTICES
    radius = np.linalg.norm(base[:, :2], axis=1)
    np.testing.assert_allclose(radius, 0.015 * scale, rtol=1e-6)
    assert standing_margin(shape) > 0.9 * 0.015 * scale
    plain = objects.hull_shape(np.asarray(trimesh.convex.convex_hull(
        mesh.vertices * scale).vertices), "plain", "mesh", (1, 1, 1, 1))
    assert standing_margin(plain) < standing_margin(shape)  # what keeping the base changes


def test_colours_from_the_file_or_distinct(tmp_path):
    red = trimesh.creation.box((0.05, 0.04, 0.03))
    red.visual.face_colors = [204, 51, 0, 255]
    coloured = load_mesh_shape(_export(red, tmp_path / "red.ply"))
    np.testing.assert_allclose(coloured.rgba, (0.8, 0.2, 0.0, 1.0), atol=1e-6)
    assert coloured.has_color
    given = load_mesh_shape(tmp_path / "red.ply", rgba=(0.1, 0.2, 0.3, 1.0))
    assert given.rgba == (0.1, 0.2, 0.3, 1.0)
    plain = [load_mesh_shape(_export(m, tmp_path / f"plain{k}.obj")) for k, m in enumerate(
        (trimesh.creation.box((0.05, 0.04, 0.03)),
         trimesh.creation.cylinder(0.02, 0.04, sections=12),
         trimesh.creation.box((0.03, 0.03, 0.05))))]
    assert not any(s.has_color for s in plain)
    problem = generate_problem(2, 4, "test", shapes=[*plain, coloured])
    rgb = np.array([s.rgba[:3] for s in problem.shapes])
    gaps = np.linalg.norm(rgb[:, None] - rgb[None], axis=-1)[np.triu_indices(4, 1)]
    assert gaps.min() > 0.3
    assert problem.shapes[3] is coloured and all(s.has_color for s in problem.shapes)
