"""Simulated sensors against independent geometry, noise statistics, poses and renders."""

from __future__ import annotations

import math

import numpy as np
import pycolmap
import pytest
import trimesh
from scipy.ndimage import binary_dilation
from scipy.spatial.transform import Rotation
from scipy.stats import norm
from shapely.geometry import LineString, Point
from synthetic_helpers import object3d

from scan2cage.errors import InvalidInput
from scan2cage.synthetic import objects2d, objects3d
from scan2cage.synthetic.render import Texture, encode_image, render_textured, value_noise
from scan2cage.synthetic.sensors import (
    RAYCAST_TOLERANCE_M,
    PinholeCamera,
    PlanarLidar,
    RangeNoise,
    RayScene,
    SphericalLidar,
    apply_range_noise,
    cast_depth_camera,
    cast_planar_lidar,
    cast_spherical_lidar,
    prism,
)
from scan2cage.synthetic.viewpoints import (
    OPTICAL_FROM_BODY,
    PoseNoise,
    look_at,
    perturb_pose,
    random_poses,
    ring_poses,
)

EXACT = RangeNoise(0.0, 0.0, 0.0)


def shapely_range(polygon, origin, direction, reach: float) -> float:
    """Exact distance along a ray to the polygon boundary (inf if none within reach)."""
    ray = LineString([origin, origin + reach * direction])
    hit = ray.intersection(polygon.boundary)
    if hit.is_empty:
        return math.inf
    return Point(origin).distance(hit)  # nearest point of the intersection


def test_planar_lidar_ranges_match_shapely_exactly():
    polygon = objects2d.gear().placed(0.2, -0.1, 0.3)
    scene = RayScene([prism(polygon)])
    lidar = PlanarLidar(angle_increment=math.radians(0.5))
    poses = random_poses([0.2, -0.1, 0.2], 4, np.random.default_rng(5), (0.3, 0.8),
                         aim_jitter_m=0.05)
    hits, worst = 0, 0.0
    for pose in poses:
        true, noisy = cast_planar_lidar(scene, pose, lidar, EXACT, np.random.default_rng(0))
        origin = pose[:2, 3]
        for angle, r in zip(lidar.angles(), true, strict=True):
            world = pose[:3, :3] @ [math.cos(angle), math.sin(angle), 0.0]
            exact = shapely_range(polygon, origin, world[:2], 10.0)
            assert np.isinf(r) == np.isinf(exact)
            if np.isfinite(exact):
                hits += 1
                worst = max(worst, abs(r - exact))
        np.testing.assert_array_equal(np.isfinite(noisy), np.isfinite(true))
    assert hits > 100
    assert worst < RAYCAST_TOLERANCE_M / 10  # float32 casting error, well inside the bound


def test_depth_camera_ranges_match_trimesh_ray_queries():
    mesh = objects3d.l_bracket(edge_length=0.004).placed(-0.05, 0.0, 0.75, 0.4)  # small mesh:
    # trimesh's rtree ray queries are slow on big ones
    camera = PinholeCamera(width=40, height=30, fx=60.0, fy=60.0, cx=19.5, cy=14.5)
    pose = look_at([0.35, 0.1, 0.95], [0.0, 0.0, 0.8]) @ OPTICAL_FROM_BODY
    true, _ = cast_depth_camera(RayScene([mesh]), pose, camera, EXACT, np.random.default_rng(0))
    dirs = camera.directions().reshape(-1, 3) @ pose[:3, :3].T
    origins = np.tile(pose[:3, 3], (len(dirs), 1))
    locations, ray_ids, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    expected = np.full(len(dirs), np.inf)
    expected[ray_ids] = np.linalg.norm(locations - origins[ray_ids], axis=1)
    true = true.ravel()
    both = np.isfinite(true) & np.isfinite(expected)
    assert both.sum() > 100
    assert np.abs(true[both] - expected[both]).max() < RAYCAST_TOLERANCE_M
    assert (np.isfinite(true) != np.isfinite(expected)).sum() <= 2  # at most grazing rays


def test_spherical_lidar_grid_is_unit_and_ordered():
    lidar = SphericalLidar(azimuth_count=5, elevation_count=3)
    d = lidar.directions()
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    assert d[0, 0, 2] > 0 > d[-1, 0, 2]  # row 0 looks up
    assert d[1, 0, 1] > 0 > d[1, -1, 1]  # column 0 looks left (+y)
    box = trimesh.creation.box((0.2, 2.0, 2.0))
    box.apply_translation([1.0, 0.0, 0.0])
    true, _ = cast_spherical_lidar(RayScene([box]), np.eye(4), lidar, EXACT,
                                   np.random.default_rng(0))
    np.testing.assert_allclose(true * d[..., 0], 0.9, atol=1e-6)  # the plane x = 0.9


def clipped_normal_std(sigma: float, bound: float) -> float:
    c = bound / sigma
    second = (2 * norm.cdf(c) - 1) - 2 * c * norm.pdf(c) + 2 * c * c * norm.sf(c)
    return sigma * math.sqrt(second)


