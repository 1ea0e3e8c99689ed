"""Slice mode: surface barriers for vertical cylinder fingers, against an exact slab oracle.

The scene is the capsule dumbbell of test_bounds_volume (horizontal axes at z = 0.05 over a
table top at z = 0): for a horizontal capsule of radius ρ whose axis is at height z_c, the
slab [lo, hi] meets it in a set whose projection is the planar capsule around the projected
axis of radius √(ρ² − d²), d the distance from z_c to [lo, hi]. So proj(P ∩ slab) ⊕ B(r),
the set of cylinder axes meeting P in the slab, is known exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import trimesh
from bounds_oracle import camera_bundle, capsules_3d, with_noise

from scan2cage.app.config import SLICE_THICKNESS, LogFacts, resolve_config
from scan2cage.app.space_planar import _slice_height
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.cspace_planar import planar_cspace
from scan2cage.perception.grid import Grid, GridSet, grid_polygons
from scan2cage.perception.slicing import slab_projection, slab_region, slice_bounds, slice_surface
from scan2cage.perception.surface import SurfaceElements
from scan2cage.perception.volume import VolumeCarver

SPEC = [(-0.06, 0, 0.05, 0.06, 0, 0.05, 0.02),
        (-0.07, 0, 0.05, -0.07, 0, 0.05, 0.04),
        (0.07, 0, 0.05, 0.07, 0, 0.05, 0.04),
        (-1, 0, -0.5, 1, 0, -0.5, 0.5)]  # a table-like top at z = 0
CAPS = capsules_3d(SPEC)
ROI = (-0.15, -0.1, 0.0, 0.15, 0.1, 0.12)
Z_CUT = 0.004
EPS = 0.002
A = SensorAssumptions(range_noise=EPS, min_thickness=0.012, min_feature_radius=0.01,
                      voxel_size=0.003)
R = 0.01


def slab_distance(points: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Exact distance in the plane from each point to proj(P ∩ ROI ∩ {z ≥ z_cut} ∩ slab)
    (the capsules are inside the ROI; the table lies below the cut)."""
    best = np.full(len(points), np.inf)
    for (ax, ay, az, bx, by, bz, rho) in SPEC:
        assert az == bz  # horizontal axes
        top = az + rho
        if top < max(lo, Z_CUT) or az - rho > hi:
            continue
        d = max(0.0, max(lo, Z_CUT) - az, az - hi)
        r_eff = math.sqrt(max(rho * rho - d * d, 0.0))
        a, b = np.array([ax, ay]), np.array([bx, by])
        axis = b - a
        ll = axis @ axis
        t = np.clip(((points - a) @ axis) / ll, 0, 1) if ll > 0 else np.zeros(len(points))
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * axis), axis=1) - r_eff)
    return np.maximum(best, 0.0)


def carve(seed: int, pattern: str, views: int = 6, size=(96, 72)) -> Bounds:
    rng = np.random.default_rng(seed)
    carver = VolumeCarver(ROI, A, z_cut=Z_CUT, surface_reach=R)
    for k, t in enumerate(0.3 + seed + 2 * math.pi * np.arange(views) / views):
        origin = np.array([0.45 * math.cos(t), 0.45 * math.sin(t), 0.12 + 0.1 * (k % 2)])
        frame = camera_bundle(origin, (0, 0, 0.04), CAPS, width=size[0], height=size[1],
                              fov_deg=45, eps=0.0, rng=rng, source=f"cam#{k}")
        carver.add(with_noise(frame, EPS, pattern, rng))
    return carver.bounds()


@pytest.fixture(scope="module", params=[(0, "random extremes"), (1, "near"), (2, "far")],
                ids=lambda p: f"seed{p[0]}-{p[1]}")
def carved(request):
    return carve(*request.param)


