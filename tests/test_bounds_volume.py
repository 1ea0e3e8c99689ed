"""3D bounds against exact ground truth (capsule scenes, dense sample points)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from bounds_oracle import (
    camera_bundle,
    capsules_3d,
    check_volume,
    inside,
    spherical_bundle,
)

from scan2cage.errors import InvalidInput
from scan2cage.ingest.records import RayBundle
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.pipeline import bound_shapes
from scan2cage.perception.slicing import slice_bounds
from scan2cage.perception.volume import volume_bounds

DUMBBELL = capsules_3d([(-0.06, 0, 0.05, 0.06, 0, 0.05, 0.02),
                        (-0.07, 0, 0.05, -0.07, 0, 0.05, 0.04),
                        (0.07, 0, 0.05, 0.07, 0, 0.05, 0.04),
                        (-1, 0, -0.5, 1, 0, -0.5, 0.5)])  # a table-like top at z = 0
ROI = (-0.15, -0.1, 0.0, 0.15, 0.1, 0.12)
A = SensorAssumptions(range_noise=0.0005, min_thickness=0.03, min_feature_radius=0.01,
                      voxel_size=0.003)


def ring_frames(caps, n, rng, *, radius=0.5, height=0.3, target=(0, 0, 0.05), size=(96, 72),
                eps=A.range_noise, fov=45.0):
    return [camera_bundle(np.array([radius * math.cos(t), radius * math.sin(t), height]),
                          target, caps, width=size[0], height=size[1], fov_deg=fov, eps=eps,
                          rng=rng)
            for t in 0.4 + 2 * math.pi * np.arange(n) / n]


def test_sound_on_seeds_and_viewpoint_sets():
    for seed in range(3):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(1, 6))
        frames = [camera_bundle(np.array([0.5 * math.cos(t), 0.5 * math.sin(t), h]),
                                (0, 0, 0.05), DUMBBELL, width=80, height=60, fov_deg=45,
                                eps=A.range_noise, rng=rng)
                  for t, h in zip(rng.uniform(0, 2 * math.pi, n), rng.uniform(0.1, 0.5, n),
                                  strict=True)]
        check_volume(volume_bounds(frames, ROI, A), DUMBBELL, rng)


def test_tightness_improves_with_frames():
    rng = np.random.default_rng(4)
    gaps, inner = [], []
    for n in (1, 4, 12):
        b = volume_bounds(ring_frames(DUMBBELL, n, rng, size=(128, 96)), ROI, A)
        check_volume(b, DUMBBELL, rng, n=60000)
        gaps.append(b.stats["unknown_fraction"])
        inner.append(b.stats["inner_volume_m3"])
    assert gaps[0] > gaps[1] > gaps[2], gaps
    assert inner[-1] > 0


def test_small_spheres_of_radius_rho_between_rays():
    rho = 0.01
    rng = np.random.default_rng(5)
    # spheres of radius ρ in front of a wall, the camera's rays spaced wider than them
    spheres = [(x, 0.5, z, x, 0.5, z, rho) for x, z in rng.uniform(-0.1, 0.1, (8, 2))]
    caps = capsules_3d([*spheres, (-1, 1.2, 0, 1, 1.2, 0, 0.6)])
    a = SensorAssumptions(range_noise=0.0005, min_thickness=0.02, min_feature_radius=rho,
                          voxel_size=0.004)
    b = camera_bundle(np.zeros(3), (0, 1, 0), caps, width=40, height=40, fov_deg=40, eps=0.0005,
                      rng=rng)
    check_volume(volume_bounds([b], (-0.15, 0.4, -0.15, 0.15, 0.62, 0.15), a), caps, rng)


def test_thin_plate_of_thickness_t_and_grazing_views():
    t = 0.02
    plate = capsules_3d([(x, -0.1, 0.05, x, 0.1, 0.05, t / 2) for x in np.linspace(-0.1, 0.1, 11)])
    a = SensorAssumptions(range_noise=0.0003, min_thickness=t, min_feature_radius=t / 2,
                          voxel_size=0.003)
    rng = np.random.default_rng(6)
    frames = [camera_bundle(o, (0, 0, 0.05), plate, width=96, height=72, fov_deg=50,
                            eps=a.range_noise, rng=rng, up=(1.0, 0.0, 0.0))
              for o in (np.array([0.0, 0.01, 0.45]), np.array([0.6, 0.05, 0.08]),
                        np.array([-0.5, -0.3, 0.07]))]
    check_volume(volume_bounds(frames, (-0.15, -0.15, 0.0, 0.15, 0.15, 0.1), a), plate, rng)


def test_object_larger_than_field_of_view():
    caps = capsules_3d([(-0.5, 0.3, 0.0, 0.5, 0.3, 0.0, 0.05)])
    rng = np.random.default_rng(7)
    b = camera_bundle(np.zeros(3), (0, 1, 0), caps, width=48, height=36, fov_deg=30, eps=0.0005,
                      rng=rng)
    a = SensorAssumptions(range_noise=0.0005, min_thickness=0.04, min_feature_radius=0.02,
                          voxel_size=0.005)
    bounds = volume_bounds([b], (-0.6, 0.1, -0.1, 0.6, 0.4, 0.1), a)
    check_volume(bounds, caps, rng, n=80000)
    g = bounds.outer.grid
    far_end = np.floor((np.array([0.45, 0.3, 0.0]) - g.origin) / g.cell).astype(int)
    assert bounds.outer.mask[tuple(far_end)]  # unseen, so possibly object


def test_full_turn_lidar_uses_cube_faces():
    rng = np.random.default_rng(8)
    objects = [(0.4, -0.1, 0.0, 0.4, 0.1, 0.0, 0.05), (-0.3, 0.3, 0.0, -0.3, 0.3, 0.1, 0.06)]
    walls = [(sx * 1.5, -3, z, sx * 1.5, 3, z, 0.3) for sx in (-1, 1) for z in range(-3, 4)]
    walls += [(-3, sy * 1.5, z, 3, sy * 1.5, z, 0.3) for sy in (-1, 1) for z in range(-3, 4)]
    caps = capsules_3d(objects + [(x0, y0, 0.3 * z, x1, y1, 0.3 * z, r)
                                  for x0, y0, z, x1, y1, _, r in walls])
    b = spherical_bundle(np.zeros(3), caps, n_az=720, n_el=64, eps=0.001, rng=rng)
    a = SensorAssumptions(range_noise=0.001, min_thickness=0.04, min_feature_radius=0.02,
                          voxel_size=0.01)
    bounds = volume_bounds([b], (-0.5, -0.5, -0.15, 0.5, 0.5, 0.15), a)
    assert bounds.stats["faces"] > 1
    check_volume(bounds, caps, rng, n=80000)
    assert bounds.stats["outer_volume_m3"] < 0.5 * 0.3  # most of the box is carved


def test_no_return_policy_and_pose_error():
    caps = capsules_3d([(0.0, 0.6, 0.0, 0.0, 0.6, 0.0, 0.05)])
    rng = np.random.default_rng(9)
    b = camera_bundle(np.zeros(3), (0, 1, 0), caps, width=64, height=48, fov_deg=40, eps=0.0,
                      rng=rng, max_range=2.0)
    roi = (-0.2, 0.3, -0.2, 0.2, 0.8, 0.2)
    coarse = SensorAssumptions(voxel_size=0.01, min_feature_radius=0.02)
    off = volume_bounds([b], roi, coarse)
    on = volume_bounds([b], roi, dataclasses.replace(coarse, no_return_is_free=True))
    assert on.stats["outer_volume_m3"] < off.stats["outer_volume_m3"]
    check_volume(on, caps, rng, n=50000)
    # REP 118: NaN pixels are invalid (a dropout), only +inf is "too far": with every pixel on
    # the capsule a dropout, no_return_is_free carves around it, never through it
    hits = np.isfinite(b.ranges)
    assert hits.sum() > 100 and np.isinf(b.ranges[~hits]).all()
    dropped = dataclasses.replace(b, ranges=np.where(hits, np.nan, b.ranges))
    blind = volume_bounds([dropped], roi, dataclasses.replace(coarse, no_return_is_free=True))
    check_volume(blind, caps, rng, n=50000)
    assert blind.stats["outer_volume_m3"] > on.stats["outer_volume_m3"]
    # the frame was taken 1 cm closer than logged: sound only when the error is declared
    moved = RayBundle(0, "cam#1", b.origin + np.array([0.0, 0.01, 0.0]), b.directions, b.ranges,
                      b.triangles, b.max_range, b.image_shape)
    a = SensorAssumptions(range_noise=0.0005, min_thickness=0.04, min_feature_radius=0.02,
                          pose_error_translation=0.011, voxel_size=0.004)
    check_volume(volume_bounds([moved], roi, a), caps, rng, n=50000)


def test_height_cut_and_slice():
    rng = np.random.default_rng(10)
    # an upright capsule (a post) on a table top at z = 0
    caps = capsules_3d([(0.0, 0.0, 0.03, 0.0, 0.0, 0.12, 0.03), (-1, 0, -0.5, 1, 0, -0.5, 0.5)])
    frames = ring_frames(caps, 6, rng, target=(0, 0, 0.06), size=(96, 72))
    a = SensorAssumptions(range_noise=0.0005, min_thickness=0.04, min_feature_radius=0.01,
                          voxel_size=0.003)
    roi = (-0.1, -0.1, -0.02, 0.1, 0.1, 0.16)
    b = volume_bounds(frames, roi, a, z_cut=0.005)
    g = b.outer.grid
    z = g.origin[2] + g.cell * np.arange(g.shape[2])
    assert not b.outer.mask[:, :, z + g.cell <= 0.005].any()
    assert not b.inner.mask[:, :, z < 0.005].any()
    s = slice_bounds(b, 0.08, 0.02)
    inner, outer = bound_shapes(s)
    from shapely.geometry import Point

    section = Point(0, 0).buffer(0.03, quad_segs=64)
    assert inner.area > 0
    assert inner.difference(section.buffer(1e-9)).area == 0
    assert section.difference(outer).area < 1e-12
    with pytest.raises(InvalidInput, match="leaves the ROI"):
        slice_bounds(b, 0.155, 0.02)


def test_exported_meshes_are_watertight_and_match_the_masks():
    rng = np.random.default_rng(11)
    b = volume_bounds(ring_frames(DUMBBELL, 4, rng), ROI, A)
    inner, outer = bound_shapes(b)
    for mesh, part in ((inner, b.inner), (outer, b.outer)):
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume == pytest.approx(part.measure, rel=1e-9)
    assert inside(inner.vertices, DUMBBELL).all()


def test_bad_frames_are_rejected():
    rng = np.random.default_rng(12)
    b = camera_bundle(np.zeros(3), (0, 1, 0), DUMBBELL, width=16, height=12, rng=rng)
    bad = RayBundle(0, "/cam#3", b.origin, b.directions * 2, b.ranges, b.triangles, 5.0)
    with pytest.raises(InvalidInput, match="/cam#3"):
        volume_bounds([bad], ROI, A)
    shape = RayBundle(0, "/cam#4", b.origin, b.directions, b.ranges, b.triangles, 5.0, (5, 5))
    with pytest.raises(InvalidInput, match="image shape"):
        volume_bounds([shape], ROI, A)
    with pytest.raises(InvalidInput, match="half the voxel"):
        volume_bounds([], ROI, SensorAssumptions(min_feature_radius=0.002, voxel_size=0.004))
