"""The thickness the synthetic logs declare is one the bounds may assume: min(wall, 2ρ)
where convex corners are rounded with ρ.

The bounds assume the object is a union of discs of diameter t
(``SensorAssumptions``), i.e. it equals its morphological opening by t/2.
Checked on the polygons themselves with exact offsets (Clipper2 through
manifold3d): the opening by half the declared t moves the boundary by no more
than the polygon's arc tolerance, while the opening by half the wall chord
cuts visibly into objects whose convex fillets are thinner than the wall.
"""

from __future__ import annotations

import json

import manifold3d
import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from scan2cage.ingest.source import open_log
from scan2cage.synthetic import objects2d
from scan2cage.synthetic.logs import write_planar_log
from scan2cage.synthetic.viewpoints import ring_poses


def _opening_gap(obj, t):
    """Largest distance from a point of the object to its opening by radius t/2 (metres)."""
    poly = orient(obj.polygon, 1.0)
    rings = [np.asarray(r.coords)[:-1] for r in (poly.exterior, *poly.interiors)]
    section = manifold3d.CrossSection(rings, manifold3d.FillRule.Positive)
    for delta in (-t / 2, t / 2):
        section = section.offset(delta, manifold3d.JoinType.Round, circular_segments=256)
    opened = shapely.union_all([Polygon(r) if Polygon(r).exterior.is_ccw else Polygon()
                                for r in section.to_polygons()])
    holes = shapely.union_all([Polygon(r) for r in section.to_polygons()
                               if not Polygon(r).exterior.is_ccw])
    opened = opened.difference(holes)
    lost = poly.difference(opened)
    if lost.is_empty:
        return 0.0
    pts = shapely.points(shapely.get_coordinates(lost.segmentize(2e-4)))
    return float(shapely.distance(opened, pts).max())


@pytest.mark.parametrize("name", sorted(objects2d.OBJECTS_2D))
def test_declared_thickness_has_an_inside_tangent_disc_everywhere(name):
    obj = objects2d.make_object2d(name)
    t = obj.thickness_assumption_m
    rounded = obj.min_convex_radius_m is None  # convex corners rounded with ρ
    assert t == pytest.approx(min(obj.min_wall_thickness_m,
                                  2 * (obj.min_feature_radius_m if rounded
                                       else obj.min_convex_radius_m)))
    # (opening by a hair less than t/2: a bar exactly t wide collapses under exact offsets)
    assert _opening_gap(obj, t * (1 - 1e-3)) <= obj.surface_tolerance_m + 1e-6


def test_the_wall_chord_alone_would_overstate_t_at_convex_fillets():
    obj = objects2d.l_shape()  # walls 30 mm, convex corners rounded with 5 mm
    assert obj.min_wall_thickness_m == pytest.approx(0.03)
    assert obj.thickness_assumption_m == pytest.approx(0.01)
    # the opening by 15 mm rounds each outer corner (15 − 5)·(√2 − 1) ≈ 4 mm deeper
    assert _opening_gap(obj, obj.min_wall_thickness_m * (1 - 1e-3)) > 0.003


def test_logs_declare_the_assumable_thickness(tmp_path):
    obj = objects2d.l_shape()
    summary = write_planar_log(tmp_path / "l.mcap", obj, ring_poses([0, 0, 0.2], 0.5, 2))
    with open_log(summary.path) as log:
        doc = json.loads(next(a.data for a in log.attachments() if a.name == "generation.json"))
    assert doc["assumptions"]["min_wall_thickness_m"] == pytest.approx(0.01)
    assert doc["object"]["min_wall_thickness_m"] == pytest.approx(0.03)  # the wall itself
