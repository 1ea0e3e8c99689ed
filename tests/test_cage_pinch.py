"""Pinches: free cells meeting only where obstacle pieces touch at a corner or an edge.

A finger may pass through such a contact (touching the object is allowed), so the
roadmap must cross it (cage/contacts.py). Checked against the paper's algorithm
transcribed plainly with every intersecting pair of vertices as an edge
(``reference_dstar(all_edges=True)``), which needs no notion of pinches.
"""

import itertools

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, box

from scan2cage.api import build_complex, family_from_polygons
from scan2cage.cage.contacts import CONTACT_REL_TOL, _PaddedCells, pinch_contacts
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.reference import reference_dstar
from scan2cage.cage.solver import solve
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope


def _cuboid(lo, size=(1.0, 1.0, 1.0)) -> ConvexPolytope:
    corners = np.array(list(itertools.product((0, 1), repeat=3)), dtype=float)
    return ConvexPolytope.from_points(np.asarray(lo, float) + corners * np.asarray(size))


def _contact_points(p, q, tol):
    return _PaddedCells((p, q)).contact_points([(0, 1)], tol)[0]


def _assert_equals_reference(cx, fingers):
    cm = solve(cx, make_dispersion("pairwise", fingers))
    ref, _ = reference_dstar(cx, make_dispersion("pairwise", fingers), all_edges=True)
    for v, d_ref in ref.items():
        d = cm.dstar[cm._vertex_index(tuple(sorted(v)))]
        assert d <= d_ref * (1 + 1e-7) + 1e-9, (v, d, d_ref)  # never above: sound
        assert d == pytest.approx(d_ref, rel=1e-6, abs=1e-9), v
    return cm


SQUARES = shapely.union_all([box(0, 0, 1, 1), box(1, 1, 2, 2)])


@pytest.mark.parametrize("fingers", [2, 3])
def test_squares_touching_at_a_corner_match_the_reference(fingers):
    """Without the contact as a crossing, φ = 2 claimed 1 caging set and φ = 3 claimed 2
    (d* = 2): fingers on either side of the corner meet at it and leave together."""
    cx = build_complex(family_from_polygons(SQUARES))
    cm = _assert_equals_reference(cx, fingers)
    assert cm.stats["pinch_contacts"] == 1
    assert len(cm.caging_sets) == 0


def test_the_corner_contact_is_the_corner():
    cx = build_complex(family_from_polygons(SQUARES))
    (contact,) = pinch_contacts(cx)
    assert contact.vertices == pytest.approx(np.array([[1.0, 1.0]]))
    a, b = (cx.cells[i] for i in contact.cells)
    assert a.contains(contact.vertices, 1e-12).all() and b.contains(contact.vertices, 1e-12).all()


def test_contacts_surrounded_by_free_cells_add_no_crossing():
    """A triangulation has many cells meeting at a vertex; a finger goes around such a
    vertex through facets that contain it, so only real pinches get a crossing."""
    cx = build_complex(family_from_polygons(Point(0, 0).buffer(1.0, 8)))
    facets = {tuple(p) for p in cx.facet_cells.tolist()}
    tol = CONTACT_REL_TOL * float(np.max(cx.box[1] - cx.box[0]))
    touching = [(a, b) for a, b in itertools.combinations(range(cx.n_cells), 2)
                if (a, b) not in facets and len(_contact_points(cx.cells[a], cx.cells[b], tol))]
    assert touching  # cells do meet in points only ...
    assert pinch_contacts(cx) == []  # ... but never in a pinch


