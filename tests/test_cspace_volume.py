"""Voxel C-space bounds for ball fingers: C⁻ ⊆ truth ⊕ B(r) ⊆ C⁺, against exact truths.

* the voxel rules against brute force on small masks (cube-to-cube distances) and, for
  surface elements, against trimesh's point–triangle distances;
* capsule scenes (exact distances) scanned by depth cameras with noise at ±ε: every
  point of every C⁻ voxel is within r of the truth, every point within r of the truth is
  in C⁺, with and without a height cut through the object;
* the sample depth mug with 10 mm fingers: P⁻ is empty, C⁻ is not, and C⁻ stays within
  r of the true mesh.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
import math
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest
import trimesh
from bounds_oracle import camera_bundle, capsules_3d
from bounds_oracle import distance as capsule_distance
from bounds_oracle import with_noise as oracle_noise

from scan2cage.errors import InvalidInput
from scan2cage.ingest.loader import open_range_log
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.cspace_volume import dilate_volume_bounds, point_triangle_distance
from scan2cage.perception.grid import Grid, GridSet, well_composed
from scan2cage.perception.surface import SurfaceElements
from scan2cage.perception.volume import VolumeCarver

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"
EPS = 0.0005
A = SensorAssumptions(range_noise=EPS, min_thickness=0.02, min_feature_radius=0.01,
                      voxel_size=0.004)
R = 0.01
SCENE = capsules_3d([(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03),
                     (-0.12, 0.05, 0.02, -0.04, 0.1, 0.02, 0.02)])
ROI = (-0.18, -0.08, -0.08, 0.08, 0.16, 0.08)
CORNERS = np.array(list(itertools.product((0, 1), repeat=3)), dtype=float)


def voxel_points(gs: GridSet, rng: np.random.Generator, per: int = 4) -> np.ndarray:
    """Corners, centre and random points of every set voxel."""
    idx = np.argwhere(gs.mask).astype(float)
    offs = np.vstack([CORNERS, [[0.5, 0.5, 0.5]], rng.random((per, 3))])
    return (gs.grid.origin + gs.grid.cell * (idx[:, None, :] + offs[None])).reshape(-1, 3)


def in_set(gs: GridSet, pts: np.ndarray) -> np.ndarray:
    idx = np.floor((pts - gs.grid.origin) / gs.grid.cell).astype(int)
    ok = np.all((idx >= 0) & (idx < np.asarray(gs.grid.shape)), axis=1)
    out = np.zeros(len(pts), dtype=bool)
    out[ok] = gs.mask[tuple(idx[ok].T)]
    return out


def near_truth(caps, rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    """Points of truth ⊕ B(radius): axis points plus up to (capsule radius + radius) away."""
    a, b, r = caps
    k = rng.integers(0, len(r), n)
    axis = a[k] + rng.random(n)[:, None] * (b[k] - a[k])
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    reach = (r[k] + radius) * np.where(rng.random(n) < 0.7, 1.0, rng.random(n) ** (1 / 3))
    return axis + d * reach[:, None]


def ring(caps, n, rng, pattern="uniform", target=(-0.03, 0.03, 0.0), radius=0.35,
         size=(80, 60)):
    frames = []
    for t in 0.3 + 2 * math.pi * np.arange(n) / n:
        o = np.array([radius * math.cos(t), radius * math.sin(t), 0.12 * math.sin(3 * t)])
        b = camera_bundle(o, target, caps, width=size[0], height=size[1], fov_deg=45, eps=0.0)
        frames.append(oracle_noise(b, EPS, pattern, rng))
    return frames


def carve(frames, roi, a=A, z_cut=None, reach=R) -> Bounds:
    carver = VolumeCarver(roi, a, z_cut=z_cut, surface_reach=reach)
    for f in frames:
        carver.add(f)
    return carver.bounds()


def _cube_distance(a: np.ndarray, b: np.ndarray, v: float) -> np.ndarray:
    """Brute force: distances between every voxel index in ``a`` and every one in ``b``."""
    gap = np.maximum(np.abs(a[:, None, :] - b[None, :, :]) - 1, 0) * v
    return np.linalg.norm(gap, axis=2)


@pytest.mark.parametrize("seed", range(4))
def test_voxel_rules_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    v = 0.01
    g = Grid.covering((0, 0, 0, 0.08, 0.08, 0.08), v)
    outer = rng.random(g.shape) < 0.08
    inner = outer & (rng.random(g.shape) < 0.5)
    b = Bounds(3, (0, 0, 0, 0.08, 0.08, 0.08), GridSet(g, inner), GridSet(g, outer), A,
               np.zeros((0, 3)))
    r = float(rng.uniform(0.005, 0.03))
    c = dilate_volume_bounds(b, r, fill_voids=False)
    grid = c.outer.grid
    pad = c.stats["cspace"]["pad_voxels"]
    assert np.allclose(grid.origin, g.origin - pad * v) and pad == math.ceil(r / v) + 1
    every = np.argwhere(np.ones(grid.shape, bool))
    u_out = np.argwhere(outer) + pad
    plus = (_cube_distance(every, u_out, v).min(axis=1) <= r).reshape(grid.shape)
    assert np.array_equal(c.outer.mask, well_composed(plus, grow=True)[0])
    u_in = np.argwhere(inner) + pad
    whole = np.linalg.norm(every[:, None, :] - u_in[None], axis=2).min(axis=1) * v <= r - 1e-9
    minus = whole.reshape(grid.shape) | np.pad(inner, pad)
    assert np.array_equal(c.inner.mask, well_composed(minus, grow=False)[0])
    # and independently of the rule: sampled points of C⁻ are within r of a P⁻ cube, sampled
    # points within r of P⁺ are in C⁺
    lo_in, lo_out = g.origin + v * np.argwhere(inner), g.origin + v * np.argwhere(outer)
    pts = voxel_points(c.inner, rng)
    gap = np.maximum(np.maximum(lo_in[None] - pts[:, None], pts[:, None] - lo_in[None] - v), 0)
    assert np.all(np.linalg.norm(gap, axis=2).min(axis=1) <= r + 1e-12)
    k = rng.integers(0, len(lo_out), 20000)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    near = lo_out[k] + v * rng.random((20000, 3)) + d * (r * rng.random(20000) ** (1 / 3))[:,
                                                                                          None]
    assert in_set(c.outer, near).all()


def test_point_triangle_distance_matches_trimesh():
    rng = np.random.default_rng(7)
    for shape in ("random", "collinear", "point", "needle"):
        tri = rng.normal(size=(3, 3))
        if shape == "collinear":
            tri[2] = tri[0] + 0.3 * (tri[1] - tri[0])
        elif shape == "point":
            tri[:] = tri[0]
        elif shape == "needle":
            tri[2] = tri[1] + 1e-7 * rng.normal(size=3)
        pts = rng.normal(size=(500, 3)) * 2
        mine = point_triangle_distance(pts, tri)
        if shape == "random":
            ref = np.linalg.norm(
                trimesh.triangles.closest_point(np.repeat(tri[None], 500, 0), pts) - pts, axis=1)
        else:  # trimesh assumes a proper triangle: the three edges are the whole set
            seg = []
            for i in range(3):
                a, b = tri[i], tri[(i + 1) % 3]
                ab = b - a
                t = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-300), 0, 1)
                seg.append(np.linalg.norm(pts - (a + t[:, None] * ab), axis=1))
            ref = np.min(seg, axis=0)
        assert np.allclose(mine, ref, atol=1e-9), shape


def _single(tri, tol, radius, roi, v=0.004, z_cut=None):
    """dilate_volume_bounds on empty bounds with one element: its C⁻ and the grid."""
    g = Grid.covering(roi, v)
    empty = np.zeros(g.shape, bool)
    full = np.ones(g.shape, bool)
    stats = {"z_cut_m": z_cut}
    b = Bounds(3, roi, GridSet(g, empty), GridSet(g, full), A, np.zeros((0, 3)), stats)
    el = SurfaceElements(np.asarray(tri, float)[None], np.array([tol]))
    return dilate_volume_bounds(b, radius, el, fill_voids=False)


def _clip_halfspace(poly: np.ndarray, z: float) -> np.ndarray:
    """Independent clip of a convex polygon to {z' ≥ z} (numpy)."""
    out = []
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        if p[2] >= z:
            out.append(p)
        if (p[2] >= z) != (q[2] >= z):
            out.append(p + (z - p[2]) / (q[2] - p[2]) * (q - p))
    return np.array(out)


@pytest.mark.parametrize("case", ["triangle", "point", "cut triangle"])
def test_element_marks_exactly_the_voxels_inside_its_dilation(case):
    rng = np.random.default_rng(8)
    roi = (-0.05, -0.05, -0.05, 0.05, 0.05, 0.05)
    tol, radius = 0.0013, 0.012
    tri = rng.uniform(-0.02, 0.02, (3, 3))
    z_cut = None
    if case == "point":
        tri[:] = tri[0]
    if case == "cut triangle":
        tri[:, 2] = [-0.02, 0.0, 0.02]
        z_cut = 0.003
    c = _single(tri, tol, radius, roi, z_cut=z_cut)
    poly = tri if z_cut is None else _clip_halfspace(tri, z_cut + tol)
    fan = np.array([[poly[0], poly[i], poly[i + 1]] for i in range(1, len(poly) - 1)])
    if len(fan) == 0:  # a point: a degenerate triangle
        fan = tri[None]
    grid = c.inner.grid
    shape = tuple(n + 1 for n in grid.shape)
    lattice = grid.origin + grid.cell * np.argwhere(np.ones(shape, bool))  # voxel corners
    if case == "point":
        dist = np.linalg.norm(lattice - tri[0], axis=1)
    else:
        dist = np.min([np.linalg.norm(trimesh.triangles.closest_point(
            np.repeat(f[None], len(lattice), 0), lattice) - lattice, axis=1) for f in fan],
            axis=0)
    near = (dist <= radius - tol).reshape(shape)
    inside = np.ones(grid.shape, bool)
    for i, j, k in itertools.product((0, 1), repeat=3):  # a voxel: all 8 corners near
        inside &= near[i:i + grid.shape[0], j:j + grid.shape[1], k:k + grid.shape[2]]
    # brute force up to the numeric margin: the same voxels
    assert int(c.inner.mask.sum()) > 0
    assert np.array_equal(c.inner.mask, well_composed(inside, grow=False)[0])
    assert c.stats["cspace"]["surface_elements"]["used"] == 1


def test_elements_that_cannot_help_are_counted():
    roi = (-0.05, -0.05, -0.05, 0.05, 0.05, 0.05)
    tri = np.array([[0.0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]])
    for tol, key in ((0.012, "skipped_tolerance_not_below_radius"),
                     (0.0095, "skipped_too_thin_for_a_voxel")):
        c = _single(tri, tol, 0.012, roi)
        assert c.stats["cspace"]["surface_elements"][key] == 1
        assert not c.inner.mask.any()
    far = tri + np.array([0.0, 0.0, 0.049])  # within w of the ROI's top: no point counts
    c = _single(far, 0.002, 0.012, roi)
    assert c.stats["cspace"]["surface_elements"]["skipped_outside_region"] == 1
    assert not c.inner.mask.any()


def test_an_element_contradicting_the_outer_bound_adds_nothing():
    # P⁺ is one corner of the ROI; an element across the middle is farther than its w from
    # P⁺ ⊇ P, so its claim is false (the data contradict the assumption there)
    roi = (-0.05, -0.05, -0.05, 0.05, 0.05, 0.05)
    g = Grid.covering(roi, 0.004)
    outer = np.zeros(g.shape, bool)
    outer[:5, :5, :5] = True
    inner = np.zeros(g.shape, bool)
    inner[1:3, 1:3, 1:3] = True
    b = Bounds(3, roi, GridSet(g, inner), GridSet(g, outer), A, np.zeros((0, 3)))
    good = np.array([[-0.045, -0.045, -0.045], [-0.035, -0.045, -0.045], [-0.045, -0.035,
                                                                           -0.045]])
    bad = np.array([[0.0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]])
    el = SurfaceElements(np.stack([good, bad]), np.array([0.001, 0.001]))
    c = dilate_volume_bounds(b, 0.012, el)
    counts = c.stats["cspace"]["surface_elements"]
    assert counts["used"] == 1 and counts["skipped_contradicting_outer_bound"] == 1
    assert (c.outer.mask | ~c.inner.mask).all()
    alone = dilate_volume_bounds(b, 0.012, SurfaceElements(good[None], np.array([0.001])))
    assert np.array_equal(c.inner.mask, alone.inner.mask)


@pytest.mark.parametrize("pattern", ["uniform", "checkerboard", "near"])
def test_sound_against_the_truth(pattern):
    rng = np.random.default_rng({"uniform": 10, "checkerboard": 11, "near": 12}[pattern])
    b = carve(ring(SCENE, 4, rng, pattern), ROI)
    c = dilate_volume_bounds(b, R, b.surface)
    cs = c.stats["cspace"]
    assert cs["inner_voxels_added_by_surface"] > 1000  # the barriers are what C⁻ is made of
    pts = voxel_points(c.inner, rng)
    assert np.all(capsule_distance(pts, SCENE) <= R + 1e-9)
    near = near_truth(SCENE, rng, 60000, R)
    assert in_set(c.outer, near).all()
    assert (c.outer.mask | ~c.inner.mask).all()
    assert c.roi == tuple(x - R for x in ROI[:3]) + tuple(x + R for x in ROI[3:])


def test_height_cut_through_the_object():
    # an upright capsule cut at mid height: the bounds describe the part above the cut
    caps = capsules_3d([(0.0, 0.0, -0.05, 0.0, 0.0, 0.05, 0.025)])
    z_cut = 0.0
    rng = np.random.default_rng(13)
    b = carve(ring(caps, 4, rng, "uniform", target=(0, 0, 0)), (-0.06, -0.06, -0.09, 0.06,
                                                                0.06, 0.09), z_cut=z_cut)
    c = dilate_volume_bounds(b, R, b.surface)

    def dist_cut(p):  # exact distance to capsule ∩ {z ≥ 0}
        radial = np.maximum(np.linalg.norm(p[:, :2], axis=1) - 0.025, 0)
        below = np.hypot(z_cut - p[:, 2], radial)
        return np.where(p[:, 2] >= z_cut, capsule_distance(p, caps), below)

    pts = voxel_points(c.inner, rng)
    assert len(pts) and np.all(dist_cut(pts) <= R + 1e-9)
    assert c.stats["cspace"]["inner_voxels_added_by_surface"] > 0
    # the part below the cut was seen too, and gave no C⁻: nothing below z_cut − r
    g = c.inner.grid
    z_top = g.origin[2] + g.cell * (np.argwhere(c.inner.mask)[:, 2] + 1)
    assert z_top.min() > z_cut - R
    near = near_truth(caps, rng, 40000, R)
    near = near[near[:, 2] >= z_cut]  # within r of the cut part
    assert in_set(c.outer, near).all()


def test_bad_radius_is_refused():
    rng = np.random.default_rng(14)
    b = carve(ring(SCENE, 1, rng, size=(32, 24)), ROI)
    for bad in (-0.001, math.nan, math.inf, 1.0, "1"):
        with pytest.raises(InvalidInput, match="finger radius"):
            dilate_volume_bounds(b, bad)
    with pytest.raises(InvalidInput, match="3D"):
        dilate_volume_bounds(dataclasses.replace(b, dimension=2), R)
    assert dilate_volume_bounds(b, 0.0).inner.measure == b.inner.measure


def _sample_assumptions(gen: dict) -> SensorAssumptions:
    """The assumptions a sample log declares (as ``run`` reads them)."""
    d = gen["assumptions"]
    return SensorAssumptions(range_noise=d["range_noise_bound_m"] + d["surface_tolerance_m"],
                             min_thickness=d["min_wall_thickness_m"],
                             min_feature_radius=d["min_feature_radius_m"],
                             pose_error_translation=d["pose_error_translation_m"],
                             pose_error_rotation=d["pose_error_rotation_rad"])


def test_sample_depth_mug_with_ten_millimetre_fingers():
    with open_range_log(SAMPLE / "mug_depth16_ring6_table.mcap", None, None) as src:
        gen = json.loads(src.report.ground_truth["generation.json"])
        truth = trimesh.load(io.BytesIO(src.report.ground_truth["ground_truth.ply"]),
                             file_type="ply")
        a = _sample_assumptions(gen)
        z_cut = gen["support_plane_z_m"]
        carver = VolumeCarver(src.report.scene.roi, a, z_cut=z_cut, surface_reach=R)
        for record in src.records():
            carver.add(record)
    b = carver.bounds()
    c = dilate_volume_bounds(b, R, b.surface)
    cs = c.stats["cspace"]
    # measured: P⁻ 0 cm³, C⁻ 310 cm³ (P⁺ 1,066 cm³, C⁺ 2,479 cm³); 67,275 elements, all used
    assert b.inner.measure < 1e-6
    assert c.inner.measure > 200e-6 and cs["inner_voxels_added_by_surface"] > 3000
    assert cs["surface_elements"]["used"] > 0.9 * cs["surface_elements"]["given"]
    # C⁻ within r of the true mug (open3d distances; the mesh is within its tolerance of the
    # ideal shape, open3d works in float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(np.asarray(truth.vertices, dtype=np.float32)),
                        o3c.Tensor(np.asarray(truth.faces, dtype=np.uint32)))
    pts = voxel_points(c.inner, np.random.default_rng(15), per=1).astype(np.float32)
    dist = scene.compute_signed_distance(o3c.Tensor(pts)).numpy()
    slack = gen["assumptions"]["surface_tolerance_m"] + 1e-6
    assert np.all(dist <= R + slack), float(dist.max())


