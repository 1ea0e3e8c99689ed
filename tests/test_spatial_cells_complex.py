"""The 3D cell complex meets the solver's contract, checked independently of how it is built.

Volumes against manifold3d, labels and the partition against random points,
facet completeness against points just across each cell face, and analytic
cell counts where the optimum is known.
"""

from __future__ import annotations

import numpy as np
import pytest
from meshes3d import box_mesh, dumbbell, hulls_union, in_any, mug, torus
from scipy.spatial import ConvexHull, HalfspaceIntersection

from scan2cage.cells.spatial import REL_TOL, build_spatial_complex, shared_facets
from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope
from scan2cage.geometry.simplify import family_from_meshes


def _box(lo, hi) -> ConvexPolytope:
    return ConvexPolytope.from_points(np.asarray(box_mesh(lo, hi).vertices))


def _dumbbell_boxes(grow: float = 0.0) -> tuple[ConvexPolytope, ...]:
    g = grow
    return (_box([-2 - g, -0.5 - g, -0.5 - g], [-1 + g, 0.5 + g, 0.5 + g]),
            _box([1 - g, -0.5 - g, -0.5 - g], [2 + g, 0.5 + g, 0.5 + g]),
            _box([-1.5, -0.15 - g, -0.15 - g], [1.5, 0.15 + g, 0.15 + g]))


@pytest.fixture(scope="module")
def complexes():
    exact = _dumbbell_boxes()
    layered = ShapeFamily(3, exact, _dumbbell_boxes(0.02))
    meshes = {name: family_from_meshes(make()) for name, make in
              (("dumbbell", dumbbell), ("torus", torus), ("mug", mug))}
    families = {"boxes": ShapeFamily(3, exact, exact), "layered boxes": layered, **meshes}
    return {name: (family, build_spatial_complex(family)) for name, family in families.items()}


NAMES = ["boxes", "layered boxes", "dumbbell", "torus", "mug"]


