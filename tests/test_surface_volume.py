"""3D surface barriers: every point of every element is within its tolerance of the true object.

Ground truth: capsule scenes (tests/bounds_oracle.py), whose distance function is exact:
dist(x, P) = max(min_k(|x − axis_k| − r_k), 0). The scenes here satisfy the
``surface_continuity`` assumption (separate convex capsules of radius ≥ ρ, nothing
within the neighbour gap behind a silhouette), and the noise is clipped to ±ε — random,
and adversarial patterns at exactly ±ε (all near, all far, a checkerboard that tilts every
triangle as far as it goes).
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace as NS

import numpy as np
import pytest
from bounds_oracle import camera_bundle, capsules_3d, cast, spherical_bundle
from bounds_oracle import distance as capsule_distance
from bounds_oracle import with_noise as oracle_noise

from scan2cage.errors import InvalidInput
from scan2cage.ingest.neighbours import grid_triangles
from scan2cage.ingest.pointcloud2 import read_pointcloud2
from scan2cage.ingest.records import RayBundle
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.surface_volume import enclosing_radius, volume_surface
from scan2cage.perception.volume import VolumeCarver

EPS = 0.0005
A = SensorAssumptions(range_noise=EPS, min_thickness=0.02, min_feature_radius=0.01,
                      voxel_size=0.004)
# a ball and a lying capsule, apart: convex, radii ≥ ρ, no concave crease
SCENE = capsules_3d([(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03),
                     (-0.12, 0.05, 0.02, -0.04, 0.1, 0.02, 0.02)])


def triangle_samples(tri: np.ndarray, rng: np.random.Generator, per: int = 12) -> np.ndarray:
    """Corners, edge midpoints, centroid and random points of each triangle, (k, m, 3)."""
    fixed = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0, 0.5, 0.5],
                      [0.5, 0, 0.5], [1 / 3, 1 / 3, 1 / 3]])
    lam = rng.dirichlet(np.ones(3), size=(len(tri), per))
    lam = np.concatenate([np.broadcast_to(fixed, (len(tri), 7, 3)), lam], axis=1)
    return np.einsum("kmi,kij->kmj", lam, tri)


def with_noise(b: RayBundle, pattern: str, rng: np.random.Generator | None) -> RayBundle:
    return oracle_noise(b, EPS, pattern, rng)


def camera(origin, width=80, height=60, fov=40.0) -> RayBundle:
    return camera_bundle(np.asarray(origin, float), (-0.03, 0.03, 0.0), SCENE, width=width,
                         height=height, fov_deg=fov, eps=0.0)


def lidar(origin) -> RayBundle:
    """A sparse spherical lidar (1° × 2°) with its grid triangles."""
    b = spherical_bundle(np.asarray(origin, float), SCENE, n_az=360, n_el=31,
                         el_deg=(-30.0, 30.0), eps=0.0)
    return dataclasses.replace(b, triangles=grid_triangles(31, 360))


def check_elements(el, caps) -> tuple[int, float]:
    """Assert every sampled element point is within its tolerance of the truth; return the
    number of triangles and the largest distance/tolerance ratio."""
    rng = np.random.default_rng(0)
    pts = triangle_samples(el.vertices, rng)
    dist = capsule_distance(pts.reshape(-1, 3), caps).reshape(pts.shape[:2]).max(axis=1)
    worst = int(np.argmax(dist - el.tolerance)) if len(el) else 0
    assert np.all(dist <= el.tolerance), (
        f"element {worst} ({el.vertices[worst].tolist()}) is {dist[worst]:.3g} m from the "
        f"object, tolerance {el.tolerance[worst]:.3g} m")
    triangles = int((np.ptp(el.vertices, axis=1).max(axis=1) > 0).sum())
    return triangles, float(np.max(dist / el.tolerance, initial=0.0))


@pytest.mark.parametrize("pattern", ["uniform", "near", "far", "checkerboard",
                                     "random extremes"])
def test_every_element_point_is_within_its_tolerance(pattern):
    rng = np.random.default_rng(1)
    triangles = 0
    for seed, origin in enumerate([(0.35, -0.2, 0.1), (-0.1, -0.4, 0.25), (0.3, 0.3, -0.15)]):
        rng = np.random.default_rng(seed)
        for frame in (camera(origin), lidar(origin)):
            el = volume_surface(with_noise(frame, pattern, rng), A)
            n, _ = check_elements(el, SCENE)
            triangles += n
    assert triangles > 500  # the check is not vacuous: triangles were kept and tested


def test_tolerance_is_tight_enough_to_matter():
    # the bound is not loose: under adversarial noise some point of a kept triangle lies
    # more than 0.4 of its tolerance from the object (measured: 0.55). (On a convex object
    # a triangle's points lie inside it up to the noise, so the sagitta term, needed for
    # concave patches, is never used up here.)
    frame = camera((0.3, -0.25, 0.05))
    el = volume_surface(with_noise(frame, "checkerboard", None), A)
    tri = np.ptp(el.vertices, axis=1).max(axis=1) > 0
    triangles, ratio = check_elements(type(el)(el.vertices[tri], el.tolerance[tri]), SCENE)
    assert triangles > 300 and ratio > 0.4


def test_concave_wall_uses_the_sagitta():
    # inside a hollow sphere of radius ρ (P = everything outside it, a union of ρ-balls): the
    # wall curves towards the camera, so triangle points stand off P by up to the sagitta.
    # Exact truth: dist(x, P) = ρ − |x − c|.
    rho, centre = 0.05, np.array([0.01, -0.02, 0.03])
    a = dataclasses.replace(A, range_noise=1e-5, min_feature_radius=rho)
    origin = centre + np.array([0.0, 0.0, -0.02])
    h_px, w_px = 24, 32
    jj, ii = np.meshgrid(np.arange(w_px), np.arange(h_px))
    d = np.stack([(jj + 0.5 - w_px / 2) * 0.06, (ii + 0.5 - h_px / 2) * 0.06,
                  np.ones((h_px, w_px))], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    oc = origin - centre
    bq = d @ oc
    true = -bq + np.sqrt(bq * bq - (oc @ oc - rho * rho))
    rng = np.random.default_rng(2)
    frame = RayBundle(0, "inside#0", origin, d, true + rng.choice([-1e-5, 1e-5], len(true)),
                      grid_triangles(h_px, w_px), 1.0, image_shape=(h_px, w_px))
    el = volume_surface(frame, a)
    tri = np.ptp(el.vertices, axis=1).max(axis=1) > 0
    assert tri.sum() > 1000
    pts = triangle_samples(el.vertices[tri], rng)
    dist = np.maximum(rho - np.linalg.norm(pts - centre, axis=2), 0).max(axis=1)
    assert np.all(dist <= el.tolerance[tri])
    # the sagitta is what holds it: triangles stand off by up to 0.99 of their tolerance,
    # far more than the noise
    assert np.max(dist / el.tolerance[tri]) > 0.9 and dist.max() > 5 * a.range_noise


def test_pose_error_is_covered_when_declared():
    rng = np.random.default_rng(3)
    frame = with_noise(lidar((0.3, -0.25, 0.05)), "random extremes", rng)
    moved = dataclasses.replace(frame, origin=frame.origin + np.array([0.0, 0.004, 0.0]))
    declared = dataclasses.replace(A, pose_error_translation=0.004)
    check_elements(volume_surface(moved, declared), SCENE)
    # undeclared, the same frame breaks the claim: the margin is what makes it hold
    with pytest.raises(AssertionError, match="from the object"):
        check_elements(volume_surface(moved, A), SCENE)


def test_kept_triangles_follow_the_rules():
    rng = np.random.default_rng(4)
    frame = with_noise(lidar((0.3, -0.25, 0.05)), "uniform", rng)
    el = volume_surface(frame, A)
    tri = el.vertices[np.ptp(el.vertices, axis=1).max(axis=1) > 0]
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
    assert edges.max() <= A.neighbour_gap
    rad = enclosing_radius(tri)
    assert np.all(rad + EPS < A.min_feature_radius)
    # covered triangles were dropped: each kept one is wider than its sagitta
    h = A.min_feature_radius - np.sqrt(A.min_feature_radius ** 2 - (rad + EPS) ** 2)
    assert np.all(rad > h)
    assert el.skipped["an edge longer than the neighbour gap"] > 0  # silhouettes
    # every return is a point element with w = ε
    points = el.vertices[np.ptp(el.vertices, axis=1).max(axis=1) == 0]
    assert len(points) == int(np.isfinite(frame.ranges).sum())
    assert np.allclose(el.tolerance[:len(points)], EPS, atol=1e-8)


def test_enclosing_radius_against_brute_force():
    rng = np.random.default_rng(5)
    tri = rng.normal(size=(300, 3, 3)) * rng.uniform(0.01, 1, (300, 1, 1))
    rad = enclosing_radius(tri)
    # brute force: the smallest max-distance over a fine grid of centres in the plane
    for k in range(0, 300, 30):
        a, b, c = tri[k]
        u = b - a
        v = c - a
        s, t = np.meshgrid(np.linspace(-1, 2, 301), np.linspace(-1, 2, 301))
        centres = a + s.ravel()[:, None] * u + t.ravel()[:, None] * v
        best = np.min(np.max(np.linalg.norm(centres[:, None] - tri[k][None], axis=2), axis=1))
        assert rad[k] <= best * (1 + 1e-9)
        assert rad[k] >= best - 0.02 * np.linalg.norm(np.c_[u, v], axis=0).max()
    # every corner is within that radius of some centre: at least half the longest edge
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    assert np.all(rad >= longest / 2 * (1 - 1e-12)) and np.all(rad <= longest / math.sqrt(3))


def test_without_the_assumption_only_points():
    frame = lidar((0.3, -0.25, 0.05))
    el = volume_surface(frame, dataclasses.replace(A, surface_continuity=False))
    assert len(el) == int(np.isfinite(frame.ranges).sum())
    assert np.all(np.ptp(el.vertices, axis=1) == 0)
    assert not el.skipped


def test_unorganised_cloud_gives_points_and_says_why():
    frame = lidar((0.3, -0.25, 0.05))
    ret = np.isfinite(frame.ranges)
    # as an unorganised cloud: the returns only, triangulated over their directions
    from scan2cage.ingest.neighbours import direction_triangles

    cloud = RayBundle(0, "cloud", frame.origin, frame.directions[ret], frame.ranges[ret],
                      direction_triangles(frame.directions[ret]), frame.max_range)
    el = volume_surface(cloud, A)
    assert len(el) == int(ret.sum()) and np.all(np.ptp(el.vertices, axis=1) == 0)
    reason = "frame without an image grid (unorganised cloud): no neighbour rule"
    assert el.skipped[reason] == len(cloud.triangles) > 0


def test_triangles_across_pixels_that_are_not_neighbours_are_refused():
    frame = camera((0.35, -0.2, 0.1), width=40, height=30)
    w = 40
    idx = np.arange(w * 30).reshape(30, w)
    wide = np.stack([idx[:-2, :-2].ravel(), idx[:-2, 2:].ravel(), idx[2:, :-2].ravel()], 1)
    el = volume_surface(dataclasses.replace(frame, triangles=wide), A)
    assert np.all(np.ptp(el.vertices, axis=1) == 0)  # points only
    assert el.skipped["corners not in one 2×2 pixel block"] > 0


def test_organised_cloud_keeps_its_grid():
    # an organised PointCloud2 (4 × 5) with two invalid points: the reader drops them and
    # says where the others sit, so grid triangles survive
    h, w = 4, 5
    origin = np.array([0.3, -0.25, 0.05])
    look = -origin / np.linalg.norm(origin)
    right = np.cross(look, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, look)
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    d = look + 0.01 * (jj - w / 2)[..., None] * right + 0.01 * (ii - h / 2)[..., None] * up
    d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)
    rng_true = cast(origin, d, SCENE)
    xyz = (d * rng_true[:, None]) @ np.c_[right, up, look]  # sensor frame = (right, up, look)
    xyz[[6, 13]] = np.nan
    pose = np.eye(4)
    pose[:3, :3] = np.c_[right, up, look]
    pose[:3, 3] = origin
    fields = [NS(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    msg = NS(header=NS(stamp=NS(sec=0, nanosec=0), frame_id="lidar"), height=h, width=w,
             fields=fields, is_bigendian=False, point_step=12, row_step=12 * w,
             data=xyz.astype("<f4").tobytes())
    b = read_pointcloud2(msg, pose, "/cloud#0", max_range=5.0)
    assert len(b.ranges) == h * w - 2 and b.pixels.shape == (h * w - 2, 2)
    valid = np.ones(h * w, bool)
    valid[[6, 13]] = False
    assert np.array_equal(b.pixels, np.argwhere(valid.reshape(h, w)))
    el = volume_surface(b, dataclasses.replace(A, range_noise=1e-6))
    n_tri = int((np.ptp(el.vertices, axis=1).max(axis=1) > 0).sum())
    # independent count: grid triangles with 3 valid corners, none refused as non-neighbours
    expected = len(grid_triangles(h, w, valid.reshape(h, w)))
    assert el.skipped.get("corners not in one 2×2 pixel block", 0) == 0
    assert n_tri + sum(el.skipped.values()) == expected and n_tri > 0
    check_elements(el, SCENE)


def test_bad_frames_are_refused():
    frame = camera((0.35, -0.2, 0.1), width=8, height=6)
    with pytest.raises(InvalidInput, match="cam#0: triangles must index the 48 rays"):
        volume_surface(dataclasses.replace(frame, triangles=np.array([[0, 1, 48]])), A)
    with pytest.raises(InvalidInput, match=r"cam#0: 48 rays need \(48, 2\) pixels"):
        volume_surface(dataclasses.replace(frame, pixels=np.zeros((47, 2), int)), A)


def test_carver_collects_elements_near_the_roi():
    rng = np.random.default_rng(6)
    roi = (-0.06, -0.06, -0.04, 0.06, 0.06, 0.04)  # around the ball only
    frames = [with_noise(camera(o), "uniform", rng)
              for o in [(0.35, -0.2, 0.1), (-0.3, -0.25, 0.05)]]
    reach = 0.01
    carver = VolumeCarver(roi, A, surface_reach=reach, z_cut=-0.01)
    for f in frames:
        carver.add(f)
    b = carver.bounds()
    el = b.surface
    assert len(el) > 1000 and b.stats["surface"]["elements"] == len(el)
    lo, hi = np.asarray(roi[:3]) - reach, np.asarray(roi[3:]) + reach
    assert np.all(np.all((el.vertices.max(axis=1) >= lo) & (el.vertices.min(axis=1) <= hi),
                         axis=1))
    assert np.all(el.vertices[:, :, 2].max(axis=1) >= -0.01 + el.tolerance)
    # the same as the frames' own elements, filtered
    direct = [volume_surface(f, A, roi, reach, z_cut=-0.01) for f in frames]
    assert len(el) == sum(len(d) for d in direct)
    assert b.stats["surface"]["bytes"] == el.vertices.nbytes + el.tolerance.nbytes
    check_elements(el, SCENE)
    # without a reach nothing is kept
    plain = VolumeCarver(roi, A)
    plain.add(frames[0])
    assert plain.bounds().surface is None
    with pytest.raises(InvalidInput, match="surface_reach"):
        VolumeCarver(roi, A, surface_reach=-1.0)


def test_rays_without_a_return_within_range_are_not_points():
    """+inf (REP 117/118: nothing within range) is no return, even in a frame whose reach is
    unbounded (a depth image's max_range defaults to inf): it was taken for a return at
    infinity, whose pose margin made every element's tolerance infinite (the sample's 32FC1
    dumbbell lost all 17,800 elements)."""
    frame = dataclasses.replace(camera((0.35, -0.2, 0.1)), max_range=math.inf)
    a = dataclasses.replace(A, pose_error_rotation=0.001)
    missed = ~np.isfinite(frame.ranges)
    assert missed.any() and np.isposinf(frame.ranges[missed]).all()
    with_inf = volume_surface(frame, a)
    with_nan = volume_surface(dataclasses.replace(frame, ranges=np.where(missed, np.nan,
                                                                         frame.ranges)), a)
    assert len(with_inf) == len(with_nan) > 100 and np.isfinite(with_inf.tolerance).all()
    assert np.array_equal(with_inf.tolerance, with_nan.tolerance)
