"""``unknown_fraction`` is the share of the ROI (not of the grid) that P⁺ \\ P⁻ covers, in [0, 1].

Grids cover the ROI with whole cells, so the last cells along an axis reach
past it when its size is not a multiple of the cell; they count only with
their part inside. Checked on analytic cases (nothing seen: exactly 1) and
against Monte Carlo samples of the ROI.
"""

from __future__ import annotations

import numpy as np
import pytest
from bounds_oracle import camera_bundle, capsules_2d, capsules_3d, planar_scan

from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.grid import Grid, unknown_fraction
from scan2cage.perception.planar import PlanarCarver, planar_bounds
from scan2cage.perception.slicing import slice_bounds
from scan2cage.perception.volume import VolumeCarver, volume_bounds


def _sampled(bounds, rng, n=400_000):
    """The share of uniform ROI samples lying in a P⁺ \\ P⁻ cell."""
    d = bounds.dimension
    lo, hi = np.asarray(bounds.roi[:d]), np.asarray(bounds.roi[d:])
    pts = rng.uniform(lo, hi, (n, d))
    g = bounds.outer.grid
    idx = tuple(np.minimum(np.floor((pts - g.origin) / g.cell).astype(int),
                           np.asarray(g.shape) - 1).T)
    return float((bounds.outer.mask[idx] & ~bounds.inner.mask[idx]).mean())


def test_nothing_seen_is_all_unknown_even_when_cells_overhang_the_roi():
    a = SensorAssumptions(voxel_size=0.1)
    two = PlanarCarver((0, 0, 1, 0.45), a).bounds()
    assert two.outer.grid.shape == (10, 5)  # the last row of cells is half outside
    assert two.stats["unknown_fraction"] == pytest.approx(1.0, abs=1e-12)  # was 1.11
    assert two.stats["unknown_fraction"] <= 1.0
    a3 = SensorAssumptions(voxel_size=0.02, min_feature_radius=0.03)
    three = VolumeCarver((0, 0, 0, 0.31, 0.3, 0.25), a3).bounds()
    assert three.outer.grid.shape == (16, 15, 13)
    assert three.stats["unknown_fraction"] == pytest.approx(1.0, abs=1e-12)  # was 1.07
    assert three.stats["unknown_fraction"] <= 1.0
    flat = slice_bounds(three, 0.1, 0.02)
    assert flat.stats["unknown_fraction"] == pytest.approx(1.0, abs=1e-12)
    assert flat.stats["unknown_fraction"] <= 1.0


def test_overlap_weights_are_the_cells_share_of_the_box():
    g = Grid.covering((0.0, 0.0, 0.25, 0.1), 0.1)
    assert np.allclose(g.overlap((0.0, 0.0, 0.25, 0.1)), [[1.0], [1.0], [0.5]])
    mask = np.array([[False], [False], [True]])
    # only the overhanging cell is unknown: its inside half, 0.005 m² of 0.025 m²
    assert unknown_fraction(mask, np.zeros_like(mask), g, (0, 0, 0.25, 0.1)) == \
        pytest.approx(0.2)


def test_2d_unknown_fraction_matches_samples_of_the_roi():
    caps = capsules_2d([(-0.1, 0.6, 0.1, 0.6, 0.05)])
    rng = np.random.default_rng(0)
    a = SensorAssumptions(range_noise=0.001, min_thickness=0.06, min_feature_radius=0.03,
                          voxel_size=0.007)
    scans = [planar_scan(np.array(o, float), caps, n_beams=720, eps=a.range_noise, rng=rng)
             for o in ((0.0, 0.0), (0.5, 1.0))]
    b = planar_bounds(scans, (-0.3, 0.3, 0.305, 0.9), a)
    f = b.stats["unknown_fraction"]
    assert 0 < f < 1
    assert f == pytest.approx(_sampled(b, rng), abs=0.004)


def test_3d_unknown_fraction_matches_samples_of_the_roi():
    caps = capsules_3d([(-0.05, 0.6, 0.0, 0.05, 0.6, 0.0, 0.03)])
    rng = np.random.default_rng(1)
    a = SensorAssumptions(range_noise=0.0005, min_thickness=0.04, min_feature_radius=0.02,
                          voxel_size=0.007)
    b = camera_bundle(np.zeros(3), (0, 0.6, 0), caps, width=48, height=36, fov_deg=40,
                      eps=a.range_noise, rng=rng)
    bounds = volume_bounds([b], (-0.1, 0.5, -0.1, 0.103, 0.705, 0.1), a)
    f = bounds.stats["unknown_fraction"]
    assert 0 < f < 1
    assert f == pytest.approx(_sampled(bounds, rng), abs=0.004)
    flat = slice_bounds(bounds, 0.0, 0.02)
    assert 0 < flat.stats["unknown_fraction"] <= 1
    assert flat.stats["unknown_fraction"] == pytest.approx(_sampled(flat, rng), abs=0.004)
