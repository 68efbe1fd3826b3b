"""User mesh files: huge, non-watertight, zero-volume, or not a mesh at all.

`envs.world.mesh_shapes.load_mesh_shape` must either return a valid tabletop object (documented:
only the vertices' convex hull is used, so holes and bad faces do not matter) or raise a
ValueError naming the file, in bounded time. (tests/envs/world/test_objects.py covers the
formats, an exact box, a missing/empty/garbage/flat file and the size argument.)
"""

from __future__ import annotations

import collections
import os
import time

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from envs.world import mesh_shapes
from envs.world.mesh_shapes import load_mesh_shape
from envs.world.objects import MAX_VERTICES

TRIED: collections.Counter = collections.Counter()
PROPERTY = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])
EXTENSIONS = ("obj", "stl", "ply", "glb", "off")


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    yield
    if TRIED:
        print(f"\nmesh files tried: {sum(TRIED.values())} {dict(sorted(TRIED.items()))}")


def assert_valid_shape(shape, size):
    assert shape.family == "mesh" and 4 <= len(shape.vertices) <= MAX_VERTICES
    extent = shape.vertices.max(0) - shape.vertices.min(0)
    assert extent.max() == pytest.approx(size, rel=1e-9)
    assert shape.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert shape.volume() > 0


@pytest.mark.timeout(120)
def test_a_million_face_mesh_loads_in_bounded_time(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=8, radius=0.5)  # 1,310,720 faces
    assert len(sphere.faces) >= 10**6
    path = tmp_path / "huge.ply"
    sphere.export(path)
    start = time.perf_counter()
    shape = load_mesh_shape(path, size=0.06)
    elapsed = time.perf_counter() - start
    assert elapsed < 20.0, f"{elapsed:.1f} s"  # about 1 s on 2 CPU cores; unthinned: 25 s
    assert_valid_shape(shape, 0.06)
    assert shape.volume() == pytest.approx(4 / 3 * np.pi * 0.03**3, rel=0.35)


def test_thinned_large_mesh_keeps_a_box_exactly(tmp_path):
    box = trimesh.creation.box(extents=[4.0, 2.0, 1.0])
    for _ in range(7):
        box = box.subdivide()  # 196,608 faces, every vertex on the box surface
    assert len(box.vertices) > mesh_shapes.HULL_INPUT_LIMIT
    path = tmp_path / "fine_brick.ply"
    box.export(path)
    shape = load_mesh_shape(path, size=0.08)
    np.testing.assert_allclose(shape.vertices.max(0) - shape.vertices.min(0),
                               [0.08, 0.04, 0.02], rtol=1e-9)
    assert shape.volume() == pytest.approx(0.08 * 0.04 * 0.02, rel=1e-6)  # corners kept


def test_oversized_file_is_refused_before_reading(tmp_path, monkeypatch):
    path = tmp_path / "big.stl"
    trimesh.creation.box().export(path)
    monkeypatch.setattr(mesh_shapes, "MAX_MESH_FILE_BYTES", os.path.getsize(path) - 1)
    with pytest.raises(ValueError, match=r"big\.stl.*MB, more than"):
        load_mesh_shape(path)


@PROPERTY
@given(data=st.data(), ext=st.sampled_from(("obj", "stl", "ply")),
       defect=st.sampled_from(["holes", "soup", "flipped", "duplicated", "vertex_cloud"]))
