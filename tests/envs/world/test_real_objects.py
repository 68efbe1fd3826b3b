"""Packaged real objects, their checks, the decomposition cache and the `real` suite."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import trimesh

from envs.world import decompose as dec
from envs.world import real_objects as real
from envs.world.objects import MAX_VERTICES, ObjectShape, standing_margin


def _box(sx, sy, sz, z0=0.0):
    return np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
                     for z in (z0, z0 + sz)])


def test_packaged_objects_load_with_sources_and_split():
    manifest = real.read_manifest()
    names = {e["name"]: e for e in manifest["objects"]}
    assert {"mug", "can", "milk", "bread", "cup"} <= set(names)
    for entry in manifest["objects"] + manifest["rejected"]:
        assert entry["licence"].startswith("MIT") and entry["package"] and entry["files"]
    assert all(r["reason"] for r in manifest["rejected"])
    test, train = real.real_shapes("test"), real.real_shapes("train")
    assert not {s.name for s in test} & {s.name for s in train}
    for shape in test + train:
        assert shape.family == real.REAL_FAMILY and shape.parts and shape.visual is not None
        assert all(len(p) <= MAX_VERTICES for p in shape.parts)
        assert len(shape.parts) <= manifest["decompose"]["max_parts"]
        assert abs(shape.vertices[:, 2].min()) < 1e-9 and min(p[:, 2].min()
                                                              for p in shape.parts) >= 0
        assert standing_margin(shape) >= 0.003  # it stands on its parts' centre of mass
        assert real.min_width(shape.footprint()) <= real.GRIPPER_OPENING
    sizes = os.path.getsize
    total = sum(sizes(os.path.join(real.data_dir(), e["file"])) for e in manifest["objects"])
    assert total < 300_000


def test_corrupt_object_file_is_refused(tmp_path):
    entry = real.read_manifest()["objects"][0]
    src = os.path.join(real.data_dir(), entry["file"])
    bad = tmp_path / entry["file"]
    data = bytearray(open(src, "rb").read())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupt.*sha256"):
        real.load_object(bad, entry["name"], entry["sha256"])
    with pytest.raises(ValueError, match="does not exist"):
        real.load_object(tmp_path / "missing.npz", "x")


def test_rejections_give_reasons():
    wide = _box(0.10, 0.09, 0.03)
    faces = trimesh.convex.convex_hull(wide).faces
    with pytest.raises(real.RejectedObject, match="cannot be grasped.*10.0 cm|9.0 cm"):
        real.make_real_shape("tray", wide, faces, [wide])
    # an overhanging slab on a thin stem: its centre of mass lies outside the stem's base
    stem, top = _box(0.01, 0.01, 0.06), _box(0.06, 0.06, 0.02, z0=0.06) + [0.025, 0.0, 0.0]
    both = np.concatenate([stem, top])
    hull = trimesh.convex.convex_hull(both)
    with pytest.raises(real.RejectedObject, match="cannot stand"):
        real.make_real_shape("tee", hull.vertices, hull.faces, [stem, top], rest=False)


def test_rest_turns_a_lying_box_and_keeps_parts_on_the_table():
    tall = _box(0.03, 0.04, 0.09)  # stands on 3x4 cm; rests on its 4x9 cm face
    hull = trimesh.convex.convex_hull(tall)
    shape = real.make_real_shape("carton", hull.vertices, hull.faces, [tall])
    assert shape.height == pytest.approx(0.03, abs=1e-6)
    assert np.ptp(shape.parts[0], axis=0) == pytest.approx(np.ptp(shape.vertices, axis=0))


def test_read_mesh_bad_input(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        dec.read_mesh(tmp_path / "none.stl")
    junk = tmp_path / "junk.stl"
    junk.write_bytes(os.urandom(300))
    with pytest.raises(ValueError, match="junk.stl"):
        dec.read_mesh(junk)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(ValueError, match="empty.obj"):
        dec.read_mesh(empty)
    big = tmp_path / "big.stl"
    trimesh.creation.box((0.05, 0.05, 0.05)).export(big)
    with pytest.raises(ValueError, match="big.stl.*bytes"):
        dec.read_mesh(big, dec.MeshLimits(max_file_bytes=100))
    with pytest.raises(ValueError, match="big.stl.*triangles"):
        dec.read_mesh(big, dec.MeshLimits(max_faces=4))
    huge = tmp_path / "huge.stl"
    trimesh.creation.box((50.0, 50.0, 50.0)).export(huge)
    with pytest.raises(ValueError, match="huge.stl.*across"):
        dec.read_mesh(huge)
    # three triangles on one edge: non-manifold
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float) * 0.05
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    fin = tmp_path / "fin.obj"
    trimesh.Trimesh(v, f, process=False).export(fin)
    with pytest.raises(ValueError, match="fin.obj.*non-manifold"):
        dec.read_mesh(fin)


def test_decompose_cache_and_failures(tmp_path, monkeypatch):
    box = trimesh.creation.box((0.04, 0.04, 0.04))
    calls = []

    def fake(vertices, faces, config):
        calls.append(1)
        return [np.asarray(vertices)[:, :] * [1.0, 0.5, 1.0], np.asarray(vertices)]

    monkeypatch.setattr(dec, "_run_coacd", fake)
    config = dec.DecomposeConfig(max_parts=4)
    parts = dec.decompose(box.vertices, box.faces, config, tmp_path, "box")
    again = dec.decompose(box.vertices, box.faces, config, tmp_path, "box")
    assert len(calls) == 1 and len(again) == 2
    assert all(np.allclose(a, b) for a, b in zip(parts, again))
    (entry,) = list(tmp_path.iterdir())
    key = entry.stem
    assert key == dec.mesh_digest(box.vertices, box.faces, config)
    with np.load(entry) as z:
        data = {k: z[k] for k in z.files}
    data["vertices"] = data["vertices"] + 1e-3  # contents changed, digest kept
    with open(entry, "wb") as f:
        np.savez(f, **data)
    with pytest.raises(ValueError, match=f"{key}.npz.*corrupt"):
        dec.decompose(box.vertices, box.faces, config, tmp_path, "box")

    def broken(vertices, faces, config):
        raise RuntimeError("qhull exploded")

    monkeypatch.setattr(dec, "_run_coacd", broken)
    other = tmp_path / "other"
    with pytest.raises(ValueError, match="decomposition of 'cube.stl' failed.*exploded"):
        dec.decompose(box.vertices * 2, box.faces, config, other, "cube.stl")
    monkeypatch.setattr(dec, "_run_coacd", lambda v, f, c: [np.asarray(v)] * 5)
    with pytest.raises(ValueError, match="5 parts, more than the budget of 4"):
        dec.decompose(box.vertices * 3, box.faces, config, other, "cube.stl")
    assert not other.exists() or not list(other.iterdir())  # nothing half-written


def test_parts_collide_and_the_camera_sees_the_visual_mesh():
    from envs.world import camera, problems, scene as scene_lib

    small, big = _box(0.03, 0.03, 0.03), _box(0.07, 0.07, 0.03)
    hull = trimesh.convex.convex_hull(small)
    shape = ObjectShape("probe", "real", hull.vertices, hull.faces, (0.9, 0.2, 0.2, 1.0),
                        parts=(big,), visual=(hull.vertices, hull.faces))
    other = real.real_shapes("test")[0]
    problem = problems.generate_problem(3, 2, "test", shapes=[shape, other])
    scene = scene_lib.build_scene(problem)
    model = scene.mj_model
    geoms = scene.object_geom_ids()
    assert set(scene.geom_object[geoms]) == {0, 1}
    visual = scene.obj_geom_ids
    assert np.all(model.geom_contype[visual] == 0) and np.all(model.geom_conaffinity[visual] == 0)
    assert model.body_mass[scene.obj_body_ids[0]] == pytest.approx(
        0.07 * 0.07 * 0.03 * scene_lib.OBJECT_DENSITY, rel=1e-6)  # the part's mass only
    obs = camera.observe_c(scene, problem.start_pos, np.random.default_rng(0))
    local = np.asarray(obs.points[0]) - problem.start_pos[0]
    c, s = np.cos(-problem.yaw[0]), np.sin(-problem.yaw[0])
    xy = local[:, :2] @ np.array([[c, s], [-s, c]])
    assert obs.mask[0] and np.abs(xy).max() < 0.015 + 1e-4  # the 3 cm visual box, not the part


def test_real_suite_problems():
    from envs.world import suites

    spec = suites.get_suite("real")
    assert spec.object_range == (4, 8)
    a = suites.make_problems("real", 0, 2, num_objects=6)
    b = suites.make_problems("real", 0, 2, num_objects=6)
    test_names = {s.name for s in real.real_shapes("test")}
    for p, q in zip(a, b):
        assert np.array_equal(p.start_pos, q.start_pos)
        assert {s.name.rsplit("_", 1)[0] for s in p.shapes} <= test_names
        assert len({s.rgba for s in p.shapes}) == p.num_objects  # distinct colours
    train = suites.make_problems("real", 0, 1, num_objects=4, split="train")[0]
    assert {s.name.rsplit("_", 1)[0] for s in train.shapes} <= {
        s.name for s in real.real_shapes("train")}
    with pytest.raises(ValueError, match="real"):
        spec.generate(1, 3)
