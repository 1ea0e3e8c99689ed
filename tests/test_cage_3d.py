"""3D caging sets: the solver on hand-built polyhedral families (no CoACD time).

Facts checked, each with a geometric reason:

* two point fingers never cage a convex polyhedron (they close in on it and
  slide off), nor the bar of a 3D dumbbell (unlike 2D, the pair slides off
  the bar sideways);
* three fingers cannot cage a square bar (three fingers cannot cage a square
  even in the plane), but they do cage a triangular-prism bar between large
  heads; with large heads the cage is the cross-section's planar cage;
* with triangular heads of circumradius H (same orientation as the bar's
  triangle of circumradius r) the fingers slide off over a head once they
  span its medial triangle, of dispersion (3H/2)²: the margin shrinks as the
  heads shrink, to nothing when H = r;
* the randomised escape search (tests/escape.py) never escapes below d* and
  escapes just above it;
* the fast solver equals the paper transcribed plainly (cage/reference.py)
  for two fingers.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from escape import escapes
from shapely.geometry import Polygon
from shapely.geometry import box as planar_box

from scan2cage.api import cage as cage_planar
from scan2cage.api import family_from_polygons
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.reference import reference_dstar
from scan2cage.cage.solver import solve
from scan2cage.cells.spatial import build_spatial_complex
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope

BAR = 0.2  # circumradius of the triangular bar, or half side of the square bar


def _box(lo, hi) -> ConvexPolytope:
    return ConvexPolytope.from_points(np.array([[x, y, z] for x in (lo[0], hi[0])
                                                for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                                               dtype=float))


def _triangle(r: float) -> np.ndarray:
    """Equilateral triangle of circumradius r in the (y, z) plane, a vertex up."""
    angles = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    return np.c_[r * np.cos(angles), r * np.sin(angles)]


def _prism(r: float, x0: float, x1: float) -> ConvexPolytope:
    return ConvexPolytope.from_points(np.array([[x, *p] for x in (x0, x1) for p in _triangle(r)]))


def _square_bar(h: float, x0: float, x1: float) -> ConvexPolytope:
    return _box([x0, -h, -h], [x1, h, h])


def _dumbbell(head: float, bar: float, *, triangular_heads: bool = True,
              triangular_bar: bool = True) -> tuple[ConvexPolytope, ...]:
    """Heads over x ∈ [−2, −1] and [1, 2], a bar over [−1.5, 1.5] (into the heads)."""
    def make_head(x0, x1):
        return _prism(head, x0, x1) if triangular_heads else _box([x0, -head, -head],
                                                                  [x1, head, head])
    bar_piece = _prism(bar, -1.5, 1.5) if triangular_bar else _square_bar(bar, -1.5, 1.5)
    return make_head(-2, -1), make_head(1, 2), bar_piece


def _exact(pieces) -> ShapeFamily:
    return ShapeFamily(3, pieces, pieces)


def _solve(family: ShapeFamily, fingers: int):
    return solve(build_spatial_complex(family), make_dispersion("pairwise", fingers))


@pytest.mark.parametrize("seed", range(6))
def test_two_fingers_never_cage_a_random_convex_polyhedron(seed):
    rng = np.random.default_rng(seed)
    hull = (ConvexPolytope.from_points(rng.normal(size=(12, 3)) * rng.uniform(0.2, 2.0, 3)),)
    result = _solve(_exact(hull), 2)
    assert result.caging_sets == ()
    assert np.isfinite(result.dstar).all()  # every pair of cells can escape


@pytest.mark.parametrize("triangular_bar", [False, True], ids=["square bar", "triangular bar"])
def test_two_fingers_do_not_cage_the_bar_of_a_dumbbell(triangular_bar):
    # in 2D two fingers across the bar cage the dumbbell (d* = H²); in 3D they slide off
    pieces = _dumbbell(0.5, 0.15, triangular_heads=False, triangular_bar=triangular_bar)
    assert _solve(_exact(pieces), 2).caging_sets == ()


def test_three_fingers_cannot_cage_a_square_bar():
    pieces = _dumbbell(0.5, 0.15, triangular_heads=False, triangular_bar=False)
    assert _solve(_exact(pieces), 3).caging_sets == ()
    # the reason: the cross-section is a square, which three fingers do not cage in the plane
    square = family_from_polygons(planar_box(-0.15, -0.15, 0.15, 0.15))
    assert cage_planar(square, 3).caging_sets == ()


@pytest.mark.parametrize("triangular_heads", [True, False], ids=["triangle heads", "box heads"])
def test_three_fingers_cage_a_triangular_bar_between_large_heads(triangular_heads):
    result = _solve(_exact(_dumbbell(0.6, BAR, triangular_heads=triangular_heads)), 3)
    assert len(result.caging_sets) >= 1
    best = result.caging_sets[0]
    # the least-dispersion ring: one finger on the middle of each face of the bar
    assert best.min_dispersion == pytest.approx((1.5 * BAR) ** 2, rel=1e-9)
    x = best.representative
    assert np.allclose(x.mean(axis=0)[1:], 0, atol=1e-9)  # centred on the bar's axis
    assert np.allclose(np.sort(np.linalg.norm(x[:, 1:], axis=1)), BAR / 2, rtol=1e-9)
    # heads this large never limit: the cage is the cross-section's planar cage
    planar = cage_planar(family_from_polygons(Polygon(_triangle(BAR))), 3).caging_sets[0]
    assert best.max_dispersion == pytest.approx(planar.max_dispersion, rel=1e-9)
    assert best.margin > 0.5 * best.min_dispersion


def test_margin_shrinks_as_the_heads_shrink_to_the_bar():
    heads = [0.6, 0.25, 0.24, 0.23, 0.22, 0.21, 0.205]
    margins, dstars = [], []
    for head in heads:
        sets = _solve(_exact(_dumbbell(head, BAR)), 3).caging_sets
        assert sets, f"heads of circumradius {head} no longer caged"
        margins.append(sets[0].margin)
        dstars.append(sets[0].max_dispersion)
        # spanning the head's medial triangle the fingers slide off over it: an escape at
        # (3H/2)², so a sound d* is never above it; below 0.25 it is also the answer
        assert sets[0].max_dispersion <= (1.5 * head) ** 2 * (1 + 1e-9)
        if head <= 0.25:
            assert sets[0].max_dispersion == pytest.approx((1.5 * head) ** 2, rel=1e-9)
    assert all(a > b for a, b in itertools.pairwise(margins))
    assert margins[-1] > 0
    # heads the bar's size: a straight bar, nothing holds the ring
    assert _solve(_exact(_dumbbell(BAR, BAR)), 3).caging_sets == ()


ESCAPE_CASES = {
    # name: (P⁻, P⁺ or None, whether d* is tight, so the search must escape just above)
    "narrow heads": (_dumbbell(0.23, BAR), None, True),
    "narrower heads": (_dumbbell(0.21, BAR), None, True),
    "uncertain heads and bar": (_dumbbell(0.23, BAR), _dumbbell(0.25, 0.21), True),
    "large box heads": (_dumbbell(0.6, BAR, triangular_heads=False), None, False),
}


@pytest.mark.parametrize("name", sorted(ESCAPE_CASES))
def test_no_escape_below_dstar_and_an_escape_just_above(name):
    inner, outer, tight = ESCAPE_CASES[name]
    family = ShapeFamily(3, inner, outer or inner)
    result = _solve(family, 3)
    assert result.caging_sets
    s = result.caging_sets[0]
    below = s.max_dispersion - 0.02 * s.margin
    for seed in range(3):
        for obstacle in (family.inner, family.outer):  # P⁻ and the largest shape P⁺
            assert not escapes(s.representative, below, list(obstacle), result.box,
                               result.dispersion, seed, slide=True)
    if tight:
        # the heads limit and d* = (3H/2)² is exact: the way out over a head is found
        above = s.max_dispersion + 0.05 * s.margin
        assert escapes(s.representative, above, list(family.inner), result.box,
                       result.dispersion, seed=0, slide=True)


def test_two_fingers_equal_the_plain_reference_in_3d():
    cx = build_spatial_complex(_exact(_dumbbell(0.5, 0.15, triangular_heads=False,
                                                triangular_bar=False)))
    result = solve(cx, make_dispersion("pairwise", 2))
    ref, stats = reference_dstar(cx, make_dispersion("pairwise", 2))
    assert stats["vertices"] == cx.n_cells**2
    tol = 10 * result.tolerance
    for v, d_ref in ref.items():
        d = result.dstar[result._vertex_index(tuple(sorted(v)))]
        assert d <= d_ref + tol  # never above: sound
        assert d == pytest.approx(d_ref, rel=1e-6, abs=tol)


def test_stats_say_what_was_pruned_and_why():
    cx = build_spatial_complex(_exact(_dumbbell(0.23, BAR)))
    free = solve(cx, make_dispersion("pairwise", 3))
    capped = solve(cx, make_dispersion("pairwise", 3), ceiling=0.2)
    for result in (free, capped):
        s, pruned = result.stats, result.stats["pruned"]
        assert pruned["vertices"]["symmetry"] == cx.n_cells**3 - s["vertices_total"]
        assert pruned["vertices"]["ceiling"] == s["vertices_pruned_by_ceiling"]
        # every built vertex is caging or ruled out for exactly one reason
        assert sum(pruned["not_caging"].values()) + s["caging_vertices"] == s["vertices"]
        assert pruned["not_caging"]["escapes_at_zero"] >= cx.n_cells  # the collapsed ones
        assert pruned["edges"]["ceiling"] <= pruned["edges"]["lower_bound"]
    assert free.stats["pruned"]["vertices"]["ceiling"] == 0
    assert free.stats["pruned"]["edges"]["pruned_target"] == 0
    assert capped.stats["pruned"]["vertices"]["ceiling"] > 0
    assert capped.stats["pruned"]["edges"]["pruned_target"] > 0
    # a ceiling above d* changes no caging set
    assert [(c.max_dispersion, c.vertices) for c in capped.caging_sets] == \
        [(c.max_dispersion, c.vertices) for c in free.caging_sets]
