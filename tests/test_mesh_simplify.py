"""CoACD families are sound: P⁻ pieces provably inside the mesh, P⁺ pieces cover it.

Each claim is checked twice, independently of the code's own proofs: by
manifold3d booleans (mesh minus P⁺, P⁻ minus mesh: no volume) and by dense
points with trimesh's ray test.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from meshes3d import (
    bar_between_heads,
    box_mesh,
    channel,
    dumbbell,
    hulls_union,
    in_any,
    mug,
    points_in_piece,
    points_in_solid,
    to_manifold,
    torus,
)

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.containment import (
    largest_gap,
    polyhedron_in_solid,
    solid_hull_points,
    winding_numbers,
)
from scan2cage.geometry.mesh import clean_mesh
from scan2cage.geometry.polytope import ConvexPolytope
from scan2cage.geometry.simplify import (
    SimplifyOptions,
    coacd_parts,
    family_from_meshes,
    inner_pieces,
    load_mesh_family,
    outer_pieces,
)

SHAPES = {"mug": mug, "torus": torus, "dumbbell": dumbbell, "channel": channel}


@pytest.fixture(scope="module")
def families():
    return {name: family_from_meshes(make()) for name, make in SHAPES.items()}


def _outer_covers(mesh: trimesh.Trimesh, outer, rng) -> None:
    uncovered = (to_manifold(mesh) - hulls_union(outer)).volume()
    assert uncovered <= 1e-9 * mesh.volume
    assert in_any(outer, points_in_solid(mesh, 4000, rng)).all()
    assert in_any(outer, mesh.vertices).all()  # the surface itself


def _inner_inside(mesh: trimesh.Trimesh, inner, rng) -> None:
    solid = to_manifold(mesh)
    for piece in inner:
        poking_out = (hulls_union([piece]) - solid).volume()
        assert poking_out <= 1e-12 * mesh.volume
        assert mesh.contains(points_in_piece(piece, 300, rng)).all()


@pytest.mark.parametrize("name", list(SHAPES))
def test_outer_pieces_cover_the_mesh(families, name):
    family = families[name]
    _outer_covers(family.outer_shape, family.outer, np.random.default_rng(1))


@pytest.mark.parametrize("name", list(SHAPES))
def test_inner_pieces_lie_inside_the_mesh(families, name):
    family = families[name]
    _inner_inside(family.inner_shape, family.inner, np.random.default_rng(2))


@pytest.mark.parametrize("name", list(SHAPES))
def test_notes_report_volume_given_up(families, name):
    family = families[name]
    notes, volume = family.notes, family.inner_shape.volume
    inner_volume = hulls_union(family.inner).volume()
    outer_volume = hulls_union(family.outer).volume()
    assert notes["inner"]["volume_lost"] == pytest.approx(volume - inner_volume, abs=1e-9)
    assert notes["outer"]["volume_gained"] == pytest.approx(outer_volume - volume, abs=1e-9)
    assert 0 <= notes["inner"]["fraction_lost"] < 1 and notes["outer"]["fraction_gained"] >= 0
    opts = SimplifyOptions()
    assert notes["inner"]["pieces"] == len(family.inner) <= opts.max_convex_hull
    assert max(len(p.b) for p in family.inner + family.outer) <= opts.max_facets
    assert notes["coacd"]["seconds"] > 0 and notes["exact_shape"] and not family.exact
    gap, between = largest_gap(np.asarray(family.inner_shape.triangles),
                               list(family.inner), 1e-9)
    assert notes["inner"]["largest_gap"] == gap and notes["inner"]["largest_gap_between"] == between


def test_boxes_are_nearly_exact(families):
    # the dumbbell is three boxes: the pieces should be boxes too, within the margins, and
    # the bar's piece meets the heads' (no slit at CoACD's cuts)
    notes = families["dumbbell"].notes
    assert notes["inner"]["fraction_lost"] < 1e-3 and notes["outer"]["fraction_gained"] < 2e-3
    assert notes["inner"]["largest_gap"] == 0.0
    # boxes, three or four of them: CoACD cuts a head in two for some seeds (3, 4, 3, 4
    # pieces for seeds 0-3; always 4 at resolution 1000 and 60 iterations)
    pieces = families["dumbbell"].outer
    assert all(len(p.b) == 6 for p in pieces) and len(pieces) <= 4


def test_coverage_is_repaired_when_the_parts_miss_the_mesh():
    # parts that cover nothing, half of the mesh, or a shrunken copy: P⁺ must still cover
    mesh, _ = clean_mesh(mug())
    opts = SimplifyOptions(max_facets=10)
    rng = np.random.default_rng(3)
    half = mesh.vertices[mesh.vertices[:, 0] < 0]
    for parts in ([], [half], [0.8 * mesh.vertices]):
        pieces, stats = outer_pieces(mesh, parts, opts)
        _outer_covers(mesh, tuple(pieces), rng)
        assert stats["coverage_rounds"] >= 2


def test_inner_piece_is_carved_out_of_a_hull_that_bridges_the_cavity():
    # one part: the mug's whole bounding box, mostly cavity and air
    mesh, _ = clean_mesh(mug())
    lo, hi = mesh.bounds
    corners = np.array([[(hi if (k >> i) & 1 else lo)[i] for i in range(3)] for k in range(8)])
    pieces, _ = inner_pieces(mesh, [corners], SimplifyOptions())
    assert len(pieces) == 1 and pieces[0].vertices.shape[0] >= 4
    _inner_inside(mesh, (pieces[0],), np.random.default_rng(4))


def test_containment_is_proved_not_sampled():
    # a slab across the mug's cavity: its eight corners are all in the wall, yet it is not
    # inside the mug; a slab within the floor is
    mesh, _ = clean_mesh(mug())
    tris = np.asarray(mesh.triangles)
    across = ConvexPolytope.box([-0.47, -0.02, 0.2], [0.47, 0.02, 0.22])
    assert (winding_numbers(tris, across.vertices) > 0.5).all()
    assert mesh.contains(across.vertices).all()
    assert not polyhedron_in_solid(tris, across, 1e-6)
    floor = ConvexPolytope.box([-0.3, -0.3, -0.48], [0.3, 0.3, -0.42])
    assert polyhedron_in_solid(tris, floor, 1e-6)
    in_cavity = ConvexPolytope.box([-0.1, -0.1, 0.0], [0.1, 0.1, 0.2])
    assert not polyhedron_in_solid(tris, in_cavity, 1e-6)


def test_hull_of_solid_in_a_region_is_exact():
    # unit cube ∩ [0.5, 2]³ is [0.5, 1]³: its hull from clipped triangles and inside corners
    tris = np.asarray(box_mesh([0, 0, 0], [1, 1, 1]).triangles)
    pts = solid_hull_points(tris, ConvexPolytope.box([0.5, 0.5, 0.5], [2, 2, 2]))
    hull = ConvexPolytope.from_points(pts)
    assert np.allclose(hull.vertices.min(axis=0), 0.5) and np.allclose(hull.vertices.max(axis=0), 1)
    assert len(solid_hull_points(tris, ConvexPolytope.box([2, 2, 2], [3, 3, 3]))) == 0
    # a region wholly inside contributes its own corners
    inside = solid_hull_points(tris, ConvexPolytope.box([0.2, 0.2, 0.2], [0.4, 0.4, 0.4]))
    assert len(inside) == 8


def test_two_meshes_nested_and_not(tmp_path):
    inner, outer = box_mesh([0, 0, 0], [1, 1, 1]), box_mesh([-0.2, -0.2, -0.2], [1.2, 1.2, 1.2])
    inner.export(tmp_path / "inner.ply")
    outer.export(tmp_path / "outer.stl")
    family = load_mesh_family(tmp_path / "inner.ply", tmp_path / "outer.stl", max_facets=8)
    assert family.notes["outer"]["mesh_volume"] == pytest.approx(1.4**3)
    assert not family.notes["exact_shape"]
    with pytest.raises(InvalidGeometry, match="P⁻ is not inside P⁺"):
        load_mesh_family(tmp_path / "outer.stl", tmp_path / "inner.ply")


def test_bad_options_are_rejected(tmp_path):
    box_mesh([0, 0, 0], [1, 1, 1]).export(tmp_path / "box.off")
    with pytest.raises(InvalidInput, match="unknown simplification option"):
        load_mesh_family(tmp_path / "box.off", max_hulls=3)
    with pytest.raises(InvalidInput, match="threshold"):
        SimplifyOptions(threshold=0)
    with pytest.raises(InvalidInput, match="max_facets"):
        SimplifyOptions(max_facets=4)
    with pytest.raises(InvalidInput, match="margin must be positive"):
        SimplifyOptions(margin=0)


def _prism(section: np.ndarray, x0: float, x1: float) -> np.ndarray:
    return np.array([[x, *q] for x in (x0, x1) for q in section])


def test_pieces_reach_across_cuts_far_from_the_joint():
    # parts cut 5 cm off the bar's joints to the heads (CoACD's were ~1 mm off): the head
    # parts hold a 5 cm stub of the bar, the bar part stops short. P⁻ pieces stopped at the
    # cuts would leave 5 cm slits; reaching across, the bar's piece overlaps both heads'
    mesh, _ = clean_mesh(bar_between_heads(3))
    section = mesh.vertices[np.isclose(mesh.vertices[:, 0], 0.5)][:, 1:]
    section = section[np.abs(section).max(axis=1) < 0.5]  # the bar's corners, not the head's
    heads = [np.vstack([box_mesh([x0, -0.6, -0.6], [x0 + 0.2, 0.6, 0.6]).vertices,
                        _prism(section, *stub)])
             for x0, stub in ((-0.7, (-0.5, -0.45)), (0.5, (0.45, 0.5)))]
    pieces, stats = inner_pieces(mesh, [_prism(section, -0.45, 0.45), *heads], SimplifyOptions())
    assert len(pieces) == 3 and stats["facets_pushed_out"] >= 2
    assert stats["largest_gap"] == 0.0 and stats["largest_gap_between"] is None
    bar = min(pieces, key=lambda p: np.ptp(p.vertices[:, 1]))
    assert bar.vertices[:, 0].min() < -0.5 and bar.vertices[:, 0].max() > 0.5
    _inner_inside(mesh, tuple(pieces), np.random.default_rng(5))


def test_largest_gap_is_the_slit_a_point_finger_passes():
    # the measurement: the bar's piece 1.2 mm short of each head
    mesh, _ = clean_mesh(bar_between_heads(3))
    tris = np.asarray(mesh.triangles)
    lo, hi = [-0.7, -0.6, -0.6], [-0.5, 0.6, 0.6]
    heads = [ConvexPolytope.box(lo, hi), ConvexPolytope.box(-np.array(hi), -np.array(lo))]
    section = 0.99 * np.array([[0, 0.2], [-0.1732, -0.1], [0.1732, -0.1]])
    short = ConvexPolytope.from_points(_prism(section, -0.4988, 0.4988))
    gap, between = largest_gap(tris, [heads[0], short, heads[1]], 1e-9)
    # (the heads, 1 apart, are no neighbours: the bar's piece lies between them)
    assert gap == pytest.approx(1.2e-3, rel=1e-9) and between in ((0, 1), (1, 2))
    touching = ConvexPolytope.from_points(_prism(section, -0.5, 0.5))
    assert largest_gap(tris, [heads[0], touching, heads[1]], 1e-9) == (0.0, None)
    # pieces apart across air (the gap leaves the solid) are not a slit inside it
    two = np.asarray(trimesh.boolean.union([box_mesh([0, 0, 0], [1, 1, 1]),
                                            box_mesh([1.5, 0, 0], [2.5, 1, 1])]).triangles)
    apart = [ConvexPolytope.box([0.1, 0.1, 0.1], [0.9, 0.9, 0.9]),
             ConvexPolytope.box([1.6, 0.1, 0.1], [2.4, 0.9, 0.9])]
    assert largest_gap(two, apart, 1e-9) == (0.0, None)


def test_coacd_is_steered_by_float32_vertices_first(monkeypatch):
    """CoACD hangs or crashes on some meshes (the mug samples), so it runs in a child
    process, first on the mesh rounded to float32, then on the exact one; the parts only
    steer, and the pieces are proved against the exact mesh (the tests above)."""
    import scan2cage.geometry.simplify as simplify

    seen = []

    def failing(vertices, faces, kwargs):
        seen.append(np.asarray(vertices))
        return None, "the CoACD process died (exit code -11)"

    monkeypatch.setattr(simplify, "_coacd_in_child", failing)
    box = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    box.vertices += [100.0 + 1e-9, 0.1, 0.0]  # not float32-representable
    with pytest.raises(InvalidGeometry, match=r"rounded mesh: the CoACD process died.*exact mesh"):
        coacd_parts(box, SimplifyOptions(max_convex_hull=1))
    rounded, exact = seen
    assert np.array_equal(rounded, rounded.astype(np.float32).astype(np.float64))
    assert not np.array_equal(rounded, box.vertices) and np.array_equal(exact, box.vertices)


def test_a_coacd_child_that_crashes_or_hangs_is_reported_not_waited_for(monkeypatch):
    import scan2cage.geometry.simplify as simplify

    box = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    parts, why = simplify._coacd_in_child(v, f, {"max_convex_hull": 1, "no_such_option": 1})
    assert parts is None and "died (exit code 1)" in why
    monkeypatch.setattr(simplify, "COACD_TIMEOUT_S", 0.01)
    parts, why = simplify._coacd_in_child(v, f, {"max_convex_hull": 1})
    assert parts is None and why == "no result after 0.01 s"
