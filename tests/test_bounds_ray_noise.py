"""Per-ray range-noise bounds (RayBundle / PlanarScan ``range_noise``) against exact ground truth.

A patch of rays whose ranges are off by up to a large ε_i (and say so) must
leave the bounds sound, and must carve less and certify less than the same
rays would under the small declared ε.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from bounds_oracle import (
    camera_bundle,
    capsules_2d,
    capsules_3d,
    check_volume,
    planar_scan,
    truth_polygons,
)

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.planar import PlanarCarver
from scan2cage.perception.volume import VolumeCarver, volume_bounds

SMALL, LARGE = 0.0005, 0.006

SCENE_3D = capsules_3d([(-0.08, 0.6, 0.0, 0.08, 0.6, 0.0, 0.03),
                        (0.0, 0.62, -0.08, 0.0, 0.62, 0.08, 0.025)])
ROI_3D = (-0.15, 0.45, -0.15, 0.15, 0.75, 0.15)
A_3D = SensorAssumptions(range_noise=SMALL, min_thickness=0.04, min_feature_radius=0.02,
                         voxel_size=0.004)


def _patched(ranges, patch, eps, rng):
    """``ranges`` (already off by up to SMALL) with the ``patch`` rays moved by a further ±eps
    (the extremes), and their per-ray ε = eps + SMALL."""
    r = ranges.copy()
    hit = patch & np.isfinite(r)
    r[hit] += eps * rng.choice([-1.0, 1.0], hit.sum())
    noise = np.where(patch, eps + SMALL, np.nan)
    return r, noise


def _frame_3d(seed):
    rng = np.random.default_rng(seed)
    b = camera_bundle(np.zeros(3), (0, 0.6, 0), SCENE_3D, width=64, height=48, fov_deg=40,
                      eps=SMALL, rng=rng)
    h, w = b.image_shape
    rows, cols = np.divmod(np.arange(h * w), w)
    patch = (cols >= w // 4) & (cols < w // 2) & (rows >= h // 4) & (rows < 3 * h // 4)
    r, noise = _patched(b.ranges, patch, LARGE, rng)
    return b, r, noise, patch, rng


def test_3d_large_per_ray_noise_stays_sound_and_carves_and_certifies_less():
    b, r, noise, _, rng = _frame_3d(0)
    own = dataclasses.replace(b, ranges=r, range_noise=noise)
    honoured = VolumeCarver(ROI_3D, A_3D)
    honoured.add(own)
    bounds = honoured.bounds()
    check_volume(bounds, SCENE_3D, rng, n=150000)
    # the same ranges claimed to be good to the declared ε carve and certify more
    ignored = VolumeCarver(ROI_3D, A_3D)
    ignored.add(dataclasses.replace(own, range_noise=None))
    # (not a strict subset: the end test rules out voxels near the shortened ends, which
    # lie on the longer segments too but escaped their incomplete window/local tests)
    assert honoured.covered.sum() < ignored.covered.sum()
    assert 0 < honoured.occupied.sum() < ignored.occupied.sum()
    # and that would be wrong: the patch's ranges are 6 mm off (a contradiction, or a
    # violation of the ground truth)
    with pytest.raises((AssertionError, InvalidGeometry)):
        check_volume(ignored.bounds(), SCENE_3D, np.random.default_rng(1), n=150000)


def test_3d_per_ray_noise_is_the_larger_of_declared_and_own():
    b, *_ = _frame_3d(2)
    base = volume_bounds([b], ROI_3D, A_3D)
    for own in (np.full(len(b.ranges), SMALL), np.full(len(b.ranges), SMALL / 3),
                np.full(len(b.ranges), np.nan)):
        same = volume_bounds([dataclasses.replace(b, range_noise=own)], ROI_3D, A_3D)
        assert np.array_equal(same.outer.mask, base.outer.mask)
        assert np.array_equal(same.inner.mask, base.inner.mask)
    # ε_i ≥ t/2 everywhere: nothing is certainly occupied; free space is still carved, less
    loose = volume_bounds([dataclasses.replace(b, range_noise=np.full(len(b.ranges), 0.021))],
                          ROI_3D, A_3D)
    assert base.inner.mask.sum() > 0 and loose.inner.mask.sum() == 0
    assert base.outer.mask.sum() < loose.outer.mask.sum() < loose.outer.mask.size
    with pytest.raises(InvalidInput, match="range_noise"):
        volume_bounds([dataclasses.replace(b, range_noise=np.zeros(3))], ROI_3D, A_3D)
    with pytest.raises(InvalidInput, match=">= 0"):
        volume_bounds([dataclasses.replace(b, range_noise=np.full(len(b.ranges), -1.0))],
                      ROI_3D, A_3D)


SCENE_2D = capsules_2d([(-0.2, 0.6, 0.2, 0.6, 0.05), (0.0, 0.45, 0.0, 0.45, 0.04)])
ROI_2D = (-0.3, 0.3, 0.3, 0.8)
A_2D = SensorAssumptions(range_noise=SMALL, min_thickness=0.06, min_feature_radius=0.03,
                         voxel_size=0.002)


def _sound_2d(bounds, caps):
    """P⁻ ⊆ P_true ⊆ P⁺ up to 1e-9 of the object's area (rounding of the exact arcs)."""
    inner_true, outer_true = truth_polygons(caps)
    tol = 1e-9 * inner_true.area
    return (bounds.inner.polygons().difference(outer_true).area < tol
            and inner_true.difference(bounds.outer.polygons()).area < tol)


def test_2d_large_per_beam_noise_stays_sound_and_carves_and_certifies_less():
    rng = np.random.default_rng(3)
    scan = planar_scan(np.zeros(2), SCENE_2D, n_beams=1440, eps=SMALL, rng=rng)
    phi = np.arctan2(scan.directions[:, 1], scan.directions[:, 0])
    patch = np.abs(phi - math.pi / 2) < 0.25
    r, noise = _patched(scan.ranges, patch, LARGE, rng)
    own = dataclasses.replace(scan, ranges=r, range_noise=noise)
    honoured = PlanarCarver(ROI_2D, A_2D)
    honoured.add(own)
    bounds = honoured.bounds()
    assert _sound_2d(bounds, SCENE_2D)
    ignored = PlanarCarver(ROI_2D, A_2D)
    ignored.add(dataclasses.replace(own, range_noise=None))
    assert not (honoured.free & ~ignored.free).any()
    assert honoured.free.sum() < ignored.free.sum()
    assert 0 < honoured.occupied.sum() < ignored.occupied.sum()
    with pytest.raises((AssertionError, InvalidGeometry)):  # the declared ε alone: unsound
        assert _sound_2d(ignored.bounds(), SCENE_2D)
    same = PlanarCarver(ROI_2D, A_2D)
    same.add(dataclasses.replace(own, range_noise=np.full(len(r), SMALL / 2)))
    assert np.array_equal(same.free, ignored.free)
    assert np.array_equal(same.occupied, ignored.occupied)
