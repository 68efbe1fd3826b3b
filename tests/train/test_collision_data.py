"""Tests of the collision dataset: exact labels, balance, clouds, splits, files."""

import numpy as np
import pytest
import trimesh
from scipy.optimize import linprog

from envs.world.objects import ObjectShape
from train.data import collision as cd
from train.data import format as data_format


def box_shape(hx, hy, hz):
    verts = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (0.0, 2 * hz)])
    mesh = trimesh.convex.convex_hull(verts)
    return ObjectShape("box", "box", np.asarray(mesh.vertices), np.asarray(mesh.faces),
                       (1.0, 0.0, 0.0, 1.0))


def hulls_intersect_lp(va, vb):
    """Reference: convex hulls intersect iff some convex combinations coincide (an LP)."""
    na, nb = len(va), len(vb)
    a_eq = np.zeros((5, na + nb))
    a_eq[:3, :na], a_eq[:3, na:] = va.T, -vb.T
    a_eq[3, :na], a_eq[4, na:] = 1.0, 1.0
    res = linprog(np.zeros(na + nb), A_eq=a_eq, b_eq=[0, 0, 0, 1, 1], bounds=(0, None),
                  method="highs")
    return res.status == 0


@pytest.fixture(scope="module")
def pairs():
    config = cd.CollisionDataConfig(seed=11, num_points=64)
    return config, data_format.stack_items([cd.make_pair(config, i) for i in range(120)])


def test_signed_distance_of_boxes_is_analytic():
    a, b = box_shape(0.02, 0.03, 0.025), box_shape(0.01, 0.01, 0.02)
    # Gap along x: 0.1 - 0.02 - 0.01 = 0.07.
    assert cd.signed_distance(a, [0, 0, 0], 0.0, b, [0.1, 0, 0], 0.0) == pytest.approx(0.07, abs=1e-6)
    # Overlap of 4 mm along x (less than along y or z): penetration depth 4 mm.
    assert cd.signed_distance(a, [0, 0, 0], 0.0, b, [0.026, 0, 0], 0.0) == pytest.approx(-0.004, abs=1e-6)
    # Rotating b by 90 deg about z swaps nothing for a square footprint; a's does change.
    assert cd.signed_distance(a, [0.3, 0.1, 0.7], np.pi / 2, b, [0.3, 0.16, 0.7], 0.0) == \
        pytest.approx(0.16 - 0.1 - 0.02 - 0.01, abs=1e-6)
    # Stacked vertically with a 5 mm gap (b on top of a).
    assert cd.signed_distance(a, [0, 0, 0], 0.0, b, [0, 0, 0.055], 0.3) == pytest.approx(0.005, abs=1e-6)


def test_labels_match_lp_intersection_oracle(pairs):
    config, arrays = pairs
    # Rebuild the placements exactly as make_pair does, then compare with the LP oracle.
    checked = 0
    for i in range(0, 120, 3):
        placed = cd.make_pair_geometry(config, i)
        va = cd.world_vertices(placed["shape_a"], placed["pos_a"], placed["yaw_a"])
        vb = cd.world_vertices(placed["shape_b"], placed["pos_b"], placed["yaw_b"])
        d = float(arrays["distance"][i])
        if abs(d) > 1e-5:
            assert hulls_intersect_lp(va, vb) == (d < 0.0), (i, d)
            checked += 1
        assert bool(arrays["collides"][i]) == (d < 0.0)
    assert checked >= 35


def test_balanced_and_rich_in_near_contact(pairs):
    config, arrays = pairs
    d = arrays["distance"]
    assert 0.38 <= np.mean(arrays["collides"]) <= 0.62
    near = np.abs(d) <= config.near_band
    assert 0.35 <= np.mean(near) <= 0.65
    assert np.sum(near & (d < 0)) >= 15 and np.sum(near & (d > 0)) >= 15
    assert np.all(np.abs(d) <= config.far_band + 1e-4)
    assert np.all(np.isfinite(arrays["points_a"])) and np.all(np.isfinite(arrays["points_b"]))