def test_a_void_open_through_an_edge_is_not_filled():
    """A hollow cube whose void reaches the outside only through one edge (the shell's edge
    column is missing, its two face neighbours are not): a finger passes there, so the
    void is free space. With 6-connected free space it was filled as closed."""
    g = Grid.covering((0, 0, 0, 0.1, 0.1, 0.1), 0.01)
    inner = np.zeros(g.shape, bool)
    inner[2:8, 2:8, 2:8] = True
    inner[3:7, 3:7, 3:7] = False  # the void
    inner[7, 7, 3:7] = False  # the void's corner column (6, 6, z) meets (7, 7, z) by an edge
    b = Bounds(3, (0, 0, 0, 0.1, 0.1, 0.1), GridSet(g, inner), GridSet(g, inner.copy()),
               SensorAssumptions(voxel_size=0.01), np.zeros((0, 3)))
    c = dilate_volume_bounds(b, 0.002)  # under a voxel: C⁻ is P⁻'s voxels
    pad = round((g.origin[0] - c.inner.grid.origin[0]) / 0.01)
    void = c.inner.mask[pad + 3: pad + 7, pad + 3: pad + 7, pad + 3: pad + 7]
    assert not void.any()
    closed = inner.copy()
    closed[7, 7, 3:7] = True
    c = dilate_volume_bounds(Bounds(3, b.roi, GridSet(g, closed), GridSet(g, closed.copy()),
                                    b.assumptions, b.points), 0.002)
    assert c.inner.mask[pad + 3: pad + 7, pad + 3: pad + 7, pad + 3: pad + 7].all()
