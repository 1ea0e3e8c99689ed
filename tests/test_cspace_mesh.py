"""Convex pieces grown by a finger radius: inner ⊆ piece ⊕ B(r) ⊆ outer, and a 3D cage.

* inner pieces: every vertex within r of the piece (trimesh's point–triangle distances;
  exact for convex sets, since P ⊕ B(r) is convex);
* outer pieces: points of piece ⊕ B(r) — piece points plus r in random directions, and
  boundary points v + r·u with v the piece's support point along u — all inside;
* the gaps they report against independent estimates, the facet cap;
* three fingers around a dilated triangular bar between large heads: the 3D answer is the
  planar answer of the dilated cross-sections (an independent planar solve), between the
  point-finger value and the exact rounded triangle's.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon
from shapely.geometry import box as planar_box

from scan2cage.api import cage as cage_planar
from scan2cage.api import family_from_polygons
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.solver import solve
from scan2cage.cells.spatial import build_spatial_complex
from scan2cage.errors import InvalidInput
from scan2cage.geometry.cspace_mesh import dilate_family, dilate_piece
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope


def _box(lo, hi) -> ConvexPolytope:
    return ConvexPolytope.from_points(np.array([[x, y, z] for x in (lo[0], hi[0])
                                                for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                                               dtype=float))


def _triangle(r: float) -> np.ndarray:
    angles = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    return np.c_[r * np.cos(angles), r * np.sin(angles)]


def _prism(r: float, x0: float, x1: float) -> ConvexPolytope:
    return ConvexPolytope.from_points(np.array([[x, *p] for x in (x0, x1) for p in _triangle(r)]))


def _pieces(seed: int) -> list[ConvexPolytope]:
    rng = np.random.default_rng(seed)
    return [ConvexPolytope.from_points(rng.normal(size=(int(rng.integers(5, 30)), 3))
                                       * rng.uniform(0.05, 1.0, 3)),
            _box([0, 0, 0], rng.uniform(0.01, 1.0, 3)),
            _prism(float(rng.uniform(0.05, 0.5)), 0.0, float(rng.uniform(0.01, 2.0)))]


def _distance_to(piece: ConvexPolytope, points: np.ndarray) -> np.ndarray:
    """Distance from points to the convex piece (0 inside), with trimesh."""
    hull = trimesh.convex.convex_hull(piece.vertices)
    _, dist, _ = trimesh.proximity.closest_point(hull, points)
    return np.where(piece.contains(points), 0.0, dist)


def _dilation_points(piece: ConvexPolytope, r: float, rng, n: int = 4000) -> np.ndarray:
    """Points of piece ⊕ B(r): inside points moved up to r, and boundary support points."""
    v = piece.vertices
    lam = rng.dirichlet(np.ones(len(v)) * 0.3, n)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    inside = lam @ v + u * r * rng.random(n)[:, None] ** (1 / 3)
    support = v[np.argmax(u @ v.T, axis=1)] + r * u  # on the boundary of piece ⊕ B(r)
    return np.vstack([inside, support])


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("cap", [6, 12, 32])
def test_inner_inside_and_outer_around_the_dilation(seed, cap):
    rng = np.random.default_rng(100 + seed)
    for piece in _pieces(seed):
        size = float(np.ptp(piece.vertices, axis=0).max())
        r = float(rng.choice([0.01, 0.1, 0.5])) * size
        d = dilate_piece(piece, r, max_facets=cap)
        assert len(d.inner.A) <= max(cap, len(piece.A)) and len(d.outer.A) <= max(
            cap, len(piece.A))
        # inscribed: every vertex within r of the piece (exact for convex sets)
        assert np.all(_distance_to(piece, d.inner.vertices) <= r * (1 + 1e-9))
        assert np.all(d.inner.contains(piece.vertices, tol=1e-9 * size))  # and around P
        # circumscribed: every point of piece ⊕ B(r) inside
        assert np.all(d.outer.contains(_dilation_points(piece, r, rng)))
        # the outer gap is exact: its farthest vertex
        far = _distance_to(piece, d.outer.vertices).max() - r
        assert far / r == pytest.approx(d.outer_gap, abs=1e-6)
        # the inner gap is an estimate of max_u h_{P⊕B(r)}(u) − h_inner(u): other
        # directions find nothing much larger
        u = rng.normal(size=(20000, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        gap = np.max((piece.vertices @ u.T).max(0) + r - (d.inner.vertices @ u.T).max(0))
        assert gap / r <= d.inner_gap + 0.02


def test_more_facets_never_loosen_the_outer_piece():
    piece = _pieces(3)[0]
    gaps = [dilate_piece(piece, 0.1, max_facets=cap, tolerance=0.01).outer_gap
            for cap in (6, 12, 20, 32, 48)]
    assert all(a >= b - 1e-12 for a, b in itertools.pairwise(gaps))
    assert gaps[-1] < 0.5 * gaps[0]
    box = _box([0, 0, 0], [1, 0.5, 0.3])
    d = dilate_piece(box, 0.1)
    assert d.outer_gap < 0.15 and d.inner_gap < 0.15  # 32 facets: ~0.13 r and ~0.11 r


def test_family_notes_and_bad_input():
    inner = (_box([0, 0, 0], [1, 1, 1]),)
    outer = (_box([-0.1, -0.1, -0.1], [1.1, 1.1, 1.1]), _box([1, 0, 0], [1.5, 0.2, 0.2]))
    fam = ShapeFamily(3, inner, outer, notes={"inner": {"pieces": 1}})
    d = dilate_family(fam, 0.05, max_facets=20)
    note = d.notes["finger_radius"]
    assert note["radius"] == 0.05 and note["max_facets"] == 20
    assert note["inner"]["pieces"] == 1 and note["outer"]["pieces"] == 2
    assert note["outer"]["facets_max"] <= 20 and d.notes["inner"] == {"pieces": 1}
    assert len(d.inner) == 1 and len(d.outer) == 2 and not d.exact
    exact = ShapeFamily(3, inner, inner)
    assert dilate_family(exact, 0.0) is exact
    for bad in (-0.1, float("nan"), 5.0):
        with pytest.raises(InvalidInput, match="finger radius"):
            dilate_family(exact, bad)
    with pytest.raises(InvalidInput, match="max_facets"):
        dilate_family(exact, 0.1, max_facets=4)
    with pytest.raises(InvalidInput, match="3D"):
        dilate_family(family_from_polygons(planar_box(0, 0, 1, 1)), 0.1)


def _section(p: ConvexPolytope) -> Polygon:
    """The polytope's section at x = 0, {(y, z) : A[:, 1:]·(y, z) ≤ b}, by halfplane clipping."""
    poly = planar_box(-10, -10, 10, 10)
    for a, b in zip(p.A, p.b, strict=True):
        n = a[1:]
        if np.linalg.norm(n) < 1e-12:
            continue
        base = n * b / (n @ n)
        t = np.array([-n[1], n[0]]) * 100
        back = base - n / np.linalg.norm(n) * 100
        poly = poly.intersection(Polygon([base + t, base - t, back - t, back + t]))
    return poly