def test_camera_cloud_sees_only_faces_facing_the_camera():
    shape = box_shape(0.02, 0.02, 0.03)
    rng = np.random.default_rng(0)
    pos = np.array([0.5, 0.0, 0.1])
    top = cd.sample_cloud(shape, pos, 0.3, rng, 500, camera_pos=(0.5, 0.0, 1.0))
    # Straight above: only the top face is visible.
    np.testing.assert_allclose(top[:, 2], 0.1 + 0.06, atol=1e-6)
    side = cd.sample_cloud(shape, pos, 0.0, rng, 2000, camera_pos=(0.0, 0.0, 1.0))
    assert np.all(side[:, 2] > 0.1 + 1e-6)  # never the bottom
    on_top = np.isclose(side[:, 2], 0.16, atol=1e-6)
    assert not np.any(np.isclose(side[:, 0], 0.52, atol=1e-6) & ~on_top)  # +x face: away
    assert np.mean(np.isclose(side[:, 0], 0.48, atol=1e-6) & ~on_top) > 0.05  # -x: seen
    whole = cd.sample_cloud(shape, pos, 0.0, rng, 2000)
    assert np.mean(np.isclose(whole[:, 2], 0.1, atol=1e-6)) > 0.05  # surface mode: bottom too
    lo, hi = pos + [-0.02, -0.02, 0] - 1e-6, pos + [0.02, 0.02, 0.06] + 1e-6
    assert np.all((whole >= lo) & (whole <= hi))


def test_pairs_are_seeded_and_splits_differ():
    config = cd.CollisionDataConfig(seed=3, num_points=16)
    a, b = cd.make_pair(config, 5), cd.make_pair(config, 5)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    other = cd.make_pair(cd.CollisionDataConfig(seed=3, num_points=16, split="test"), 5)
    assert not np.allclose(a["points_a"], other["points_a"])
    shapes = [cd.make_pair_geometry(cd.CollisionDataConfig(split="test"), i)["shape_a"]
              for i in range(12)]
    assert all("_test_" in s.name for s in shapes)


def test_generate_and_load(tmp_path):
    config = cd.CollisionDataConfig(seed=1, num_points=8)
    meta = cd.generate_collision(str(tmp_path), config, num_pairs=5, pairs_per_shard=2,
                                 progress=False)
    assert meta["num_shards"] == 3 and meta["num_samples"] == 5 and meta["split"] == "train"
    arrays = data_format.load_collision(str(tmp_path))
    assert arrays["points_a"].shape == (5, 8, 3) and arrays["points_a"].dtype == np.float32
    assert arrays["collides"].dtype == bool and arrays["distance"].dtype == np.float32
    np.testing.assert_array_equal(arrays["problem_index"], np.arange(5))
    assert meta["summary"]["num_pairs"] == 5


def test_config_validation():
    with pytest.raises(ValueError, match="split"):
        cd.CollisionDataConfig(split="val")
    with pytest.raises(ValueError, match="cloud_mode"):
        cd.CollisionDataConfig(cloud_mode="lidar")
    with pytest.raises(ValueError, match="near_band"):
        cd.CollisionDataConfig(near_band=0.1)
    with pytest.raises(ValueError, match="collide_fraction"):
        cd.CollisionDataConfig(collide_fraction=1.5)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_parallel_workers_write_the_same_dataset(tmp_path):
    config = cd.CollisionDataConfig(seed=2, num_points=8)
    serial = cd.generate_collision(str(tmp_path / "serial"), config, 6, 2, progress=False)
    parallel = cd.generate_collision(str(tmp_path / "parallel"), config, 6, 2, progress=False,
                                     workers=2)
    assert serial == parallel
    a = data_format.load_collision(str(tmp_path / "serial"))
    b = data_format.load_collision(str(tmp_path / "parallel"))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
