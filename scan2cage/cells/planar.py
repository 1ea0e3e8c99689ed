"""The 2D cell complex: the box minus P⁻ cut into convex cells along P⁻ and P⁺.

The boundaries of the box, P⁻ and P⁺ are noded into one arrangement and
polygonised; each face outside P⁻ is triangulated (constrained Delaunay) and
its triangles are merged into convex cells without crossing a face boundary.
So every P⁺ edge lies on cell facets and each cell is wholly inside or outside
P⁺ (the paper's Prop. 7). Facets are the shared triangle edges of two cells.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import shapely
from shapely.geometry import box as shapely_box

from scan2cage.cage.complex import CellComplex
from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.convex_partition import convex_partition, triangulate
from scan2cage.geometry.family import BOX_MARGIN, ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope

__all__ = ["build_planar_complex"]


def build_planar_complex(family: ShapeFamily, margin: float = BOX_MARGIN) -> CellComplex:
    """Convex cells of box \\ P⁻ for a 2D family (see module docstring)."""
    if family.dimension != 2:
        raise InvalidGeometry(f"the planar complex needs a 2D family, got {family.dimension}D")
    inner, outer = family.inner_shape, family.outer_shape
    box = family.padded_box(margin)
    box_poly = shapely_box(*box[0], *box[1])
    lines = shapely.union_all([box_poly.boundary, inner.boundary, outer.boundary])
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(lines)))
    scale = family.scale
    triangles: list[np.ndarray] = []
    groups: list[int] = []
    face_inside: list[bool] = []
    for face in faces:
        if face.area <= 1e-14 * scale * scale:
            continue
        probe = face.representative_point()
        if inner.covers(probe):
            continue
        face_inside.append(bool(outer.covers(probe)))
        for tri in triangulate(face):
            triangles.append(tri)
            groups.append(len(face_inside) - 1)
    xy, rings, ring_groups = convex_partition(triangles, groups)
    cells = tuple(ConvexPolytope.from_points(xy[r]) for r in rings)
    inside = np.array([face_inside[g] for g in ring_groups], dtype=bool)
    facet_cells, facet_vertices = _shared_facets(rings, xy)
    return CellComplex(2, cells, inside, facet_cells, facet_vertices, box, scale)


def _shared_facets(rings: list[list[int]], xy: np.ndarray) -> tuple[np.ndarray, tuple]:
    owner: dict[tuple[int, int], int] = {}
    for c, ring in enumerate(rings):
        for i in range(len(ring)):
            owner[(ring[i], ring[(i + 1) % len(ring)])] = c
    ends: dict[tuple[int, int], list[int]] = defaultdict(list)
    for (u, v), c in owner.items():
        d = owner.get((v, u))
        if d is not None and c < d:
            ends[(c, d)].extend((u, v))
    pairs = sorted(ends)
    facet_vertices = []
    for pair in pairs:
        pts = xy[ends[pair]]
        # the shared part of two convex cells is one segment: keep its extreme points
        direction = pts[1] - pts[0]
        t = pts @ direction
        facet_vertices.append(np.stack([pts[np.argmin(t)], pts[np.argmax(t)]]))
    fc = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return fc, tuple(facet_vertices)
