"""2D P⁻ pieces meet exactly: no slit between neighbouring convex pieces of a polygon.

The 3D pieces need ``reach_across_cuts`` to close CoACD's slits (issue 16; the
family's notes report the widest one left). In 2D the exact convex partition
shares vertices by coordinate, so neighbouring pieces meet edge to edge: their
union is the polygon, and no two pieces leave a gap inside it that a point
finger could pass.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon, box
from shapes import dumbbell, star, u_shape

from scan2cage.geometry.planar import family_from_polygons
from scan2cage.geometry.polytope import nearest_points

RNG = np.random.default_rng(7)
SHAPES = {
    "dumbbell": dumbbell(),
    "u_shape": u_shape(),
    "star": star(np.array([1.0, 0.4] * 7)),
    "random star": star(RNG.uniform(0.3, 1.7, 23), phase=0.1234567),
    "two parts": shapely.union_all([u_shape(), box(4.0, 0.0, 5.3, 0.7)]),
    "L with a hole (filled)": Polygon([(0, 0), (4, 0), (4, 1.5), (1.5, 1.5), (1.5, 4), (0, 4)],
                                      [[(0.5, 0.5), (1, 0.5), (1, 1), (0.5, 1)]]),
}


def _polygon(piece) -> Polygon:
    """A convex piece's vertices in order around their mean."""
    rel = piece.vertices - piece.vertices.mean(axis=0)
    return Polygon(piece.vertices[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]))])


@pytest.mark.parametrize("name", list(SHAPES))
def test_convex_pieces_meet_edge_to_edge(name):
    shape = SHAPES[name]
    filled = shapely.union_all([Polygon(p.exterior) for p in shapely.get_parts(shape)])
    pieces = [_polygon(p) for p in family_from_polygons(shape).inner]
    assert len(pieces) > 1
    union = shapely.union_all(pieces)
    assert union.symmetric_difference(filled).area <= 1e-12 * filled.area
    assert sum(p.area for p in pieces) == pytest.approx(filled.area, rel=1e-12)  # no overlap
    widest = 0.0
    for i, a in enumerate(pieces):
        for j in range(i + 1, len(pieces)):
            dist, p, q = nearest_points(np.asarray(a.exterior.coords),
                                        np.asarray(pieces[j].exterior.coords), 1e-12)
            if dist == 0.0:
                continue
            seg = LineString([p, q])
            between = any(seg.intersection(pieces[k]).length > 1e-12
                          for k in range(len(pieces)) if k not in (i, j))
            if filled.contains(seg) and not between:  # a slit inside the shape
                widest = max(widest, dist)
    assert widest == 0.0