def test_range_noise_is_clipped_with_the_std_of_a_clipped_normal():
    n = 200_000
    true = np.full(n, 1.0)
    noise = RangeNoise(sigma_m=0.001, bound_m=0.0015)
    err = apply_range_noise(true, noise, np.random.default_rng(3), 0.1, 4.0) - true
    assert np.abs(err).max() <= 0.0015 + 1e-15
    assert err.std() == pytest.approx(clipped_normal_std(0.001, 0.0015), rel=0.01)
    assert abs(err.mean()) < 4 * 0.001 / math.sqrt(n)
    at_clip = np.mean(np.abs(err) >= 0.0015 - 1e-15)
    p = 2 * norm.sf(1.5)
    assert abs(at_clip - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_dropouts_and_no_return_codes():
    n = 100_000
    r = apply_range_noise(np.full(n, 2.0), RangeNoise(0.0, 0.0, 0.1), np.random.default_rng(4),
                          0.1, 4.0)
    dropped = np.isnan(r).mean()
    assert abs(dropped - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    np.testing.assert_array_equal(r[~np.isnan(r)], 2.0)
    codes = apply_range_noise(np.array([np.inf, 5.0, 0.05, 3.999]), EXACT,
                              np.random.default_rng(0), 0.1, 4.0)
    assert codes.tolist() == [np.inf, np.inf, -np.inf, 3.999]


def test_noise_is_reproducible_from_the_seed():
    true = np.linspace(0.5, 3.0, 1000)
    noise = RangeNoise(0.002, 0.004, 0.05)
    a = apply_range_noise(true, noise, np.random.default_rng(11), 0.1, 4.0)
    b = apply_range_noise(true, noise, np.random.default_rng(11), 0.1, 4.0)
    c = apply_range_noise(true, noise, np.random.default_rng(12), 0.1, 4.0)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c, equal_nan=True)


@pytest.mark.parametrize("planar", [False, True])
def test_pose_noise_stays_within_its_bounds(planar):
    noise = PoseNoise(0.004, math.radians(1.0), planar)
    rng = np.random.default_rng(8)
    base = look_at([0.5, 0.2, 0.3 * (not planar)], [0.0, 0.0, 0.0])
    shifts, angles = [], []
    for _ in range(2000):
        delta = np.linalg.inv(base) @ perturb_pose(base, noise, rng)
        shifts.append(np.linalg.norm(delta[:3, 3]))
        rotvec = Rotation.from_matrix(delta[:3, :3]).as_rotvec()
        angles.append(np.linalg.norm(rotvec))
        if planar:
            assert abs(delta[2, 3]) < 1e-15 and np.allclose(rotvec[:2], 0.0, atol=1e-15)
    assert 0.9 * noise.translation_m < max(shifts) <= noise.translation_m + 1e-15
    assert 0.9 * noise.rotation_rad < max(angles) <= noise.rotation_rad + 1e-12


def test_viewpoints_look_at_the_centre():
    centre = np.array([0.3, -0.2, 0.8])
    for pose in ring_poses(centre, 0.5, 7, elevation_deg=30.0):
        to_centre = centre - pose[:3, 3]
        assert np.linalg.norm(to_centre) == pytest.approx(0.5)
        assert pose[:3, 0] @ to_centre / 0.5 == pytest.approx(1.0)
        assert pose[:3, 3][2] == pytest.approx(0.8 + 0.25)
    poses = random_poses(centre, 20, np.random.default_rng(2), (0.4, 0.6))
    for pose in poses:
        assert 0.4 <= np.linalg.norm(pose[:3, 3] - centre) <= 0.6
        np.testing.assert_allclose(pose[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)  # planar
    np.testing.assert_allclose(OPTICAL_FROM_BODY[:3, 2], [1.0, 0.0, 0.0])  # optical z = forward


def test_sensor_records_reject_bad_geometry():
    with pytest.raises(InvalidInput):
        PlanarLidar(range_min=2.0, range_max=1.0)
    with pytest.raises(InvalidInput):
        PinholeCamera(width=1)
    with pytest.raises(InvalidInput):
        RangeNoise(dropout_rate=1.0)
    with pytest.raises(InvalidInput):
        PoseNoise(translation_m=-1.0)


def test_render_is_textured_with_sift_features_and_deterministic():
    mesh = object3d("mug").placed(0.0, 0.0, 0.75, 0.4)
    camera = PinholeCamera(width=240, height=200, fx=500.0, fy=500.0, cx=119.5, cy=99.5)
    pose = look_at([0.3, 0.1, 0.95], [0.0, 0.0, 0.8]) @ OPTICAL_FROM_BODY
    scene = RayScene([mesh])
    image = render_textured(scene, pose, camera, [Texture(0.004, 3)])
    true, _ = cast_depth_camera(scene, pose, camera, EXACT, np.random.default_rng(0))
    hit = np.isfinite(true)
    assert 0.05 < hit.mean() < 0.9
    far = ~binary_dilation(hit)  # supersampling blends the one-pixel rim
    assert (image[far] == 128).all()  # plain background
    grey = image.astype(float).mean(axis=2)
    assert np.abs(np.diff(grey, axis=1))[hit[:, 1:] & hit[:, :-1]].mean() > 8  # high frequency
    options = pycolmap.FeatureExtractionOptions()
    options.num_threads = 1
    extractor = pycolmap.FeatureExtractor.create(options, pycolmap.Device.cpu)
    keypoints, _ = extractor.extract_from_uint8_array(np.ascontiguousarray(grey.astype(np.uint8)))
    assert len(keypoints) > 100
    again = render_textured(scene, pose, camera, [Texture(0.004, 3)])
    assert encode_image(image, "jpeg") == encode_image(again, "jpeg")
    other = render_textured(scene, pose, camera, [Texture(0.004, 4)])
    assert not np.array_equal(image, other)


def test_value_noise_is_continuous_and_in_range():
    points = np.column_stack([np.linspace(0.0, 0.1, 2001), np.zeros(2001), np.zeros(2001)])
    colours = value_noise(points, 0.004, 1)
    assert colours.min() >= 0.0 and colours.max() <= 1.0
    assert np.abs(np.diff(colours, axis=0)).max() < 0.05  # no jumps at lattice planes
    assert colours.std(axis=0).min() > 0.05  # and it varies