def test_every_point_of_a_slab_barrier_is_within_its_tolerance_of_the_slab_section(carved):
    """The claim behind the barriers: a point of proj(E') is within w of proj(P ∩ slab)."""
    rng = np.random.default_rng(7)
    for z in (0.03, 0.05, 0.065):
        lo, hi = z - SLICE_THICKNESS / 2, z + SLICE_THICKNESS / 2
        el = slice_surface(carved.surface, *slab_region(carved, lo, hi))
        assert len(el) > 100, z
        lam = rng.dirichlet(np.ones(3), size=len(el))
        pts = np.einsum("kc,kcd->kd", lam, el.vertices)
        corners = el.vertices.reshape(-1, 2)
        dist = slab_distance(np.concatenate([pts, corners]), lo, hi)
        w = np.concatenate([el.tolerance, np.repeat(el.tolerance, 3)])
        assert (dist <= w + 1e-12).all(), (z, float((dist - w).max()))


def test_slice_cspace_lies_between_its_bounds_and_barriers_fill_an_empty_inner_bound(carved):
    """C⁻ ⊆ proj(P ∩ slab) ⊕ B(r) ⊆ C⁺ on dense samples, and where P⁻ of the slab is
    empty the barriers alone give C⁻ most of the true C-space area."""
    rng = np.random.default_rng(8)
    z = 0.05
    flat = slice_bounds(carved, z, SLICE_THICKNESS)
    assert flat.surface is not None and flat.stats["surface_barriers"]["triangles_in_slab"] > 0
    raw = grid_polygons(flat.inner, flat.roi), grid_polygons(flat.outer, flat.roi)
    cs = planar_cspace(*raw, R, flat.surface)
    alone = planar_cspace(*raw, R)
    lo, hi = z - SLICE_THICKNESS / 2, z + SLICE_THICKNESS / 2
    x0, y0, x1, y1 = cs.outer.bounds
    pts = rng.uniform((x0 - 0.01, y0 - 0.01), (x1 + 0.01, y1 + 0.01), (200_000, 2))
    dist = slab_distance(pts, lo, hi)
    in_inner = shapely.contains_xy(cs.inner, pts[:, 0], pts[:, 1])
    in_outer = shapely.contains_xy(cs.outer, pts[:, 0], pts[:, 1])
    assert in_inner.sum() > 1000
    assert (dist[in_inner] <= R + 1e-9).all()  # C⁻ ⊆ truth ⊕ B(r)
    assert in_outer[dist <= R].all()  # truth ⊕ B(r) ⊆ C⁺
    true_area = float((dist <= R).mean()) * (x1 - x0 + 0.02) * (y1 - y0 + 0.02)
    assert alone.inner.is_empty  # P⁻ of the slab: nothing (t = 12 mm, ε = 2 mm)
    assert cs.inner.area > 0.6 * true_area, (cs.inner.area, true_area)


def test_an_element_counts_only_where_it_stays_its_tolerance_inside_the_slab():
    """A vertical wall from z = 0 to 1 in the slab [0.4, 0.6]: with w = 0.05 only z ∈ [0.45,
    0.55] counts (the same x range), with w = 0.1 the line z = 0.5, with w > 0.1 nothing;
    x is cut to the ROI shrunk by w as well."""
    wall = np.array([[[0.0, 0, 0], [1, 0, 0], [1, 0, 1]], [[0.0, 0, 0], [1, 0, 1], [0, 0, 1]]])
    low, high = np.array([0.2, -1, 0.4]), np.array([2.0, 1, 0.6])
    for w, kept in ((0.05, True), (0.1, True), (0.1001, False)):
        el = slice_surface(SurfaceElements(wall, np.array([w, w])), low, high)
        assert bool(len(el)) == kept, w
        if kept:
            xs = el.vertices[:, :, 0]
            assert xs.min() == pytest.approx(0.2 + w) and xs.max() == pytest.approx(1.0)
            assert np.allclose(el.vertices[:, :, 1], 0.0)
    none = slice_bounds(carve(3, "uniform", views=2, size=(48, 36)), 0.05, 0.0)
    assert none.surface is None and "no thickness" in none.stats["surface_barriers"]["none"]


