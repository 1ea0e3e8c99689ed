"""The 3D soundness audit: it passes sound bounds and claims, and catches unsound ones.

Truths are unions of convex prisms (exact meshes from manifold3d); the caged
family is the three-finger ring around a triangular bar between large heads
(tests/test_cage_3d.py: caged with d* = the cross-section's planar d*).
"""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest
import trimesh

from scan2cage.app.audit_spatial import audit_spatial
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.solver import solve
from scan2cage.cells.spatial import build_spatial_complex
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope
from scan2cage.perception.grid import Grid, GridSet

ROI = (-2.5, -1.0, -1.0, 2.5, 1.0, 1.0)
CELL = 0.05


def _prism(r: float, x0: float, x1: float) -> ConvexPolytope:
    angles = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    tri = np.c_[r * np.cos(angles), r * np.sin(angles)]
    return ConvexPolytope.from_points(np.array([[x, *p] for x in (x0, x1) for p in tri]))


def _dumbbell(head: float = 0.6, bar: float = 0.2) -> tuple[ConvexPolytope, ...]:
    return _prism(head, -2, -1), _prism(head, 1, 2), _prism(bar, -1.5, 1.5)


def _mesh(pieces) -> trimesh.Trimesh:
    hulls = [manifold3d.Manifold.hull_points(np.ascontiguousarray(p.vertices)) for p in pieces]
    m = manifold3d.Manifold.batch_boolean(hulls, manifold3d.OpType.Add).to_mesh()
    return trimesh.Trimesh(m.vert_properties[:, :3], m.tri_verts)


def _voxels(pieces, *, inner: bool) -> GridSet:
    """Voxels inside every piece's union (inner: the whole cell inside a piece) or touching it
    (outer: any corner or the centre inside, grown by a cell) — sound by construction."""
    grid = Grid.covering(ROI, CELL)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), -1)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pts = grid.origin + CELL * (idx[..., None, :] + corners)  # (..., 8, 3)
    flat = pts.reshape(-1, 3)
    if inner:
        mask = np.zeros(len(flat) // 8, dtype=bool)
        for p in pieces:
            mask |= p.contains(flat).reshape(-1, 8).all(axis=1)
    else:
        mask = np.zeros(len(flat) // 8, dtype=bool)
        for p in pieces:
            mask |= p.contains(flat, tol=CELL).reshape(-1, 8).any(axis=1)
    return GridSet(grid, mask.reshape(grid.shape))


def _cage(family: ShapeFamily):
    return solve(build_spatial_complex(family), make_dispersion("pairwise", 3))


@pytest.fixture(scope="module")
def exact():
    pieces = _dumbbell()
    family = ShapeFamily(3, pieces, pieces)
    return pieces, family, _cage(family)


def test_sound_bounds_and_claims_pass(exact):
    pieces, family, family_map = exact
    assert family_map.caging_sets  # the ring around the bar
    truth = _mesh(pieces)
    carved = (_voxels(pieces, inner=True), _voxels(pieces, inner=False))
    audit = audit_spatial(family_map, truth, family, carved, ROI, lambda: _cage(family),
                          samples=3)
    assert audit.passed and audit.bounds_contain_truth and not audit.failures
    assert audit.formations_checked >= len(family_map.caging_sets)
    assert audit.unconfirmed == 0  # T = the truth itself confirms every claim
    assert audit.true_sets_found == audit.true_sets == len(family_map.caging_sets)
    assert all(v == pytest.approx(1.0) for v in audit.margin_kept.values())  # same family
    assert all(v == 0 for c in audit.containment.values() for v in c.values())


def test_a_bound_that_misses_the_truth_fails_with_its_volume(exact):
    pieces, family, _ = exact
    truth = _mesh(pieces)
    bulge = ConvexPolytope.from_points(np.array(
        [[x, y, z] for x in (-0.2, 0.2) for y in (0.3, 0.7) for z in (-0.2, 0.2)]))
    too_big = ShapeFamily(3, (*pieces, bulge), pieces)  # P⁻ claims 0.064 m³ of free space
    carved = (_voxels(pieces, inner=True), _voxels(pieces, inner=False))
    audit = audit_spatial(None, truth, too_big, carved, ROI, lambda: None, points=80_000)
    assert not audit.passed
    assert audit.containment["carved"]["inner_samples_outside_truth"] == 0
    assert audit.containment["simplified"]["inner_outside_truth"] == pytest.approx(0.064,
                                                                                   rel=0.25)
    thin = (carved[0], _voxels(pieces[:2], inner=False))  # P⁺ without the bar
    audit = audit_spatial(None, truth, family, thin, ROI, lambda: None)
    assert not audit.passed and audit.containment["carved"]["truth_samples_outside_outer"] > 0


def test_a_claim_whose_finger_is_inside_the_truth_is_a_failure(exact):
    pieces, family, family_map = exact
    fat_bar = (*pieces[:2], _prism(0.45, -1.5, 1.5))  # the true bar swallows the fingers
    truth = _mesh(fat_bar)
    carved = (_voxels(pieces, inner=True), _voxels(fat_bar, inner=False))
    audit = audit_spatial(family_map, truth, family, carved, ROI, lambda: _cage(family),
                          samples=0)
    assert not audit.passed
    assert len(audit.failures) == len(family_map.caging_sets)
    assert all(not f["fingers_clear_of_truth"] for f in audit.failures)


def test_without_a_claim_the_truth_is_not_caged_and_says_so(exact):
    """No claim: T is not built, and true_sets is None (not computed), never a 0 that reads as
    'the truth has no caging set'."""
    pieces, family, _ = exact

    def never():
        raise AssertionError("T built without a claim to check")

    carved = (_voxels(pieces, inner=True), _voxels(pieces, inner=False))
    audit = audit_spatial(None, _mesh(pieces), family, carved, ROI, never, samples=3)
    assert audit.passed and audit.true_sets is None and audit.to_dict()["yield"] is None