@pytest.mark.parametrize("name", NAMES)
def test_contract_and_volume(complexes, name):
    family, cx = complexes[name]
    cx.validate()
    box_volume = float(np.prod(cx.box[1] - cx.box[0]))
    free = box_volume - hulls_union(family.inner).volume()
    assert sum(c.volume() for c in cx.cells) == pytest.approx(free, rel=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_cells_are_convex_polytopes(complexes, name):
    _, cx = complexes[name]
    # the builder's own tolerance: relative to the box (cx.scale is P⁺'s size since the
    # solver's tolerances follow the scene, not the margin)
    tol = REL_TOL * float(np.max(cx.box[1] - cx.box[0]))
    for cell in cx.cells:
        assert (cell.vertices @ cell.A.T <= cell.b + tol).all()
        assert np.allclose(np.linalg.norm(cell.A, axis=1), 1)
        on = np.abs(cell.vertices @ cell.A.T - cell.b) <= tol
        assert (on.sum(axis=0) >= 3).all()  # every plane is a facet
        assert all(np.linalg.matrix_rank(cell.A[row]) == 3 for row in on)  # all are corners
        # the vertices and the inequalities describe the same polytope
        # (up to moving its facets by the tolerance)
        halfspaces = HalfspaceIntersection(np.c_[cell.A, -cell.b], cell.vertices.mean(axis=0))
        hull = ConvexHull(cell.vertices)
        assert ConvexHull(halfspaces.intersections).volume == pytest.approx(
            hull.volume, abs=2 * tol * hull.area)


@pytest.mark.parametrize("name", NAMES)
def test_points_fall_in_one_cell_or_in_p_minus_and_labels_agree(complexes, name):
    family, cx = complexes[name]
    rng = np.random.default_rng(5)
    pts = rng.uniform(cx.box[0], cx.box[1], size=(20000, 3))
    strict = -1e-7 * cx.scale
    owners = np.array([c.contains(pts, strict) for c in cx.cells])  # (cells, points)
    assert (owners.sum(axis=0) <= 1).all()
    loose = np.array([c.contains(pts, -strict) for c in cx.cells]).any(axis=0)
    in_inner = in_any(family.inner, pts, -strict)
    assert (loose | in_inner).all()  # the cells cover the box minus P⁻
    hit = owners.any(axis=0)
    label = cx.inside_outer[owners.argmax(axis=0)[hit]]
    assert (label == in_any(family.outer, pts[hit])).all()
    # and inside every cell, including thin ones: points towards its centroid
    for cell, inside in zip(cx.cells, cx.inside_outer, strict=True):
        w = rng.dirichlet(np.ones(len(cell.vertices)), size=20)
        probe = 0.5 * (w @ cell.vertices) + 0.5 * cell.vertices.mean(axis=0)
        assert (in_any(family.outer, probe) == inside).all()
        assert not in_any(family.inner, probe, -1e-9 * cx.scale).any()


@pytest.mark.parametrize("name", NAMES)
def test_every_positive_area_contact_is_a_listed_shared_facet(complexes, name):
    _, cx = complexes[name]
    rng = np.random.default_rng(6)
    tol, step = 1e-7 * cx.scale, 1e-9 * cx.scale
    listed = {tuple(p) for p in cx.facet_cells.tolist()}
    for verts in cx.facet_vertices:
        area = np.linalg.norm(np.cross(verts - verts[0], np.roll(verts, -1, 0) - verts[0])
                              .sum(axis=0)) / 2
        assert area > 0
        normal = np.linalg.svd(verts - verts.mean(axis=0))[2][2]
        assert np.abs((verts - verts.mean(axis=0)) @ normal).max() < tol  # planar
    for i, cell in enumerate(cx.cells):
        probes = []
        for k in range(len(cell.b)):
            face = cell.vertices[np.abs(cell.vertices @ cell.A[k] - cell.b[k]) <= tol]
            w = rng.dirichlet(np.ones(len(face)), size=8)
            probes.append(0.7 * (w @ face) + 0.3 * face.mean(axis=0) + step * cell.A[k])
        probes = np.vstack(probes)  # just across each face of cell i
        for j, other in enumerate(cx.cells):
            if j != i and other.contains(probes).any():
                pair = (min(i, j), max(i, j))
                assert pair in listed, f"cells {pair} touch in a face but share no facet"


def test_a_sliver_cell_a_few_tolerances_wide_shares_its_facets():
    # BSP cells are only kept thicker than the tolerance (1e-9 here): a triangular prism
    # 3e-9 wide between two boxes touches both in a triangle of positive area
    # (the mug's complex has such a cell); missing it drops escape edges
    tri = np.array([[0.5, 0.5], [0.6, 0.5], [0.6, 0.5 + 3e-9]])
    sliver = ConvexPolytope.from_points(np.array([[x, y, z] for x, y in tri for z in (1.0, 1.1)]))
    cells = [ConvexPolytope.box([0, 0, 0], [1, 1, 1]), sliver,
             ConvexPolytope.box([0, 0, 1.1], [1, 1, 2])]
    pairs, polygons = shared_facets(cells, 1e-9)
    assert pairs.tolist() == [[0, 1], [1, 2]]
    for (a, b), ring in zip(pairs, polygons, strict=True):  # inside both closed cells
        for c in (cells[a], cells[b]):
            assert (ring @ c.A.T - c.b).max() <= 1e-15


def test_box_minus_one_cube_is_six_slabs():
    cube = (_box([0, 0, 0], [1, 1, 1]),)
    cx = build_spatial_complex(ShapeFamily(3, cube, cube))
    cx.validate()
    assert cx.n_cells == 6 and not cx.inside_outer.any()
    assert cx.n_facets == 12  # each slab meets the four slabs across its edges


def test_exact_dumbbell_has_the_fewest_cells(complexes):
    # outside three boxes: two end slabs, four around the heads, four around the bar
    _, cx = complexes["boxes"]
    assert cx.n_cells == 10 and not cx.inside_outer.any()


def test_merging_reduces_cells_and_keeps_volume(complexes):
    family, merged = complexes["torus"]
    raw = build_spatial_complex(family, merge=False)
    assert merged.n_cells < raw.n_cells
    # a merge keeps the union to rounding (its test allows 10 × tol: here tol ≈ 3e-9, and
    # the largest change one merge made was 1.5e-11 of a cell of 2.8e-3)
    assert sum(c.volume() for c in merged.cells) == pytest.approx(
        sum(c.volume() for c in raw.cells), rel=1e-10)
    assert merged.inside_outer.sum() < raw.inside_outer.sum()


@pytest.mark.parametrize("offset", [1e-13, 1e-10, 1e-7, 1e-4])
def test_nearly_coplanar_facets(offset):
    # two cubes whose faces almost line up: no sliver thinner than the tolerance
    inner = (_box([0, 0, 0], [1, 1, 1]), _box([1 + offset, offset, 0], [2, 1, 1 - offset]))
    outer = (_box([-offset, -offset, -offset], [2 + offset, 1 + offset, 1 + offset]),)
    cx = build_spatial_complex(ShapeFamily(3, inner, outer))
    cx.validate()
    free = np.prod(cx.box[1] - cx.box[0]) - hulls_union(inner).volume()
    assert sum(c.volume() for c in cx.cells) == pytest.approx(free, rel=1e-9)
    for cell in cx.cells:
        width = min((cell.b[k] - cell.vertices @ cell.A[k]).max() for k in range(len(cell.b)))
        assert width > 1e-9 * cx.scale


def test_a_planar_family_is_refused():
    square = (ConvexPolytope.from_points(np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])),)
    with pytest.raises(InvalidGeometry, match="3D family"):
        build_spatial_complex(ShapeFamily(2, square, square))
