"""The 3D C-space family of ``run``: C⁻ pieces of the voxel C⁻, C⁺ the P⁺ pieces grown by r.

Checked by computations independent of the construction: exact point–mesh distances
(trimesh's closest points on P⁺'s mesh) for P⁺ ⊕ B(r) ⊆ C⁺, trimesh's containment of
the voxel C⁻ mesh for C⁻ pieces ⊆ C⁻, and the fallback when C⁻ reaches outside
P⁺ ⊕ B(r).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.cspace_mesh import cspace_family_from_meshes
from scan2cage.geometry.simplify import SimplifyOptions
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.cspace_volume import dilate_volume_bounds
from scan2cage.perception.grid import Grid, GridSet

V = 0.01
R = 0.015


def _bounds() -> Bounds:
    """An L of P⁺ voxels (0.10 × 0.06 × 0.04 m with a 0.04 m arm) and P⁻ a bar inside it."""
    roi = (0.0, 0.0, 0.0, 0.16, 0.14, 0.1)
    g = Grid.covering(roi, V)
    outer = np.zeros(g.shape, bool)
    outer[3:13, 3:9, 3:7] = True
    outer[3:7, 9:12, 3:7] = True
    inner = np.zeros(g.shape, bool)
    inner[4:12, 4:7, 4:6] = True
    return Bounds(3, roi, GridSet(g, inner), GridSet(g, outer), SensorAssumptions(voxel_size=V),
                  np.zeros((0, 3)))


def _inside(family_pieces, pts: np.ndarray) -> np.ndarray:
    out = np.zeros(len(pts), dtype=bool)
    for p in family_pieces:
        out |= p.contains(pts)
    return out


@pytest.fixture(scope="module")
def built():
    b = _bounds()
    cb = dilate_volume_bounds(b, R)
    c_minus, p_plus = cb.inner.mesh(), b.outer.mesh()
    fam = cspace_family_from_meshes(c_minus, p_plus, R, SimplifyOptions(),
                                    steer_tolerance=V / float(np.max(c_minus.extents)))
    return b, cb, c_minus, p_plus, fam


def test_outer_pieces_hold_p_plus_grown_by_r(built):
    _, _, _, p_plus, fam = built
    assert fam.notes["outer"]["method"] == "P⁺ pieces grown by r"
    rng = np.random.default_rng(3)
    surf, _ = trimesh.sample.sample_surface(p_plus, 4000, seed=3)
    turn = rng.standard_normal(surf.shape)
    turn /= np.linalg.norm(turn, axis=1, keepdims=True)
    lo, hi = p_plus.bounds
    pts = np.vstack([surf + R * rng.random((len(surf), 1)) ** 0.2 * turn,
                     rng.uniform(lo - R, hi + R, (20000, 3))])
    _, dist, _ = trimesh.proximity.closest_point(p_plus, pts)
    near = (dist <= R) | p_plus.contains(pts)  # P⁺ ⊕ B(r), exactly
    assert near.sum() > 5000
    assert _inside(fam.outer, pts[near]).all()
    # and it is not merely huge: points farther than r + the reported gap are outside
    gap = fam.notes["outer"]["gap_max_fraction_of_r"] * R
    far = dist > R + gap + 1e-9
    assert far.sum() > 1000 and not _inside(fam.outer, pts[far & ~p_plus.contains(pts)]).any()


def test_inner_pieces_inside_voxel_c_minus(built):
    _, cb, _, _, fam = built
    rng = np.random.default_rng(4)
    pts = []
    for p in fam.inner:
        lo, hi = p.vertices.min(axis=0), p.vertices.max(axis=0)
        cand = rng.uniform(lo, hi, (3000, 3))
        pts.append(cand[p.contains(cand)])
    pts = np.vstack(pts)
    assert len(pts) > 1000
    # each random point of a piece lies in a set voxel of the voxel C⁻ (cell lookup)
    idx = np.floor((pts - cb.inner.grid.origin) / V).astype(int)
    assert cb.inner.mask[tuple(idx.T)].all()
    assert fam.notes["inner"]["fraction_lost"] < 0.9


def test_c_minus_outside_grown_p_plus_falls_back_or_fails():
    b = _bounds()
    cb = dilate_volume_bounds(b, R)
    c_minus = cb.inner.mesh()
    # P⁺ made smaller than P⁻ allows: C⁻ then pokes out of (P⁺ pieces ⊕ B(r))
    small = np.zeros_like(b.outer.mask)
    small[3:8, 3:9, 3:7] = True
    p_plus = GridSet(b.outer.grid, small).mesh()
    with pytest.raises(InvalidGeometry, match="not inside"):
        cspace_family_from_meshes(c_minus, p_plus, R, SimplifyOptions())
    fam = cspace_family_from_meshes(c_minus, p_plus, R, SimplifyOptions(),
                                    c_plus=cb.outer.mesh())
    assert fam.notes["outer"]["method"].startswith("CoACD pieces of the C⁺ mesh")