def test_cubes_sharing_an_edge_between_two_plates_match_the_reference():
    """Two cubes touching along an edge, closed above and below by plates, so a finger can
    go from one free quadrant to the other only through the edge (a segment contact).
    Without it this claimed a caging set."""
    pieces = (_cuboid([0, 0, 0]), _cuboid([1, 1, 0]), _cuboid([0, 0, 1], (2, 2, 0.2)),
              _cuboid([0, 0, -0.2], (2, 2, 0.2)))
    cx = build_complex(ShapeFamily(3, pieces, pieces))
    (contact,) = pinch_contacts(cx)
    span = contact.vertices[:, 2]
    assert contact.vertices[:, :2] == pytest.approx(np.ones((len(span), 2)))
    assert (span.min(), span.max()) == pytest.approx((0.0, 1.0))
    cm = _assert_equals_reference(cx, 2)
    assert len(cm.caging_sets) == 0


def test_cubes_sharing_a_corner_need_no_crossing():
    """Around a shared corner six of the eight octants are free and joined by facets."""
    pieces = (_cuboid([0, 0, 0]), _cuboid([1, 1, 1]))
    cx = build_complex(ShapeFamily(3, pieces, pieces))
    assert pinch_contacts(cx) == []


def test_edges_crossing_at_a_point_are_found():
    """Two wedges whose ridges cross touch in one point that is no vertex of either."""
    up = ConvexPolytope.from_points(np.array([[x, y, z] for x in (-1, 1)
                                              for y, z in ((-1, -1), (1, -1), (0, 0))], float))
    down = ConvexPolytope.from_points(np.array([[x, y, z] for y in (-1, 1)
                                                for x, z in ((-1, 1), (1, 1), (0, 0))], float))
    points = _contact_points(up, down, 1e-9)
    assert points == pytest.approx(np.zeros((1, 3)))
    apart = ConvexPolytope.from_points(down.vertices + np.array([0, 0, 0.01]))
    assert len(_contact_points(up, apart, 1e-9)) == 0


WALLS = [box(0, 0, 4, 1), box(0, 3, 4, 4), box(0, 1, 1, 3), box(3, 1, 4, 2), box(2, 2, 3, 3)]
"""A frame around a cavity that opens to the notch [3, 4] × [2, 3] only at the point (3, 2)."""


def test_a_hole_open_at_a_pinch_is_not_filled():
    """A finger gets into the cavity through the pinch, so it is free space, not object.
    Filled, it made this formation 'caged' (d* = 10); the escape below stays at 9.61."""
    from escape import _dispersion, _move_blocked

    walls = shapely.union_all(WALLS)
    assert len(walls.interiors) == 1  # one hole, touching the exterior ring at (3, 2)
    start = np.array([[3.0, 2.25], [-0.1, 2.25]])
    path = [start, [[3, 2.25], [0, 2.25]], [[3, 2], [0, 2]], [[3, 1], [0, 1]],
            [[2, 1], [0, 0]], [[3, 1], [3, 0]], [[3, 1], [4, 0]], [[3, 2], [4, 2]],
            [[4, 2], [4, 2]]]
    path = [np.asarray(x, dtype=float) for x in path]
    pieces = [ConvexPolytope.from_points(np.asarray(b.exterior.coords)[:-1]) for b in WALLS]
    A = np.vstack([p.A for p in pieces])
    bb = np.concatenate([p.b for p in pieces])
    off = np.cumsum([0] + [len(p.b) for p in pieces]).astype(np.int64)
    W = make_dispersion("pairwise", 2).weights
    level = _dispersion(start, W)
    for a, b in itertools.pairwise(path):
        assert not _move_blocked(a, b, A, bb, off), (a, b)  # both fingers stay outside
        assert _dispersion(b, W) <= level + 1e-12  # convex along the move: the ends suffice
    q = solve(build_complex(family_from_polygons(walls)), make_dispersion("pairwise", 2)
              ).query(start)
    assert q.valid and not q.caging and q.max_dispersion <= level


def test_the_open_cavity_matches_the_reference():
    cx = build_complex(family_from_polygons(shapely.union_all(WALLS)))
    cm = _assert_equals_reference(cx, 2)
    assert cm.stats["pinch_contacts"] >= 1