def test_a_slab_projection_of_a_flat_torus_is_the_analytic_annulus():
    """proj(torus ∩ slab) for a torus lying flat (major radius R, tube ρ): the annulus of
    radii R ± √(ρ² − d²), d the distance from the tube's centre height to the slab."""
    big, rho = 0.06, 0.02
    torus = trimesh.creation.torus(big, rho, major_sections=256, minor_sections=128)
    for lo, hi in ((0.005, 0.015), (-0.004, 0.01), (0.012, 0.03)):
        d = max(0.0, lo, -hi)
        half = math.sqrt(rho * rho - d * d)
        exact = math.pi * ((big + half) ** 2 - (big - half) ** 2)
        shape = slab_projection(torus, lo, hi)
        assert len(shape.interiors) == 1  # the hole, no float slits
        assert shape.area == pytest.approx(exact, rel=2e-3), (lo, hi)


def _column_bounds(top_layer: int) -> Bounds:
    """3D bounds of a ROI 0.3 m tall whose P⁺ is one column up to ``top_layer`` (1 cm voxels)."""
    g = Grid.covering((0, 0, 0, 0.1, 0.1, 0.3), 0.01)
    outer = np.zeros(g.shape, bool)
    outer[4:6, 4:6, :top_layer + 1] = True
    return Bounds(3, (0, 0, 0, 0.1, 0.1, 0.3), GridSet(g, np.zeros(g.shape, bool)),
                  GridSet(g, outer), SensorAssumptions(voxel_size=0.01), np.zeros((0, 3)),
                  stats={"z_cut_m": 0.02})


def test_the_default_slice_height_is_halfway_up_the_object_not_the_roi():
    """An object 4 cm tall above a cut at 2 cm in a ROI 30 cm tall: the slice is at 4 cm
    (halfway between the cut and P⁺'s top at 6 cm), where halfway to the ROI top (16 cm)
    missed it; the slab stays above the cut even for an object thinner than the slab."""
    facts = LogFacts(dimension=3, kind="range", generation=None)
    cfg = resolve_config({"z_cut": {"value": 0.02, "source": "flag"}}, facts)
    assert cfg.slice_thickness == SLICE_THICKNESS and SLICE_THICKNESS > 0
    z, source = _slice_height(_column_bounds(5), cfg)
    assert z == pytest.approx(0.04) and "top of P⁺" in source
    z, _ = _slice_height(_column_bounds(2), cfg)  # P⁺'s top at 3 cm: slab [2, 4] cm
    assert z == pytest.approx(0.02 + SLICE_THICKNESS / 2)


def test_rasterised_triangle_barriers_lie_within_reach_and_cover_the_triangles(monkeypatch):
    """Beyond MAX_EXACT_ELEMENTS the triangles are rasterised: every point of the raster
    barrier is within r − w of its triangles (exact distance, 0 inside), and the raster
    covers the triangles' insides away from their edges (the interior is not lost)."""
    from scan2cage.perception import cspace_planar

    rng = np.random.default_rng(9)
    centres = rng.uniform(0, 0.3, (40, 2))
    tri = centres[:, None, :] + rng.uniform(-0.03, 0.03, (40, 3, 2))
    tol = rng.uniform(0.0, 0.006, 40)
    el = SurfaceElements(tri, tol)
    monkeypatch.setattr(cspace_planar, "MAX_EXACT_ELEMENTS", 0)
    walls, stats = cspace_planar.barrier_polygons(el, R, (-0.05, -0.05, 0.35, 0.35))
    assert stats["method"] == "raster"
    polys = shapely.polygons(tri)
    pts = rng.uniform(-0.05, 0.35, (100_000, 2))
    inside = shapely.contains_xy(walls, pts[:, 0], pts[:, 1])
    gaps = np.stack([shapely.distance(shapely.points(pts[inside]), p) - (R - w)
                     for p, w in zip(polys, tol, strict=True)])
    assert (gaps.min(axis=0) <= 1e-12).all()
    deep = np.zeros(len(pts), bool)
    for p in polys:
        deep |= shapely.contains_xy(p.buffer(-0.002), pts[:, 0], pts[:, 1])
    assert inside[deep].all()
