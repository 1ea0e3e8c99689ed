"""The per-point error bound ε against known truth: random scenes with adversarial errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scan2cage.errors import InvalidInput
from scan2cage.ingest.camera import CameraModel, distort
from scan2cage.ingest.colourimage import CameraView
from scan2cage.multiview.sfm import SparseModel
from scan2cage.multiview.uncertainty import PointErrorModel, bound_points, pair_bounds
from scan2cage.synthetic.viewpoints import OPTICAL_FROM_BODY, PoseNoise, look_at, perturb_pose

K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
CAMERA = CameraModel(320, 240, K, "plumb_bob", (0.05, -0.02, 0.001, 0.0005, 0.0))
ERRORS = PointErrorModel(pixel_sigma=0.5, sigma_multiple=3.0)


def project(camera: CameraModel, pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pixels of world points through the forward distortion model."""
    local = (points - pose[:3, 3]) @ pose[:3, :3]
    distorted = distort(local[:, :2] / local[:, 2:], np.asarray(camera.d))
    return distorted * [K[0, 0], K[1, 1]] + K[:2, 2]


def scene(rng: np.random.Generator, n_points: int, n_cams: int, noise: PoseNoise,
          pixel_bound: float, spread_deg: float = 70.0):
    """Cameras on an arc around the origin, true surface points near it, keypoints off by up
    to ``pixel_bound`` px (half of them exactly at the bound), TF poses off within ``noise``."""
    true_poses, logged = [], []
    for k in range(n_cams):
        az = math.radians(-spread_deg / 2 + spread_deg * k / max(n_cams - 1, 1))
        eye = 0.4 * np.array([math.cos(az), math.sin(az), 0.5])
        pose = look_at(eye, rng.uniform(-0.01, 0.01, 3)) @ OPTICAL_FROM_BODY
        true_poses.append(pose)
        logged.append(perturb_pose(pose, noise, rng))
    surface = rng.uniform(-0.03, 0.03, (n_points, 3))
    pixels, views = [], []
    for k, pose in enumerate(true_poses):
        pix = project(CAMERA, pose, surface)
        angle = rng.uniform(0, 2 * math.pi, n_points)
        radius = np.where(rng.random(n_points) < 0.5, 1.0, rng.random(n_points)) * pixel_bound
        pixels.append(pix + 0.999 * radius[:, None] * np.c_[np.cos(angle), np.sin(angle)])
        views.append(np.full(n_points, k))
    track_pixel = np.stack(pixels, axis=1).reshape(-1, 2)  # point-major
    track_view = np.stack(views, axis=1).reshape(-1)
    cam_views = tuple(CameraView(0, f"/c#{k}", "c", np.zeros((1, 1, 3), np.uint8), CAMERA, p)
                      for k, p in enumerate(logged))
    start = np.arange(n_points + 1) * n_cams
    guess = surface + rng.normal(0, 0.002, surface.shape)  # any estimate: ε is for any X̂
    model = SparseModel(cam_views, np.array(logged), guess, start, track_view, track_pixel,
                        np.full(len(track_view), 2.0), "known_poses")
    return model, surface


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("noise", [PoseNoise(), PoseNoise(0.002, math.radians(0.2))])
def test_bound_holds_for_adversarial_keypoint_and_pose_errors(seed, noise):
    rng = np.random.default_rng(seed)
    model, surface = scene(rng, 200, 3 + seed % 3, noise, ERRORS.pixel_bounds(np.array([2.0]))[0])
    bounds = bound_points(model, ERRORS, noise.translation_m, noise.rotation_rad)
    ok = bounds.usable
    assert ok.mean() > 0.9  # the model holds, so the consistency test keeps nearly everything
    # the keypoint rays really are that far off: the camera model inverts the projection
    view0 = model.track_view == 0
    true_rays = (surface - model.views[0].pose[:3, 3]) @ model.views[0].pose[:3, :3]
    true_rays /= np.linalg.norm(true_rays, axis=1, keepdims=True)
    if noise.translation_m == 0:
        off = np.arccos(np.clip(np.sum(CAMERA.rays(model.track_pixel[view0]) * true_rays, 1),
                                -1, 1))
        assert 0.8 * 1.5 / 300 < off.max() < 1.5 / 300 * 1.01
    error = np.linalg.norm(bounds.points[ok] - surface[ok], axis=1)
    assert np.all(error <= bounds.eps[ok])
    assert np.median(error / bounds.eps[ok]) > 0.02  # and ε is not absurdly loose