def test_non_watertight_meshes_give_the_hull_of_their_vertices(tmp_path_factory, data, ext,
                                                               defect):
    """Holes, a shuffled triangle soup, flipped or duplicated faces, extra vertices inside:
    the same object as the closed mesh of the same vertices."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31), label="seed"))
    closed = trimesh.creation.icosphere(subdivisions=0)  # 12 vertices: no simplification
    closed.apply_scale(rng.uniform(0.5, 2.0, 3))
    faces = closed.faces.copy()
    vertices = closed.vertices.copy()
    if defect == "holes":
        faces = faces[rng.permutation(len(faces))[: len(faces) // 2]]
        faces = np.concatenate([faces, closed.faces[:1]])
    elif defect == "soup":
        vertices = vertices[faces].reshape(-1, 3)  # every triangle its own vertices
        faces = np.arange(len(vertices)).reshape(-1, 3)[rng.permutation(len(faces))]
    elif defect == "flipped":
        flip = rng.random(len(faces)) < 0.5
        faces[flip] = faces[flip][:, ::-1]
    elif defect == "duplicated":
        faces = np.concatenate([faces, faces[: len(faces) // 3]])
    elif defect == "vertex_cloud":  # interior vertices in degenerate triangles
        inner = rng.uniform(-0.3, 0.3, (30, 3))
        vertices = np.concatenate([vertices, inner])
        extra = np.arange(len(closed.vertices), len(vertices)).reshape(-1, 3)
        faces = np.concatenate([faces, extra])
    # every vertex referenced by some face, so the hull of the file is the closed hull
    used = np.unique(faces)
    missing = np.setdiff1d(np.arange(len(vertices)), used)
    if len(missing):
        pad = np.resize(missing, -(-len(missing) // 3) * 3).reshape(-1, 3)
        faces = np.concatenate([faces, pad])
    path = tmp_path_factory.mktemp("mesh") / f"{defect}.{ext}"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    reference = tmp_path_factory.mktemp("mesh") / f"closed.{ext}"
    closed.export(reference)
    TRIED[f"non_watertight/{defect}"] += 1
    got, want = load_mesh_shape(path, size=0.05), load_mesh_shape(reference, size=0.05)
    assert_valid_shape(got, 0.05)
    assert got.volume() == pytest.approx(want.volume(), rel=1e-6)
    np.testing.assert_allclose(np.sort(got.vertices, axis=0), np.sort(want.vertices, axis=0),
                               atol=1e-9)


@PROPERTY
@given(data=st.data(), ext=st.sampled_from(("obj", "stl", "ply")),
       kind=st.sampled_from(["plane", "line", "point", "float32_plane"]))
def test_zero_volume_meshes_are_named_errors(tmp_path_factory, data, ext, kind):
    """Vertices on a tilted plane, a line or a point, anywhere: exact in the file (small
    integers times a power of two), or a plane rotated far from the origin whose float32
    coordinates make it a hull a fraction of a micrometre thick."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31), label="seed"))
    count = data.draw(st.integers(4, 60), label="vertices")
    scale = 2.0 ** data.draw(st.integers(-10, 10), label="log2 scale")
    uv = rng.integers(-50, 51, (count, 2)).astype(np.float64)
    a, b, c = rng.integers(-3, 4, 3)
    offset = rng.integers(-100, 101, 3)
    if kind == "plane":
        local = np.column_stack([uv, a * uv[:, 0] + b * uv[:, 1]])
    elif kind == "line":
        local = uv[:, :1] * np.array([1, a, b])
    elif kind == "point":
        local = np.zeros((count, 3))
    if kind == "float32_plane":
        flat = np.column_stack([uv / 50.0, np.zeros(count)])
        rotation = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
        vertices = flat @ rotation.T + rng.uniform(-100, 100, 3)
    else:
        vertices = (local + offset + c) * scale
    faces = np.arange(count - count % 3).reshape(-1, 3)
    path = tmp_path_factory.mktemp("flat") / f"{kind}.{ext}"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    TRIED[f"zero_volume/{kind}"] += 1
    with pytest.raises(ValueError, match=rf"{kind}\.{ext}'.*(zero volume|no 3-D convex hull|"
                                         "fewer than 4 distinct)"):
        load_mesh_shape(path)


@PROPERTY
@given(content=st.one_of(st.binary(max_size=4096),
                         st.text(max_size=400).map(lambda t: t.encode("utf-8")),
                         st.sampled_from([b"", b"\n", b"solid x\nendsolid x\n", b"ply\n",
                                          b"v 0 0 0\nv nan 1 1\nv 1 0 1\nv 0 1 1\nf 1 2 3\n",
                                          b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 9\n",
                                          b"glTF\x02\x00\x00\x00\xff\xff\xff\xff"])),
       ext=st.sampled_from(EXTENSIONS))
def test_files_that_are_not_meshes_are_named_errors(tmp_path_factory, content, ext):
    """Random bytes, text, empty files, truncated headers, NaN vertices, bad indices."""
    path = tmp_path_factory.mktemp("junk") / f"junk.{ext}"
    path.write_bytes(content)
    TRIED[f"not_a_mesh/{ext}"] += 1
    start = time.perf_counter()
    try:
        shape = load_mesh_shape(path)
    except ValueError as err:
        assert f"junk.{ext}" in str(err), err
    else:  # bytes that happen to parse as a real solid must give a real object
        TRIED["not_a_mesh/parsed as a solid"] += 1
        assert_valid_shape(shape, 0.06)
    assert time.perf_counter() - start < 10.0


def test_paths_that_are_not_files_are_named_errors(tmp_path):
    (tmp_path / "folder.obj").mkdir()
    for path in (tmp_path / "folder.obj", tmp_path / "missing.stl"):
        with pytest.raises(ValueError, match=f"{path.name}' does not exist"):
            load_mesh_shape(path)
    unknown = tmp_path / "mesh.unknownformat"
    trimesh.creation.box().export(tmp_path / "box.stl")
    unknown.write_bytes((tmp_path / "box.stl").read_bytes())
    with pytest.raises(ValueError, match=r"mesh\.unknownformat' could not be read"):
        load_mesh_shape(unknown)
