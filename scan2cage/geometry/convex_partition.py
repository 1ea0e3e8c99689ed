"""Planar convex partition: constrained Delaunay triangles merged into convex polygons.

Hertel–Mehlhorn merging: drop triangulation diagonals (longest first) while
both sides stay convex. Vertices are shared by exact coordinates, so polygons
built from one noded arrangement meet edge to edge.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

__all__ = ["convex_partition", "polygon_pieces", "triangulate"]


def triangulate(geom: BaseGeometry) -> list[np.ndarray]:
    """Counter-clockwise (3, 2) coordinate arrays of a constrained Delaunay triangulation."""
    tris = shapely.constrained_delaunay_triangles(geom)
    out = []
    for tri in shapely.get_parts(tris):
        xy = np.asarray(tri.exterior.coords)[:3]
        cross = (xy[1, 0] - xy[0, 0]) * (xy[2, 1] - xy[0, 1]) - (xy[1, 1] - xy[0, 1]) * (
            xy[2, 0] - xy[0, 0]
        )
        if cross == 0.0:
            continue
        out.append(xy if cross > 0 else xy[::-1])
    return out


def _remove_spikes(ring: list[int]) -> list[int]:
    """Drop back-and-forth vertices (a, b, a) left where two polygons shared several edges."""
    changed = True
    while changed and len(ring) > 3:
        changed = False
        for i in range(len(ring)):
            if ring[i - 1] == ring[(i + 1) % len(ring)]:
                # remove ring[i] and one copy of its neighbour
                j = (i + 1) % len(ring)
                for idx in sorted((i, j), reverse=True):
                    del ring[idx]
                changed = True
                break
    return ring


def _is_convex(ring: list[int], xy: np.ndarray, tol: float) -> bool:
    pts = xy[ring]
    nxt = np.roll(pts, -1, axis=0)
    prv = np.roll(pts, 1, axis=0)
    cross = (pts[:, 0] - prv[:, 0]) * (nxt[:, 1] - pts[:, 1]) - (pts[:, 1] - prv[:, 1]) * (
        nxt[:, 0] - pts[:, 0]
    )
    return bool((cross >= -tol).all())


def convex_partition(
    triangles: list[np.ndarray], groups: list[int] | None = None
) -> tuple[np.ndarray, list[list[int]], list[int]]:
    """Merge triangles into convex polygons, never across triangles of different groups.

    Returns the shared vertex coordinates, each polygon as a CCW list of vertex
    ids (collinear vertices kept, so neighbours still meet edge to edge) and
    each polygon's group.

    >>> sq = [np.array([[0, 0], [1, 0], [1, 1.]]), np.array([[0, 0], [1, 1], [0, 1.]])]
    >>> xy, polys, _ = convex_partition(sq)
    >>> len(polys), len(polys[0])
    (1, 4)
    """
    groups = [0] * len(triangles) if groups is None else list(groups)
    index: dict[tuple[float, float], int] = {}
    rings: list[list[int]] = []
    for tri in triangles:
        rings.append([index.setdefault((float(x), float(y)), len(index)) for x, y in tri])
    xy = np.array(list(index), dtype=float).reshape(-1, 2)
    scale = float(np.ptp(xy, axis=0).max()) if len(xy) else 1.0
    tol = 1e-12 * scale * scale
    owner: dict[tuple[int, int], int] = {}
    for p, ring in enumerate(rings):
        for i in range(3):
            owner[(ring[i], ring[(i + 1) % 3])] = p
    diagonals = sorted(
        {(min(u, v), max(u, v)) for (u, v) in owner if (v, u) in owner},
        key=lambda e: -float(np.sum((xy[e[0]] - xy[e[1]]) ** 2)),
    )
    alive = [True] * len(rings)
    for u, v in diagonals:
        pa, pb = owner.get((u, v)), owner.get((v, u))
        if pa is None or pb is None or pa == pb or groups[pa] != groups[pb]:
            continue
        ra, rb = rings[pa], rings[pb]
        # rotate ra to start at v and end at u, rb to start at u and end at v
        ia = ra.index(u)
        ra_rot = ra[ia + 1 :] + ra[: ia + 1]  # starts after u ... ends at u
        if ra_rot[0] != v:
            continue
        ib = rb.index(v)
        rb_rot = rb[ib + 1 :] + rb[: ib + 1]  # starts after v (= u) ... ends at v
        merged = _remove_spikes(ra_rot + rb_rot[1:-1])
        if len(merged) < 3 or not _is_convex(merged, xy, tol):
            continue
        rings[pa] = merged
        alive[pb] = False
        for i in range(len(merged)):
            owner[(merged[i], merged[(i + 1) % len(merged)])] = pa
        edges = {(merged[i], merged[(i + 1) % len(merged)]) for i in range(len(merged))}
        for e in ((u, v), (v, u)):
            if e not in edges:
                owner.pop(e, None)
    keep = [p for p in range(len(rings)) if alive[p]]
    return xy, [rings[p] for p in keep], [groups[p] for p in keep]


def polygon_pieces(geom: BaseGeometry) -> list[Polygon]:
    """Convex polygons whose union is ``geom`` (a Polygon or MultiPolygon)."""
    tris = triangulate(geom)
    xy, polys, _ = convex_partition(tris)
    return [Polygon(xy[ring]) for ring in polys]
