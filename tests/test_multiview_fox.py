"""The real fox photos: reconstructed with their COLMAP poses held fixed, bounded, pictured.

The fox's true shape is unknown, so the checks are the reconstruction's own
quality (views registered, reprojection error, pose consistency) and that
every reconstructed point in the region lies in P⁺. Units are COLMAP's
(arbitrary): the cameras stand 4–6 units from the figurine.
"""

from __future__ import annotations

import numpy as np
import pytest
from convert_fox import convert
from ingest_helpers import REALDATA

from scan2cage.multiview.dense import DenseOptions
from scan2cage.multiview.pipeline import MultiviewOptions, carve, multiview_rays
from scan2cage.multiview.rays import virtual_pinhole
from scan2cage.multiview.selection import ViewSelection
from scan2cage.multiview.sfm import SfmOptions
from scan2cage.multiview.uncertainty import PointErrorModel
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.report.plot_bounds import plot_bounds

CENTRE = np.array([0.1, -0.1, -0.1])  # where the 20 optical axes pass closest
ROI = (*(CENTRE - 2.0), *(CENTRE + 2.0))
FOX = SensorAssumptions(range_noise=0.0, min_thickness=0.4, min_feature_radius=0.2,
                        voxel_size=0.05)  # fox units; ears ≈ 0.5 thick
OPTIONS = MultiviewOptions(
    selection=ViewSelection(max_views=20),  # all 20 photos: more pairs measure each fox pixel
    sfm=SfmOptions(max_image_size=640),  # SIFT on 360×640 copies of the 1080×1920 photos
    errors=PointErrorModel(pixel_sigma=1.0),  # JPEG photos: keypoints good to 3 px
    max_grid_side=512,
    # the fox's texture is smooth: blocks of 9 and min_texture 2 match far more of it (fox
    # coverage per view min / median / max 0.3 / 2.7 / 18.7 % → 1.6 / 9.5 / 82.9 %). Blocks
    # above 5 need the window bound, and with Δ = 3 px they left a pixel 1.57 ε off on a
    # 48-view mug; at Δ = 4 px no pixel is beyond ε on any layout of
    # benchmarks/bench_dense_layouts.py (largest 0.66 ε)
    dense=DenseOptions(block_size=9, min_texture=2.0, window_bound=True,
                       disparity_error_px=4.0))


@pytest.fixture(scope="module")
def fox(tmp_path_factory):
    path = tmp_path_factory.mktemp("fox") / "fox.mcap"
    assert convert(REALDATA / "fox", path) == 20
    return multiview_rays(path, roi=ROI, assumptions=FOX, options=OPTIONS)


def test_fox_reconstructs_with_the_given_poses(fox):
    report = fox.model.report
    assert report["path"] == "known_poses"
    assert report["views"] == 20 and report["views_registered"] == 20
    assert report["pose_check"]["median_px"] < 2.0  # the given poses explain the matches
    assert report["reprojection_error_px"]["mean"] < 2.5
    assert report["reprojection_error_px"]["max"] < 4.0 + 1e-9  # COLMAP's filter
    assert fox.points.usable.sum() > 50


def test_fox_points_lie_in_the_outer_bound_and_the_picture_is_written(fox, tmp_path):
    bounds = carve(fox)
    points = fox.points.points[fox.points.usable]
    inside = np.all((points >= ROI[:3]) & (points <= ROI[3:]), axis=1)
    assert inside.sum() > 10
    grid = bounds.outer.grid
    cells = np.floor((points[inside] - grid.origin) / grid.cell).astype(int)
    assert bounds.outer.mask[tuple(cells.T)].all()
    assert not bounds.inner.mask.any() or np.all(bounds.inner.mask <= bounds.outer.mask)
    assert 0.0 <= bounds.stats["unknown_fraction"]
    plot_bounds(bounds, tmp_path / "fox_bounds.png")
    assert (tmp_path / "fox_bounds.png").stat().st_size > 10_000


