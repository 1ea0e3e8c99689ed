"""Sound 2D simplification: P⁻ only shrinks, P⁺ only grows, checked by rasters, not by GEOS."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy import ndimage

from scan2cage.geometry.planar import fill_holes
from scan2cage.geometry.simplify_planar import simplify_bounds
from scan2cage.perception.grid import Grid, GridSet, grid_polygons

ORIGIN = np.array([0.1234567, -0.2345678])  # not representable: corners round separately
CELL = 0.0013


def _blob(rng: np.random.Generator, shape=(70, 60)) -> np.ndarray:
    """A random smooth-ish cell set: thresholded blurred noise."""
    field = ndimage.gaussian_filter(rng.standard_normal(shape), 4.0)
    return field > 0.02


def _cell_of(points: np.ndarray) -> np.ndarray:
    return np.floor((points - ORIGIN) / CELL).astype(int)


def _in_mask(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    ij = _cell_of(points)
    ok = (ij >= 0).all(axis=1) & (ij < np.array(mask.shape)).all(axis=1)
    out = np.zeros(len(points), dtype=bool)
    out[ok] = mask[ij[ok, 0], ij[ok, 1]]
    return out


@pytest.mark.parametrize("seed", range(4))
def test_inner_shrinks_outer_grows_and_both_get_simpler(seed):
    rng = np.random.default_rng(seed)
    grid = Grid(origin=ORIGIN, cell=CELL, shape=(70, 60))
    outer_mask = _blob(rng)
    inner_mask = ndimage.binary_erosion(outer_mask, iterations=3)
    inner_mask = ndimage.binary_fill_holes(inner_mask)  # the solver fills holes anyway
    roi = (*ORIGIN, *(ORIGIN + CELL * np.array(grid.shape)))
    inner = grid_polygons(GridSet(grid, inner_mask), roi)
    outer = grid_polygons(GridSet(grid, outer_mask), roi)
    s = simplify_bounds(inner, outer, 1.0 * CELL)
    # independent check by sampling: every point of the new P⁻ lies in a P⁻ cell, every
    # point of an original P⁺ cell lies in the new P⁺ (points away from cell edges by 1e-9)
    pts = ORIGIN + rng.random((40_000, 2)) * CELL * np.array(grid.shape)
    in_new_inner = shapely.contains_xy(s.inner, pts[:, 0], pts[:, 1])
    assert in_new_inner.any()
    assert _in_mask(inner_mask, pts[in_new_inner]).all()
    in_old_outer = _in_mask(outer_mask, pts)
    assert shapely.contains_xy(s.outer, pts[in_old_outer, 0], pts[in_old_outer, 1]).all()
    assert s.inner_vertices[1] < 0.6 * s.inner_vertices[0]
    assert s.outer_vertices[1] < 0.6 * s.outer_vertices[0]
    # it costs little: P⁻ loses about τ along its (staircase) perimeter; P⁺ moves out by
    # at most 3h (h ≤ 1.7 τ: simplification, then a dilation by h that a mitre corner may
    # double), once its parts holding no P⁻ (never-seen corners) became their hulls; holes
    # closed on the way are filled
    assert inner.area - s.inner.area < 1.5 * CELL * inner.length
    unseen = [p.convex_hull for p in shapely.get_parts(outer) if not p.intersects(s.inner)]
    reach = fill_holes(shapely.union_all([outer, *unseen]).buffer(5.2 * CELL))
    assert s.outer.difference(reach).area < 1e-12


def test_neighbouring_cells_unite_without_slits():
    mask = np.zeros((40, 5), dtype=bool)
    mask[:, 1:4] = True
    geom = grid_polygons(GridSet(Grid(origin=ORIGIN, cell=CELL, shape=mask.shape), mask),
                         (-1, -1, 1, 1))
    assert geom.geom_type == "Polygon" and len(geom.interiors) == 0
    assert geom.area == pytest.approx(mask.sum() * CELL * CELL, rel=1e-12)


def test_parts_too_thin_for_the_erosion_are_kept_not_lost():
    speck = shapely.box(0, 0, 0.002, 0.002)
    s = simplify_bounds(speck, speck.buffer(0.01), 0.003)
    assert s.inner.area == pytest.approx(speck.area, rel=1e-6)
    assert speck.covers(s.inner)


def test_zero_tolerance_changes_nothing_but_snapping():
    ring = shapely.Point(0, 0).buffer(1.0).difference(shapely.Point(0, 0).buffer(0.5))
    s = simplify_bounds(ring, ring.buffer(0.1), 0.0)
    assert s.inner.area == pytest.approx(np.pi, rel=1e-2)  # hole filled, nothing else
    assert s.inner_vertices[1] <= s.inner_vertices[0]
