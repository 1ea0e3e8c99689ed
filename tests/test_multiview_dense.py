"""Dense per-view depth (scan2cage.multiview.dense) on small textured synthetic logs.

One 12-view 320×240 torus log is rendered per module; a noisy-pose copy reuses its
pictures. Every check compares with the true scene (mesh and table) or with a
hand computation, never with our own output.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from multiview_helpers import Truth, render_log, reposed_log, soundness_samples, voxel_of

from scan2cage.errors import InvalidInput
from scan2cage.ingest.loader import open_view_log
from scan2cage.multiview.dense import (
    DenseOptions,
    _fuse,
    _inside,
    _lr_check,
    _place,
    _window_range,
    dense_depth,
)
from scan2cage.multiview.pipeline import MultiviewOptions, carve, multiview_rays
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.volume import VolumeCarver
from scan2cage.synthetic.viewpoints import PoseNoise

NOISE = PoseNoise(0.001, math.radians(0.1))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dense")
    torus = render_log(folder / "torus.mcap", "torus", seed=3, views=12)
    noisy = reposed_log(torus, folder / "torus_noisy.mcap", NOISE, seed=4)
    return {"torus": torus, "torus_noisy": noisy}


def _setup(path, noise: PoseNoise, dense: DenseOptions | None):
    with open_view_log(path) as src:
        truth = Truth(src.report.ground_truth)
    g = truth.generation["assumptions"]
    a = SensorAssumptions(range_noise=0.0, min_thickness=g["min_wall_thickness_m"],
                          min_feature_radius=g["min_feature_radius_m"], voxel_size=0.003,
                          pose_error_translation=noise.translation_m,
                          pose_error_rotation=noise.rotation_rad)
    roi = tuple(truth.generation["roi"])
    roi = (roi[0] - 0.04, roi[1] - 0.04, roi[2], roi[3] + 0.04, roi[4] + 0.04, roi[5] + 0.03)
    return truth, a, roi, MultiviewOptions(dense=dense)


@pytest.fixture(scope="module")
def runs(logs):
    out = {}
    for name, noise in (("torus", PoseNoise()), ("torus_noisy", NOISE)):
        truth, a, roi, options = _setup(logs[name], noise, DenseOptions())
        rays = multiview_rays(logs[name], roi=roi, assumptions=a, options=options)
        out[name] = (truth, rays, carve(rays))
    return out


def _points(rays):
    points, eps = [], []
    for b in rays.dense.bundles:
        kept = np.isfinite(b.ranges)
        points.append(b.origin + b.ranges[kept, None] * b.directions[kept])
        eps.append(b.range_noise[kept])
    return np.concatenate(points), np.concatenate(eps)


@pytest.mark.parametrize("name", ["torus", "torus_noisy"])
def test_dense_points_mostly_lie_within_their_eps_of_the_true_surface(runs, name):
    truth, rays, _ = runs[name]
    report = rays.dense.report
    assert report["pairs_matched"] == report["pairs"] >= 12
    points, eps = _points(rays)
    assert len(points) == report["pixels_kept"] > 20_000
    assert np.all(eps <= report["max_eps_m"])
    # S within ε of X̂ (module docstring): the true surface is within ε of the kept points
    distance = truth.distance(points)
    assert np.mean(distance > eps + truth.tolerance) < 1e-4
    # and the bound is not vacuous: most points are much closer than ε
    assert np.median(distance / eps) < 0.5


@pytest.mark.parametrize("name", ["torus", "torus_noisy"])
def test_every_dense_point_lies_within_its_eps_of_the_true_surface(runs, name):
    """Pixels on a depth region's rim or seen at a grazing angle are dropped: a few dozen of
    the far table, seen edge-on, passed both checks ~5 px off (beyond the assumed 1 px)."""
    truth, rays, _ = runs[name]
    points, eps = _points(rays)
    assert np.all(truth.distance(points) <= eps + truth.tolerance)


@pytest.mark.parametrize("name", ["torus", "torus_noisy"])
def test_dense_bounds_contain_the_truth_and_leave_less_unknown(runs, logs, name):
    truth, rays, bounds = runs[name]
    samples, inside = soundness_samples(truth, bounds.roi, 0.002, seed=5)
    cells, in_grid = voxel_of(bounds.outer.grid, samples)
    assert in_grid.all()
    assert np.all(bounds.outer.mask[cells][inside])
    assert not np.any(bounds.inner.mask[cells][~inside])
    sparse = carve(dataclasses.replace(rays, dense=None))
    # sparse points alone leave almost everything unknown; the depth maps carve the free space
    # (0.24 of the region on the noisy poses: rim and grazing pixels are dropped for soundness)
    assert bounds.stats["unknown_fraction"] < sparse.stats["unknown_fraction"] - 0.2
    dense = bounds.stats["multiview"]["dense"]
    assert len(dense["views"]) == 12 and min(v["coverage"] for v in dense["views"]) > 0.05
    assert 0 < dense["eps_m"]["p50"] <= dense["eps_m"]["max"] <= dense["max_eps_m"]


def test_textureless_views_give_no_depth_and_say_so(runs):
    _, rays, _ = runs["torus"]
    model = rays.model
    flat = tuple(dataclasses.replace(v, image=np.full_like(v.image, 128)) for v in model.views)
    result = dense_depth(dataclasses.replace(model, views=flat), rays.roi,
                         DenseOptions(neighbours=2), 0.0, 0.0, 0.005)
    assert result.bundles == [] and result.report["pixels_kept"] == 0
    assert all(v["coverage"] == 0 for v in result.report["views"])
    assert result.report["pairs_matched"] == result.report["pairs"] > 0


def test_views_without_baseline_are_counted_skips(runs):
    _, rays, _ = runs["torus"]
    model = rays.model
    same = np.repeat(model.poses[:1], len(model.views), axis=0)  # every camera in one place
    result = dense_depth(dataclasses.replace(model, poses=same), rays.roi, DenseOptions(),
                         0.0, 0.0, 0.005)
    assert result.bundles == [] and result.report["pairs"] == 0
    assert result.report["skipped"] == {
        "no partner view with enough overlap and baseline": len(model.views)}


def test_fuse_keeps_what_holds_with_at_most_one_pair_wrong_and_drops_contradictions():
    ranges = np.array([[1.01, 1.00, 1.00, np.nan, 1.00],
                       [1.02, 1.02, 1.50, 1.0, np.nan],
                       [1.015, np.nan, 1.01, np.nan, np.nan]])
    eps = np.array([[0.02, 0.01, 0.01, np.nan, 0.01],
                    [0.02, 0.02, 0.02, 0.01, np.nan],
                    [0.005, np.nan, 0.02, np.nan, np.nan]])
    r, e, dropped = _fuse(ranges, eps, 2)
    # pixel 0: [0.99, 1.03], [1.00, 1.04], [1.01, 1.02]; without pair 2: [1.00, 1.03], without
    # 0 or 1: [1.01, 1.02]; the union [1.00, 1.03]. Pixel 1, two pairs: their hull [0.99, 1.04]
    assert r[0] == pytest.approx(1.015) and e[0] == pytest.approx(0.015)
    assert r[1] == pytest.approx(1.015) and e[1] == pytest.approx(0.025)
    # pixel 2: [1.48, 1.52] meets neither other interval: no common point, dropped (the
    # assumption broke twice, or which pair is wrong is unknown); pixels 3, 4: one pair only
    assert np.isnan(r[2:]).all() and np.isnan(e[2:]).all() and dropped == 3


def test_fuse_is_the_union_over_the_dropped_pair_of_the_others_intersection():
    rng = np.random.default_rng(3)
    k, n = 4, 2000
    ranges = 1 + rng.normal(0, 0.01, (k, n))
    eps = rng.uniform(0.005, 0.03, (k, n))
    ranges[rng.random((k, n)) < 0.3] = np.nan
    r, e, _ = _fuse(ranges, eps, 2)
    for p in range(n):
        ok = np.flatnonzero(np.isfinite(ranges[:, p]))
        lo, hi = ranges[ok, p] - eps[ok, p], ranges[ok, p] + eps[ok, p]
        if len(ok) < 2 or lo.max() > hi.min():
            assert np.isnan(r[p])
            continue
        parts = [(np.delete(lo, j).max(), np.delete(hi, j).min()) for j in range(len(ok))]
        assert r[p] - e[p] == pytest.approx(min(a for a, _ in parts))
        assert r[p] + e[p] == pytest.approx(max(b for _, b in parts))


def test_fuse_counts_pairs_with_near_identical_partners_as_one():
    # a pixel of view 6 on the twin-ring mug (bench_dense_layouts): three pairs right, the
    # two with twin partners (3.5° apart) 14 mm off alike; truth at 1.000
    ranges = np.array([[1.000, 1.000], [1.000, np.nan], [1.001, np.nan], [1.014, 0.93],
                       [1.014, 0.93]])
    eps = np.array([[0.012, 0.01], [0.010, np.nan], [0.013, np.nan], [0.0057, 0.02],
                    [0.0057, 0.02]])
    r, e, _ = _fuse(ranges, eps, 2)  # each pair its own: "at most one wrong" fails
    assert not r[0] - e[0] <= 1.000 <= r[0] + e[0]
    r, e, dropped = _fuse(ranges, eps, 2, [0, 1, 2, 3, 3])
    assert r[0] - e[0] <= 1.000 <= r[0] + e[0]
    # pixel 1: the truth pair (1.00 ± 0.01) and the twins (0.93 ± 0.02) share no point
    assert np.isnan(r[1]) and dropped == 1
    # measured by the twins alone: one group, dropped
    r, _, dropped = _fuse(ranges[3:, :1], eps[3:, :1], 2, [3, 3])
    assert np.isnan(r[0]) and dropped == 1


def test_fuse_with_groups_is_the_union_over_the_dropped_group_of_the_others_intersection():
    rng = np.random.default_rng(4)
    k, n = 5, 2000
    groups = [0, 1, 1, 2, 2]
    ranges = 1 + rng.normal(0, 0.01, (k, n))
    eps = rng.uniform(0.005, 0.03, (k, n))
    ranges[rng.random((k, n)) < 0.3] = np.nan
    r, e, _ = _fuse(ranges, eps, 2, groups)
    label = np.array(groups)
    for p in range(n):
        ok = np.isfinite(ranges[:, p])
        lo, hi = ranges[:, p] - eps[:, p], ranges[:, p] + eps[:, p]
        if len(set(label[ok])) < 2 or lo[ok].max() > hi[ok].min():
            assert np.isnan(r[p])
            continue
        parts = [(lo[ok & (label != g)].max(), hi[ok & (label != g)].min())
                 for g in set(label[ok])]
        assert r[p] - e[p] == pytest.approx(min(a for a, _ in parts))
        assert r[p] + e[p] == pytest.approx(max(b for _, b in parts))


def test_a_rectified_pixel_is_kept_only_with_all_of_its_neighbourhood():
    disp = np.full((5, 6), 7.0, dtype=np.float32)
    disp[2, 0] = np.nan  # a pixel that failed a check
    kept = np.isfinite(_inside(disp, 1))
    # the border has no full 3×3 (outside counts as failed), and the failed pixel's
    # neighbours (rows 1–3, column 1) lose theirs
    expect = np.zeros((5, 6), dtype=bool)
    expect[1:4, 2:5] = True
    assert kept.tolist() == expect.tolist()
    assert np.array_equal(np.isfinite(_inside(disp, 0)), np.isfinite(disp))


def test_window_range_is_the_lowest_and_highest_checked_disparity_of_each_window():
    rng = np.random.default_rng(2)
    disp = rng.uniform(10, 40, (9, 11)).astype(np.float32)
    disp[rng.random(disp.shape) < 0.3] = np.nan
    lo, hi = _window_range(disp, 5)
    for y, x in np.ndindex(disp.shape):
        if np.isnan(disp[y, x]):
            assert np.isnan(lo[y, x]) and np.isnan(hi[y, x])
            continue
        window = disp[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3]  # cut at the border
        assert lo[y, x] == np.nanmin(window) and hi[y, x] == np.nanmax(window)
    same = _window_range(disp, 1)
    assert same[0] is disp and same[1] is disp  # A1: each pixel its own


def test_left_right_check():
    left = np.array([[np.nan, 2.0, 2.0, 3.5]], dtype=np.float32)
    right = np.array([[2.0, 2.0, 9.0, np.nan]], dtype=np.float32)
    # left x=1 → right x=-1 (outside); x=2 → right 0 (2.0 agrees); x=3 → right 0 (2.0 vs 3.5)
    assert np.isnan(_lr_check(left, right, 1.0, sign=-1))[0].tolist() == [True, True, False, True]


def test_bad_dense_options():
    with pytest.raises(InvalidInput, match="block_size"):
        DenseOptions(block_size=4)
    with pytest.raises(InvalidInput, match="disparity_error_px"):
        DenseOptions(disparity_error_px=0.0)
    with pytest.raises(InvalidInput, match="min_pairs ≥ 2"):  # the fusion lets one pair fail
        DenseOptions(min_pairs=1)


def test_dense_rays_are_carved_with_the_poses_error_not_the_sparse_snapping_angle(runs):
    """The sparse rays' lateral angle (keypoint error and snapping to their ray grid) widens
    the carving's rotation error; a dense pixel lies on its own grid ray, so its frame is
    carved with the declared pose error: exactly as a carver declaring only that would."""
    _, rays, _ = runs["torus"]
    declared = rays.declared.pose_error_rotation
    assert rays.carving.pose_error_rotation > declared + 1e-4  # the snapping angle
    frame = rays.dense.bundles[0]
    plain = VolumeCarver(rays.roi, dataclasses.replace(rays.carving,
                                                       pose_error_rotation=declared))
    plain.add(frame)
    chosen = VolumeCarver(rays.roi, rays.carving)
    chosen.add(frame, pose_error=(rays.carving.pose_error_translation, declared))
    widened = VolumeCarver(rays.roi, rays.carving)
    widened.add(frame)
    assert np.array_equal(chosen.covered, plain.covered)
    assert chosen.covered.sum() > widened.covered.sum()
    bounds = carve(rays)
    assert bounds.surface is not None and len(bounds.surface.tolerance) > 0


def test_views_without_enough_overlap_are_counted_skips(runs):
    """Each view's partners must see ``min_overlap`` of its sparse points; no view shares
    all of its points with another, so every view is a counted skip, not an empty result."""
    _, rays, _ = runs["torus"]
    result = dense_depth(rays.model, rays.roi, DenseOptions(min_overlap=1.0), 0.0, 0.0, 0.005)
    assert result.bundles == [] and result.report["pixels_kept"] == 0
    assert result.report["skipped"] == {
        "no partner view with enough overlap and baseline": len(rays.model.views)}


def test_rectified_images_hold_the_region_of_converging_wide_baseline_portraits():
    """Two 360×640 portraits 40° apart, 5 m from the region: each rectified image gets its own
    principal point, so the region lands inside both, and the disparity of every point is
    f·B/z + the offset (projected here with the rectifying rotations, independently)."""
    import cv2

    from scan2cage.ingest.camera import CameraModel

    k = np.array([[458.0, 0, 179.5], [0, 458.0, 319.5], [0, 0, 1]])
    cam = CameraModel(360, 640, k, "none")
    poses = []
    for angle in np.radians([-20.0, 20.0]):
        centre = 5.0 * np.array([np.sin(angle), 0.0, -np.cos(angle)])
        z = -centre / np.linalg.norm(centre)  # looks at the origin; optical y down (world -y)
        y = np.array([0.0, 1.0, 0.0])
        x = np.cross(y, z)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = np.stack([x, y, z], axis=1), centre
        poses.append(pose)
    pa, pb = poses
    rel = np.linalg.inv(pb) @ pa
    r1, r2, p1, p2, *_ = cv2.stereoRectify(k, np.zeros(5), k, np.zeros(5), (360, 640),
                                           rel[:3, :3], rel[:3, 3:].copy(),
                                           flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    shift = p2[0, 3]
    baseline = abs(shift) / p1[0, 0]
    crop = (-0.5, -0.5, -0.5, 0.5, 0.5, 0.5)
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.5, 0.5, (200, 3))
    # principal points aligned (cv2's own P1): a large part of the region is off the
    # 360-px-wide image (41 % of these points)
    za = (r1 @ (np.linalg.inv(pa)[:3, :3] @ points.T + np.linalg.inv(pa)[:3, 3:]))
    assert np.mean(np.abs(p1[0, 0] * za[0] / za[2] + p1[0, 2] - 179.5) > 180) > 0.3
    placed = _place(cam, cam, k, np.zeros(5), k, np.zeros(5), r1, r2, pa, pb, crop, False,
                    shift < 0, baseline, 4.0, 6.0, DenseOptions())
    q1, q2, (w, h), f, offset = placed
    assert f == pytest.approx(458.0)  # 40° at 4–6 m needs no coarser pixels here
    x = {}
    for name, pose, r, p in (("a", pa, r1, q1), ("b", pb, r2, q2)):
        local = r @ (np.linalg.inv(pose)[:3, :3] @ points.T + np.linalg.inv(pose)[:3, 3:])
        u, v = p[0, 0] * local[0] / local[2] + p[0, 2], p[1, 1] * local[1] / local[2] + p[1, 2]
        assert np.all((u >= 0) & (u < w) & (v >= 0) & (v < h)), name
        x[name] = u
    d = x["a"] - x["b"] if shift < 0 else x["b"] - x["a"]  # oriented: a left
    assert np.allclose(d, f * baseline / za[2] + offset, atol=1e-6)


def test_a_region_reaching_behind_both_rectified_cameras_still_places_the_pair():
    """A pair moving mostly towards the region (6 m and 4.2 m from it, 10° apart) with a
    region 5 m wide (as the fox's, grown by the carver's reach): corners of the region and of
    the images lie behind the rectified cameras, so their bounding boxes say nothing; the
    window is then what the view's rays that meet the region cover, and a figurine in the
    middle lands inside both rectified images (the old code skipped the pair as 'region of
    interest outside a view of the pair': view 12 of the fox lost 4 of its 6 pairs so)."""
    import cv2

    from scan2cage.ingest.camera import CameraModel

    k = np.array([[458.0, 0, 179.5], [0, 458.0, 319.5], [0, 0, 1]])
    cam = CameraModel(360, 640, k, "none")

    def looking_at_the_origin(centre):
        z = -centre / np.linalg.norm(centre)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = np.stack([x, np.cross(z, x), z], axis=1), centre
        return pose

    a = math.radians(10.0)
    pa = looking_at_the_origin(np.array([0.0, 0.0, -6.0]))
    pb = looking_at_the_origin(4.2 * np.array([math.sin(a), 0.0, -math.cos(a)]))
    rel = np.linalg.inv(pb) @ pa
    r1, r2, p1, p2, *_ = cv2.stereoRectify(k, np.zeros(5), k, np.zeros(5), (360, 640),
                                           rel[:3, :3], rel[:3, 3:].copy(),
                                           flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    assert abs(p2[0, 3]) > abs(p2[1, 3])  # a horizontal baseline
    shift = p2[0, 3]
    crop = (-2.5, -2.5, -2.5, 2.5, 2.5, 2.5)
    corners = np.array([[x, y, z] for x in crop[0::3] for y in crop[1::3] for z in crop[2::3]])
    for pose, r in ((pa, r1), (pb, r2)):  # why the corners' bounding box fails
        inv = np.linalg.inv(pose)
        assert np.any((r @ (inv[:3, :3] @ corners.T + inv[:3, 3:]))[2] < 0)
    placed = _place(cam, cam, k, np.zeros(5), k, np.zeros(5), r1, r2, pa, pb, crop, False,
                    shift < 0, abs(shift) / p1[0, 0], 3.0, 7.0, DenseOptions())
    assert not isinstance(placed, str), placed
    q1, q2, (w, h), _, _ = placed
    points = np.random.default_rng(2).uniform(-0.4, 0.4, (300, 3))
    for pose, r, p in ((pa, r1, q1), (pb, r2, q2)):
        inv = np.linalg.inv(pose)
        seen = inv[:3, :3] @ points.T + inv[:3, 3:]
        u0, v0 = k[0, 0] * seen[0] / seen[2] + k[0, 2], k[1, 1] * seen[1] / seen[2] + k[1, 2]
        assert np.all((u0 >= 0) & (u0 < 360) & (v0 >= 0) & (v0 < 640))  # in the photo
        local = r @ seen
        u, v = p[0, 0] * local[0] / local[2] + p[0, 2], p[1, 1] * local[1] / local[2] + p[1, 2]
        assert np.all((local[2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h))