def test_fox_dense_depth_agrees_with_the_sparse_points(fox):
    """The photos are 360×640 portraits with wide, converging baselines (disparities of
    300–1000 px with aligned principal points: 0.05 % coverage); each rectified image now
    holds its view of the region. No truth here: every dense pixel a usable sparse point of
    its view projects into must agree with it (|Δr| ≤ both ε). Issue 15's target, 30 % of
    the fox's pixels in every view, is not met: of the fox's pixels (proxy: the convex hull
    of the usable sparse points more than 0.1 in front of the RANSAC plane of the wall
    behind it, :func:`_fox_pixels`) 1.6–83 % per view, median 9.5 % (blocks of 5 and
    min_texture 4: 0.3–19 %, median 2.7 %). Where the rest is lost (furthest stage any pair
    reached, 166,211 fox pixels of the 20 views, measured with 0.6.2, before pairs with
    near-identical partners counted as one): no disparity from SGBM 12,971, left-right
    check 20,019, rim_px 25,017, measured by one pair only 38,662, pairs disagree 2,703,
    grazing or a depth region's rim 11,334, kept 42,583."""
    dense = fox.dense
    assert dense is not None and dense.report["pixels_kept"] > 150_000  # measured: 239,927
    assert len(dense.bundles) >= 16
    assert dense.report["skipped"] == {}  # all 74 pairs matched
    model, points = fox.model, fox.points
    owner = np.repeat(np.arange(len(model.points)), np.diff(model.track_start))
    sources = [v.source for v in model.views]
    checked = 0
    for bundle in dense.bundles:
        v = sources.index(bundle.source)
        ids = np.unique(owner[model.track_view == v])
        ids = ids[points.usable[ids]]
        grid = virtual_pinhole(model.views[v].camera, OPTIONS.dense.grid_side)
        assert bundle.image_shape == (grid.height, grid.width)
        inv = np.linalg.inv(model.poses[v])
        local = points.points[ids] @ inv[:3, :3].T + inv[:3, 3]
        col = np.round(grid.k[0, 0] * local[:, 0] / local[:, 2] + grid.k[0, 2]).astype(int)
        row = np.round(grid.k[1, 1] * local[:, 1] / local[:, 2] + grid.k[1, 2]).astype(int)
        inside = (local[:, 2] > 0) & (col >= 0) & (col < grid.width) & (row >= 0) & (
            row < grid.height)
        pix = np.where(inside, row * grid.width + col, 0)
        r, e = bundle.ranges[pix], bundle.range_noise[pix]
        ok = inside & np.isfinite(r)
        gap = np.abs(r[ok] - np.linalg.norm(local[ok], axis=1))
        assert np.all(gap <= e[ok] + points.eps[ids][ok]), bundle.source
        checked += int(ok.sum())
    assert checked >= 20


def _fox_pixels(fox, grid_side: int) -> dict[str, np.ndarray]:
    """Per view (source): its grid pixels inside the projected convex hull of the usable sparse
    points more than 0.1 in front of the wall (RANSAC plane, 0.05 inliers, seeded)."""
    import cv2

    model, pts = fox.model, fox.points
    x = pts.points[pts.usable]
    x = x[np.all((x >= ROI[:3]) & (x <= ROI[3:]), axis=1)]
    rng = np.random.default_rng(0)
    best = (0, None)
    for _ in range(2000):
        a, b, c = x[rng.choice(len(x), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        count = int(np.sum(np.abs((x - a) @ n) < 0.05))
        if count > best[0]:
            best = (count, (n, a))
    n, a = best[1]
    if np.median((model.poses[:, :3, 3] - a) @ n) < 0:  # the cameras' side is in front
        n = -n
    front = x[(x - a) @ n > 0.1]
    out = {}
    for v, view in enumerate(model.views):
        grid = virtual_pinhole(view.camera, grid_side)
        inv = np.linalg.inv(model.poses[v])
        local = front @ inv[:3, :3].T + inv[:3, 3]
        uv = (local[:, :2] / local[:, 2:]) * np.diag(grid.k)[:2] + grid.k[:2, 2]
        mask = np.zeros((grid.height, grid.width), np.uint8)
        cv2.fillConvexPoly(mask, np.round(cv2.convexHull(uv.astype(np.float32))).astype(
            np.int32), 1)
        out[view.source] = mask.ravel() > 0
    return out


def test_fox_dense_depth_covers_a_tenth_of_the_fox_in_the_median_view(fox):
    """Issue 15 asks for 30 % in every view; measured with the fox test's settings: 1.6 %
    (view 12), median 9.5 %, up to 83 % (blocks of 5 and min_texture 4: median 2.7 %, up to
    19 %). View 12 had 0 % while 4 of its 6 pairs were skipped as 'region of interest outside
    a view of the pair' (corners of the grown region behind both rectified cameras); now 2.8 %."""
    fox_pixels = _fox_pixels(fox, OPTIONS.dense.grid_side)
    kept = {b.source: np.isfinite(b.ranges) for b in fox.dense.bundles}
    coverage = [kept[s][m].mean() if s in kept else 0.0 for s, m in fox_pixels.items()]
    assert len(coverage) == 20 and min(m.sum() for m in fox_pixels.values()) > 1000
    assert np.median(coverage) > 0.09 and max(coverage) > 0.6
    assert min(coverage) > 0.015  # every view: no pair skipped for its region
