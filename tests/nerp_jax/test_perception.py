"""nerp_jax.perception on analytic frames: a pinhole camera over a plane with boxes."""

import numpy as np
import pytest

import nerp_jax
from nerp_jax import perception as pc
from nerp_jax.perception import camera as cam

H, W, F = 48, 64, 60.0
K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1.0]])
TABLE_Z = 0.4
CAMERA_Z = 1.4
# Looking straight down from (0, 0, CAMERA_Z): optical z = world -z, x = world x, y = -y.
POSE = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, CAMERA_Z], [0, 0, 0, 1]])
BOXES = ((3, (-0.15, -0.1), 0.05, 0.06), (7, (0.12, 0.08), 0.04, 0.03))  # id, xy, half side, height
CONFIG = pc.PerceptionConfig(max_objects=4, num_points=32, table="plane",
                             table_plane=(0, 0, 1, -TABLE_Z))


def scene():
    """(depth f32[H,W], labels int32[H,W]) of two boxes on the table, by ray casting."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    x_n, y_n = (u - K[0, 2]) / F, (v - K[1, 2]) / F
    depth = np.full((H, W), CAMERA_Z - TABLE_Z)
    labels = np.zeros((H, W), np.int32)
    for label, (bx, by), half, height in BOXES:
        z = CAMERA_Z - TABLE_Z - height
        wx, wy = x_n * z, -y_n * z  # world xy where the ray crosses the box top
        top = (np.abs(wx - bx) <= half) & (np.abs(wy - by) <= half)
        depth[top], labels[top] = z, label
    return depth.astype(np.float32), labels


def test_backprojection_inverts_the_pinhole_projection():
    depth, _ = scene()
    points = np.asarray(cam.backproject(depth, K, POSE)).reshape(H, W, 3)
    local = (points - POSE[:3, 3]) @ POSE[:3, :3]  # world -> optical
    np.testing.assert_allclose(local[..., 2], depth, atol=1e-5)
    v, u = np.mgrid[0:H, 0:W]
    np.testing.assert_allclose(F * local[..., 0] / local[..., 2] + K[0, 2], u, atol=1e-3)
    np.testing.assert_allclose(F * local[..., 1] / local[..., 2] + K[1, 2], v, atol=1e-3)


def test_boxes_become_their_top_faces():
    depth, labels = scene()
    obs, report = pc.perceive(depth, K, POSE, labels, config=CONFIG)
    assert np.asarray(obs.mask).tolist() == [True, True, False, False]
    assert report.label.tolist() == [3, 7, -1, -1]  # ascending label id
    assert report.pixels[:2].tolist() == [int((labels == 3).sum()), int((labels == 7).sum())]
    points = np.asarray(obs.points)
    for slot, (_, (bx, by), half, height) in enumerate(BOXES):
        np.testing.assert_allclose(points[slot, :, 2], TABLE_Z + height, atol=1e-5)
        assert np.all(np.abs(points[slot, :, 0] - bx) <= half + 1e-6)
        np.testing.assert_allclose(points[slot, :, :2].mean(0), (bx, by), atol=0.01)
    assert np.all(points[2:] == 0) and np.all(np.isfinite(points))


def test_uint16_depth_and_fx_fy_cx_cy_give_the_same_clouds():
    depth, labels = scene()
    ref, _ = pc.perceive(depth, K, POSE, labels, config=CONFIG)
    millimetres = np.round(depth * 1000).astype(np.uint16)
    obs, _ = pc.perceive(millimetres, (F, F, K[0, 2], K[1, 2]), POSE, labels,
                         depth_scale=0.001, config=CONFIG)
    np.testing.assert_allclose(obs.points, ref.points, atol=1e-3)


def test_table_fit_finds_the_plane_and_drops_table_labelled_pixels():
    depth, labels = scene()
    labels = np.where(labels == 0, 9, labels)  # the table carries id 9
    config = pc.PerceptionConfig(max_objects=4, num_points=32, background_ids=(9,))
    obs, report = pc.perceive(depth, K, POSE, labels, config=config)
    np.testing.assert_allclose(report.plane, [0, 0, 1, -TABLE_Z], atol=1e-4)
    assert report.label.tolist()[:2] == [3, 7] and int(np.sum(obs.mask)) == 2


def test_bleeding_onto_the_table_is_removed_and_counted():
    depth, labels = scene()
    bled = labels.copy()
    grown = np.zeros_like(labels, bool)
    grown[1:] |= labels[:-1] == 3
    grown[:, 1:] |= labels[:, :-1] == 3
    bled[grown & (labels == 0)] = 3  # the mask spills one pixel onto the table
    obs, report = pc.perceive(depth, K, POSE, bled, config=CONFIG)
    assert report.table[0] == int(np.sum(grown & (labels == 0)))
    assert report.kept[0] == int(np.sum(labels == 3))
    assert np.all(np.asarray(obs.points)[0, :, 2] > TABLE_Z + 0.05 - 1e-5)


def test_erosion_and_outliers_and_fps():
    depth, labels = scene()
    config = pc.PerceptionConfig(max_objects=4, num_points=16, table="plane",
                                 table_plane=(0, 0, 1, -TABLE_Z), erode_px=1, erode_keep=1,
                                 outlier_scale=3.0, sampling="fps")
    labels[0, 0] = 3  # a stray pixel far from object 3
    obs, report = pc.perceive(depth, K, POSE, labels, config=config)
    side = np.sqrt((labels[1:] == 3).sum())
    assert report.edge[0] > 0 and report.kept[0] <= (side - 2) ** 2 + 1
    assert report.outlier[0] + report.table[0] + report.edge[0] >= 1
    points = np.asarray(obs.points)[0]
    assert len(np.unique(points.round(6), axis=0)) == 16  # farthest points are distinct
    assert np.all(np.abs(points[:, :2] - BOXES[0][1]) <= BOXES[0][2])


def test_empty_frames_mask_every_slot_without_nan():
    depth, labels = scene()
    for d, lab in ((np.zeros_like(depth), labels), (depth, np.zeros_like(labels))):
        obs, report = pc.perceive(d, K, POSE, lab, config=CONFIG)
        assert not np.any(obs.mask) and np.all(np.asarray(obs.points) == 0)
        assert np.all(np.isfinite(np.asarray(obs.colors)))
    out = pc.plan_frames(None, obs, obs, None, None)
    assert out.result is None and "no object" in out.status


@pytest.mark.parametrize("change, message", [
    (dict(labels=np.zeros((H, W + 1), np.int32)), "labels shape"),
    (dict(intrinsics=np.eye(2)), "K must be 3x3"),
    (dict(intrinsics=np.diag([0.0, F, 1.0])), "singular"),
    (dict(pose=np.diag([1.0, 1.0, 2.0, 1.0])), "not a rigid transform"),
    (dict(pose=np.diag([1.0, 1.0, -1.0, 1.0])), "not a rigid transform"),
    (dict(labels=np.full((H, W), 300, np.int32)), "label id 300 out of range"),
    (dict(labels=np.full((H, W), -1, np.int32)), "label id -1 out of range"),
    (dict(depth=np.zeros((H, W), np.uint16)), "depth_scale"),
])
def test_bad_input_is_refused_naming_it(change, message):
    depth, labels = scene()
    args = dict(depth=depth, intrinsics=K, pose=POSE, labels=labels) | change
    with pytest.raises(ValueError, match=message):
        pc.perceive(args["depth"], args["intrinsics"], args["pose"], args["labels"],
                    config=CONFIG)


def test_open3d_extrinsic_is_the_inverse_pose():
    angle = 0.3
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                    [0, 0, 1]]
    pose[:3, 3] = (0.1, -0.2, 1.3)
    np.testing.assert_allclose(cam.pose_from_extrinsic(np.linalg.inv(pose)), pose, atol=1e-12)


def test_reconcile_re_merges_a_split_object():
    depth, labels = scene()
    target, target_report = pc.perceive(depth, K, POSE, labels, config=CONFIG)
    split = labels.copy()
    v, u = np.nonzero(labels == 3)
    split[v[u > u.mean()], u[u > u.mean()]] = 5
    current, report = pc.perceive(depth, K, POSE, split, config=CONFIG)
    assert int(np.sum(current.mask)) == 3
    out = pc.reconcile(current, target, pc.ReconcileConfig(merge_gap=0.03), report.kept,
                       target_report.kept)
    assert out.status == "ok" and out.merges == (("current", 0, 1),)
    np.testing.assert_allclose(np.asarray(out.current.centroids())[0],
                               np.asarray(target.centroids())[0], atol=0.005)


def test_reconcile_refuses_a_short_current_frame_then_drops_the_unmatched():
    depth, labels = scene()
    target, _ = pc.perceive(depth, K, POSE, labels, config=CONFIG)
    current, _ = pc.perceive(depth, K, POSE, np.where(labels == 7, 0, labels), config=CONFIG)
    assert "look again" in pc.reconcile(current, target).status
    out = pc.reconcile(current, target, pc.ReconcileConfig(refuse_short=False))
    assert out.status == "ok" and out.dropped == (("target", 1),)
    assert np.asarray(out.target.mask).tolist() == [True, False, False, False]


def test_noise_levels_are_seeded_and_none_changes_nothing():
    depth, labels = scene()
    d0, l0 = pc.corrupt(depth, labels, pc.noise_level("none"), np.random.default_rng(0))
    np.testing.assert_array_equal(l0, labels)
    np.testing.assert_array_equal(d0, depth)
    a = pc.corrupt(depth, labels, pc.noise_level("harsh"), np.random.default_rng(1))
    b = pc.corrupt(depth, labels, pc.noise_level("harsh"), np.random.default_rng(1))
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[0], b[0])
    with pytest.raises(ValueError, match="one of"):
        pc.noise_level("awful")


def test_noise_modes_one_at_a_time():
    depth, labels = scene()
    rng = np.random.default_rng(0)
    noise = pc.SegmentationNoise
    _, split = pc.corrupt(depth, labels, noise(split=1.0), rng)
    assert len(np.unique(split)) == 5 and np.array_equal(split > 0, labels > 0)
    _, missed = pc.corrupt(depth, labels, noise(miss=1.0, miss_small=1.0), rng)
    assert not np.any(missed)
    _, swapped = pc.corrupt(depth, labels, noise(swap=1.0), rng)
    assert np.array_equal(swapped > 0, labels > 0) and len(np.unique(swapped)) == 3
    noisy, _ = pc.corrupt(depth, labels, noise(depth_at_1m=0.003), rng)
    residual = (noisy - depth)[labels == 0]  # at 1 m from the camera: std 3 mm
    assert 0.0025 < residual.std() < 0.0035
    touching = labels.copy()
    touching[touching == 7] = 0
    touching[20:30, 40:50], touching[20:30, 50:60] = 4, 6
    _, merged = pc.corrupt(depth, touching, noise(merge=1.0), rng)
    assert len(np.unique(merged)) == 3  # 4 and 6 touch and merge; 3 stays alone
    _, grown = pc.corrupt(depth, labels, noise(boundary=1.0, boundary_px=3), rng)
    assert not np.array_equal(grown, labels)


def test_median_depth_and_mask_growth_undo_noise_and_erosion():
    depth, labels = scene()
    rng = np.random.default_rng(0)
    noisy = depth + np.where(labels > 0, 0.002 * rng.standard_normal(depth.shape), 0.0)
    eroded = labels.copy()
    v, u = np.nonzero(labels == 3)
    ring = (v == v.min()) | (v == v.max()) | (u == u.min()) | (u == u.max())
    eroded[v[ring], u[ring]] = 0  # the segmenter lost object 3's outer ring
    config = pc.PerceptionConfig(max_objects=4, num_points=32, table="plane",
                                 table_plane=(0, 0, 1, -TABLE_Z), depth_median_px=1,
                                 grow_px=2, grow_jump=0.01)
    obs, report = pc.perceive(noisy.astype(np.float32), K, POSE, eroded, config=config)
    assert report.grown[0] == int(ring.sum()) and report.kept[0] == int((labels == 3).sum())
    z = np.asarray(obs.points)[:2, :, 2]
    assert np.abs(z - (TABLE_Z + np.array([[0.06], [0.03]]))).max() < 0.004  # 2 mm noise, filtered
    np.testing.assert_allclose(np.asarray(obs.centroids())[0, :2], BOXES[0][1], atol=0.004)


def test_fusion_moves_each_object_to_its_median_reference_point():
    depth, labels = scene()
    base, _ = pc.perceive(depth, K, POSE, labels, config=CONFIG)
    frames = []
    for dx in (0.004, -0.001, 0.0, 0.03):  # object 0 moved in each frame
        points = np.array(base.points)
        points[0, :, 0] += dx
        frames.append(nerp_jax.make_observation(points, base.colors, base.mask))
    empty = nerp_jax.make_observation(np.zeros_like(points), None, np.zeros(4, bool))
    ref, fused = pc.fuse_frames([empty] + frames)
    assert ref == 1  # the first frame of the most common object count
    shift = np.asarray(fused.centroids()) - np.asarray(base.centroids())
    # object 0: the median of 4, -1 and 0 mm (30 mm is beyond the 2 cm gate)
    np.testing.assert_allclose(shift[0], 0.0, atol=1e-6)
    np.testing.assert_allclose(shift[1], 0.0, atol=1e-6)