def test_bound_fails_when_the_declared_error_is_too_small():
    # the same scenes with pose errors the bound was not told about: violations appear, so
    # the test above is not passing by accident
    rng = np.random.default_rng(11)
    noise = PoseNoise(0.004, math.radians(0.5))
    model, surface = scene(rng, 300, 3, noise, 1.5)
    bounds = bound_points(model, ERRORS, 0.0, 0.0)
    ok = bounds.usable
    error = np.linalg.norm(bounds.points[ok] - surface[ok], axis=1)
    assert bounds.rejected["rays inconsistent with the error model"] > 0 or \
        np.any(error > bounds.eps[ok])


def test_depth_and_baseline_scaling():
    """Two symmetric rays: ε ∝ depth² / baseline while errors are small (triangulation
    geometry); larger errors only add the 1 / (1 − G(b)) growth."""
    def eps(depth, half_baseline):
        u1 = np.array([[half_baseline, 0, depth]]) / math.hypot(half_baseline, depth)
        u2 = np.array([[-half_baseline, 0, depth]]) / math.hypot(half_baseline, depth)
        d = np.array([math.hypot(half_baseline, depth)])
        a = np.array([1.5 / 5000])  # k·σ = 1.5 px at a focal length of 5000 px
        return pair_bounds(np.zeros(1), np.zeros(1), d, d, u1, u2, a, a, 0.0, 0.0)[0]

    assert eps(2.0, 0.05) / eps(1.0, 0.05) == pytest.approx(4.0, rel=0.02)
    assert eps(1.0, 0.05) / eps(1.0, 0.1) == pytest.approx(2.0, rel=0.02)
    # worst case: both keypoints k·σ off in opposite directions = 2 d² kσ / (f b)
    assert eps(1.0, 0.05) == pytest.approx(2 * 1.5 / (5000 * 0.1), rel=0.03)
    assert eps(3.0, 0.05) / eps(1.0, 0.05) > 9.0


def test_filters_reject_what_the_model_cannot_explain():
    rng = np.random.default_rng(3)
    model, _ = scene(rng, 40, 4, PoseNoise(), 0.5)
    pixel = model.track_pixel.copy()
    pixel[0] += [25.0, 0.0]  # point 0: one keypoint 25 px off → rays do not meet
    view = model.track_view.copy()
    view[5] = view[4]  # point 1: two keypoints in one view
    scale = model.track_scale.copy()
    scale[8:11] = 20.0  # point 2: three of four keypoints too large → track too short
    bad = SparseModel(model.views, model.poses, model.points, model.track_start, view, pixel,
                      scale, "known_poses")
    bounds = bound_points(bad, ERRORS, 0.0, 0.0)
    assert not bounds.usable[:3].any() and bounds.usable[3:].mean() > 0.9
    assert bounds.rejected["rays inconsistent with the error model"] >= 1
    assert bounds.rejected["two keypoints in one view"] == 1
    assert bounds.rejected["short track"] == 1
    assert not bounds.used[8:12].any()


def test_parameters_are_validated():
    with pytest.raises(InvalidInput, match="pixel_sigma"):
        PointErrorModel(pixel_sigma=0.0)
    with pytest.raises(InvalidInput, match="min_track_length"):
        PointErrorModel(min_track_length=1)
    assert PointErrorModel().to_dict()["max_point_error_m"] is None
