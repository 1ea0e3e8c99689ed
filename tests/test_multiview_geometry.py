"""View selection, epipolar pose check, ray bundles and the contour filter, on exact geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scan2cage.errors import InvalidInput
from scan2cage.ingest.camera import CameraModel
from scan2cage.ingest.colourimage import CameraView
from scan2cage.ingest.records import RayBundle
from scan2cage.multiview.epipolar import pair_epipolar_errors
from scan2cage.multiview.rays import ray_bundles, virtual_pinhole
from scan2cage.multiview.selection import ViewSelection, select_views
from scan2cage.multiview.sfm import SparseModel
from scan2cage.multiview.uncertainty import PointBounds
from scan2cage.multiview.visibility import seen_through
from scan2cage.synthetic.viewpoints import OPTICAL_FROM_BODY, ring_poses

K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
PINHOLE = CameraModel(320, 240, K)
DISTORTED = CameraModel(320, 240, K, "plumb_bob", (0.08, -0.03, 0.001, -0.0005, 0.0))
BLANK = np.zeros((240, 320, 3), np.uint8)


def view(pose: np.ndarray, camera: CameraModel = PINHOLE, name: str = "v") -> CameraView:
    return CameraView(0, name, "cam", BLANK, camera, pose)


def ring(count: int, radius: float = 0.3, elevation_deg: float = 30.0) -> list[CameraView]:
    return [view(p @ OPTICAL_FROM_BODY, name=f"/c#{i}")
            for i, p in enumerate(ring_poses([0, 0, 0], radius, count, elevation_deg))]


# -- view selection ---------------------------------------------------------------------------

def test_a_robot_standing_still_gives_one_view():
    kept, report = select_views(ring(1) * 50)
    assert len(kept) == 1 and report["frames_redundant"] == 49


def test_angle_rule_on_a_ring():
    # 72 level views 5° apart; baseline rule off (1 m): every other view turns ≥ 10°
    kept, report = select_views(ring(72, elevation_deg=0.0),
                                ViewSelection(min_baseline_m=1.0, min_angle_deg=9.9))
    assert len(kept) == 36 and report["frames_redundant"] == 36
    axes = np.array([v.pose[:3, 2] for v in kept])
    turn = np.degrees(np.arccos(np.clip(axes @ axes.T, -1, 1)))
    assert turn[~np.eye(36, dtype=bool)].min() >= 9.9


def test_baseline_rule_and_view_cap():
    views = ring(72)  # neighbours 0.3·2·sin(2.5°)·cos(30°) ≈ 22.7 mm apart
    kept, _ = select_views(views, ViewSelection(min_baseline_m=0.04, min_angle_deg=90.0))
    centres = np.array([v.pose[:3, 3] for v in kept])
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    assert gaps[~np.eye(len(kept), dtype=bool)].min() >= 0.04 and len(kept) == 36
    capped, report = select_views(views, ViewSelection(0.0, 0.0, max_views=10))
    assert len(capped) == 10 and report["frames_over_max_views"] == 62
    assert capped[0].source == "/c#0" and capped[-1].source == "/c#71"


def test_selection_parameters_are_checked():
    with pytest.raises(InvalidInput, match="max_views"):
        ViewSelection(max_views=1)
    with pytest.raises(InvalidInput, match="min_baseline_m"):
        ViewSelection(min_baseline_m=-1.0)


# -- epipolar pose check -----------------------------------------------------------------------

def _matches(a: CameraView, b: CameraView, points: np.ndarray):
    def pixels(v):
        local = (points - v.pose[:3, 3]) @ v.pose[:3, :3]
        return local[:, :2] / local[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    return pixels(a), pixels(b)


def test_epipolar_errors_vanish_for_true_poses_and_grow_with_pose_error():
    views = ring(12)
    points = np.random.default_rng(0).uniform(-0.03, 0.03, (200, 3))
    pa, pb = _matches(views[0], views[1], points)
    assert np.abs(pair_epipolar_errors(views[0], views[1], pa, pb)).max() < 1e-6
    turned = views[1].pose.copy()
    angle = math.radians(0.5)  # about the baseline's normal: moves epipolar lines
    c, s = math.cos(angle), math.sin(angle)
    turned[:3, :3] = turned[:3, :3] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    wrong = view(turned)
    errors = pair_epipolar_errors(views[0], wrong, pa, pb)
    assert 0.3 * 300 * angle < np.median(errors) < 1.2 * 300 * angle
    same_place = view(views[0].pose)
    assert np.isnan(pair_epipolar_errors(views[0], same_place, pa, pa)).all()


# -- ray bundles -------------------------------------------------------------------------------

def _model(camera: CameraModel, n: int = 300, seed: int = 0):
    rng = np.random.default_rng(seed)
    pose = np.eye(4)
    pixels = rng.uniform([5, 5], [315, 235], (n, 2))
    depth = rng.uniform(0.3, 0.5, n)
    rays = camera.rays(pixels)
    points = rays * (depth / rays[:, 2])[:, None]
    model = SparseModel((view(pose, camera),), pose[None], points, np.arange(n + 1),
                        np.zeros(n, int), pixels, np.full(n, 2.0), "known_poses")
    eps = rng.uniform(0.001, 0.004, n)
    angle = np.full(n, 1.5 / 300)
    return model, PointBounds(points, eps, np.ones(n, bool), angle, {})


@pytest.mark.parametrize("camera", [PINHOLE, DISTORTED])
@pytest.mark.parametrize("max_side", [320, 100])
def test_bundles_put_each_point_on_a_grid_ray_within_the_lateral_bound(camera, max_side):
    model, bounds = _model(camera)
    (bundle,), lateral = ray_bundles(model, bounds, max_side)
    grid = virtual_pinhole(camera, max_side)
    assert bundle.image_shape == (grid.height, grid.width)
    assert len(bundle.ranges) == grid.width * grid.height
    np.testing.assert_allclose(np.linalg.norm(bundle.directions, axis=1), 1.0, atol=1e-12)
    ret = np.flatnonzero(np.isfinite(bundle.ranges))
    # which grid pixel each point falls in, through the virtual camera's K (points lie on
    # their keypoint rays here)
    q = model.points
    col = np.round(grid.k[0, 0] * q[:, 0] / q[:, 2] + grid.k[0, 2]).astype(int)
    row = np.round(grid.k[1, 1] * q[:, 1] / q[:, 2] + grid.k[1, 2]).astype(int)
    pixel = row * grid.width + col
    assert set(ret) == set(pixel)
    for p in ret:  # the nearest point of the pixel, at its distance along the pixel's ray
        mine = np.flatnonzero(pixel == p)
        along = q[mine] @ bundle.directions[p]
        assert bundle.ranges[p] == pytest.approx(along.min(), abs=1e-12)
        assert bundle.range_noise[p] == bounds.eps[mine[along.argmin()]]
        angle = np.arccos(np.clip(q[mine] @ bundle.directions[p]
                                  / np.linalg.norm(q[mine], axis=1), -1, 1))
        assert angle[along.argmin()] <= lateral - 1.5 / 300 + 1e-12
    # lateral = k·σ·θ + the snap to the grid: at most half a grid pixel's diagonal
    half_diagonal = 0.5 * math.sqrt(2) / grid.k[0, 0]
    assert 1.5 / 300 < lateral <= 1.5 / 300 + half_diagonal * 1.001
    if max_side == 100:  # coarse grid: several points per pixel, the nearest one kept
        assert len(ret) < len(model.points)
    assert bundle.triangles.max() < len(bundle.ranges)
    assert np.isfinite(bundle.ranges[bundle.triangles]).all()


def test_unusable_points_make_no_rays():
    model, bounds = _model(PINHOLE, 50)
    eps = bounds.eps.copy()
    eps[:] = np.inf
    bundles, lateral = ray_bundles(model, PointBounds(bounds.points, eps, bounds.used,
                                                      bounds.angle, {}))
    assert bundles == [] and lateral == 0.0


# -- contour filter ----------------------------------------------------------------------------

def test_points_crossed_by_a_free_ray_are_dropped():
    ray = RayBundle(0, "c", np.zeros(3), np.array([[0.0, 0, 1], [1.0, 0, 0]]),
                    np.array([2.0, 0.5]), np.zeros((0, 3), int), 2.0,
                    range_noise=np.array([0.01, 0.01]))
    points = np.array([[0.002, 0, 1.0],  # 2 mm beside the first ray, far before its end: crossed
                       [0.0, 0.004, 1.0],  # 4 mm beside, more than 0.25·ε: kept
                       [0.0, 0, 1.985],  # within ε + ε of the ray's end: kept
                       [0.6, 0, 0.0]])  # beyond the second ray's end: kept
    assert seen_through([ray], points, np.full(4, 0.01), 0.25).tolist() == [
        True, False, False, False]
    assert not seen_through([ray], points, np.full(4, np.inf), 0.25).any()
