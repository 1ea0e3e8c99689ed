"""Cell sets and their exact boundaries; the named assumptions and their validation."""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest
import shapely

from scan2cage.errors import InvalidInput
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import PointReservoir, validate_roi
from scan2cage.perception.grid import Grid, mask_polygons, voxel_mesh, well_composed


def test_mask_polygons_are_exactly_the_cells():
    rng = np.random.default_rng(0)
    for _ in range(10):
        m = rng.random((30, 20)) < 0.4
        geom = mask_polygons(m, np.array([1.0, -2.0]), 0.25)
        assert geom.is_valid
        assert geom.area == pytest.approx(m.sum() * 0.0625, abs=1e-12)
        ij = np.argwhere(m)
        centres = shapely.points(1.0 + 0.25 * (ij[:, 0] + 0.5), -2.0 + 0.25 * (ij[:, 1] + 0.5))
        assert shapely.contains(geom, centres).all()
        out = np.argwhere(~m)
        centres = shapely.points(1.0 + 0.25 * (out[:, 0] + 0.5), -2.0 + 0.25 * (out[:, 1] + 0.5))
        assert not shapely.intersects(geom, centres).any()


@pytest.mark.parametrize("grow", [True, False])
def test_well_composed_voxels_give_closed_manifold_meshes(grow):
    rng = np.random.default_rng(1)
    for _ in range(8):
        m = rng.random((9, 8, 7)) < 0.35
        fixed, changed = well_composed(m, grow=grow)
        assert (fixed >= m).all() if grow else (fixed <= m).all()
        assert changed == int((fixed != m).sum())
        if not fixed.any():
            continue
        mesh = voxel_mesh(fixed, np.array([0.5, 0.0, -1.0]), 0.1)
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume == pytest.approx(fixed.sum() * 1e-3, rel=1e-12)
        man = manifold3d.Manifold(manifold3d.Mesh(
            vert_properties=mesh.vertices.astype(np.float32),
            tri_verts=mesh.faces.astype(np.uint32)))
        assert man.status() == manifold3d.Error.NoError


def test_edge_touching_voxels_are_not_watertight_until_repaired():
    m = np.zeros((2, 2, 1), bool)
    m[0, 0, 0] = m[1, 1, 0] = True
    assert not voxel_mesh(m, np.zeros(3), 1.0).is_watertight
    grown, _ = well_composed(m, grow=True)
    shrunk, _ = well_composed(m, grow=False)
    assert voxel_mesh(grown, np.zeros(3), 1.0).is_watertight
    assert shrunk.sum() <= 1


def test_grid_cover_and_inside():
    g = Grid.covering((0.0, 0.0, 1.0, 0.45), 0.1)
    assert g.shape == (10, 5)
    inside = g.inside((0.0, 0.0, 1.0, 0.45))
    assert inside.sum() == 40 and not inside[:, 4].any()
    with pytest.raises(InvalidInput, match="too large"):
        Grid.covering((0, 0, 0, 100, 100, 100), 0.0001)


def test_assumptions_validate_and_report():
    a = SensorAssumptions(range_noise=0.002, min_thickness=0.01, pose_error_translation=0.01,
                          pose_error_rotation=0.001)
    d = a.to_dict()
    for key in ("range_noise", "min_thickness", "min_feature_radius", "neighbour_gap",
                "pose_error_translation", "pose_error_rotation", "no_return_is_free",
                "voxel_size", "numeric_margin"):
        assert key in d
    assert a.pose_margin(2.0) == pytest.approx(0.01 + 0.001 * 2.01)
    with pytest.raises(InvalidInput, match="2·range_noise"):
        SensorAssumptions(range_noise=0.01, min_thickness=0.02)
    with pytest.raises(InvalidInput, match="range_noise"):
        SensorAssumptions(range_noise=float("nan"))
    with pytest.raises(InvalidInput, match="voxel_size"):
        SensorAssumptions(voxel_size=0.0)
    with pytest.raises(InvalidInput, match="no_return_is_free"):
        SensorAssumptions(no_return_is_free="yes")
    with pytest.raises(InvalidInput, match="pose_error_rotation"):
        SensorAssumptions(pose_error_rotation=1.0)


def test_roi_validation_and_point_sample():
    assert validate_roi([0, 0, 0, 1, 1, 1], 3) == (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
    with pytest.raises(InvalidInput, match="6 finite numbers"):
        validate_roi([0, 0, 1, 1], 3)
    with pytest.raises(InvalidInput, match="below maximum"):
        validate_roi([0, 1, 1, 0], 2)
    r = PointReservoir(100, dimension=2, seed=3)
    for k in range(50):
        r.add(np.full((10, 2), float(k)))
    pts = r.points()
    assert pts.shape == (100, 2)
    assert len(np.unique(pts[:, 0])) > 20  # spread over the whole stream