def test_three_fingers_around_a_dilated_triangular_bar():
    # large box heads never limit, so the 3D cage is the planar cage of the cross-sections
    bar_r, r = 0.2, 0.05
    heads = [dilate_piece(_box([x0, -0.6, -0.6], [x0 + 1, 0.6, 0.6]), r, max_facets=6)
             for x0 in (-2.0, 1.0)]
    bar = dilate_piece(_prism(bar_r, -1.5, 1.5), r, max_facets=8)
    fam = ShapeFamily(3, tuple(p.inner for p in (*heads, bar)),
                      tuple(p.outer for p in (*heads, bar)))
    sets = solve(build_spatial_complex(fam), make_dispersion("pairwise", 3)).caging_sets
    assert sets
    d3 = sets[0].max_dispersion
    planar = cage_planar(family_from_polygons(_section(bar.inner), _section(bar.outer)), 3)
    assert d3 == pytest.approx(planar.caging_sets[0].max_dispersion, rel=1e-6)
    # sound: no more than the exact rounded triangle's d*, which lies between that of its
    # inscribed and its circumscribed polygons (Lemma 1); more than the point fingers'
    triangle = Polygon(_triangle(bar_r))

    def planar_dstar(shape) -> float:
        return cage_planar(family_from_polygons(shape), 3).caging_sets[0].max_dispersion

    point = planar_dstar(triangle)
    below = planar_dstar(triangle.buffer(r, quad_segs=4))
    above = planar_dstar(triangle.buffer(r / np.cos(np.pi / 16), quad_segs=4))
    assert point < d3 <= above * (1 + 1e-6)
    # measured: 0.216 between 0.144 (point fingers) and 0.2675–0.2704 (exact)
    assert d3 > point + 0.5 * (below - point)
