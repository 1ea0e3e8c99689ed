"""Planar bounds for disc fingers: C⁻ ⊆ P ⊕ B(r) ⊆ C⁺ from P⁻, P⁺ and the observed surface.

C⁺ = P⁺ ⊕ B(r), rounded outwards (:func:`~scan2cage.geometry.cspace.dilate_outer`).
C⁻ = fill(P⁻ ⊕ B(r) ∪ ⋃ E_k ⊕ B(r − w_k)) ∩ C⁺ for the surface elements E_k
with tolerance w_k < r (:mod:`~scan2cage.perception.surface`; for a slice of 3D
bounds, triangles of the observed surface inside the slab, projected:
:func:`~scan2cage.perception.slicing.slice_surface`): every point of E_k is
within w_k of P, so E_k ⊕ B(r − w_k) ⊆ P ⊕ B(r). P⁻ ⊕ B(r) is rounded
inwards (:func:`~scan2cage.geometry.cspace.dilate_inner`); the elements are
rasterised on a fine grid, a cell kept only when its four corners lie within
r − w_k of the element — the set E_k ⊕ B(r − w_k) is convex, so then the whole
cell does. Intersecting with C⁺ only shrinks C⁻ (sound); a non-zero area cut
off says the data contradict the assumptions and is reported.

>>> from shapely.geometry import box
>>> from scan2cage.perception.surface import SurfaceElements
>>> wall = SurfaceElements(np.array([[[0.0, 0.0], [1.0, 0.0]]]), np.array([0.002]))
>>> cs = planar_cspace(box(0, 0, 0.001, 0.001), box(-0.1, -0.1, 1.1, 0.1), 0.01, wall)
>>> cs.stats["elements_used"], bool(cs.inner.covers(box(0.1, -0.005, 0.9, 0.005)))
(1, True)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from scan2cage.errors import InvalidInput
from scan2cage.geometry.cspace import check_finger_radius, dilate_inner, dilate_outer
from scan2cage.geometry.planar import fill_holes
from scan2cage.perception.grid import cell_span, mask_polygons
from scan2cage.perception.surface import SurfaceElements
from scan2cage.tolerances import ROUNDING_SLACK

__all__ = ["MAX_BARRIER_CELLS", "MAX_EXACT_ELEMENTS", "PlanarCSpace", "barrier_polygons",
           "planar_cspace"]

#: The barrier raster's cell is a third of a typical element's reach r − w (so each band
#: holds whole cells across), between r/64 and r/8, and grows only when the box would need
#: more cells than this.
MAX_BARRIER_CELLS = 30_000_000
_CELLS_PER_REACH = 3
#: Up to this many elements the barriers are united exactly (each a GEOS round buffer: its
#: arc vertices lie on the circle, so it is inside E ⊕ B(r − w)); beyond, rasterised.
MAX_EXACT_ELEMENTS = 100_000
_EXACT_QUAD_SEGS = 2


@dataclass(frozen=True)
class PlanarCSpace:
    """C⁻ and C⁺ for disc fingers of ``radius`` metres, with what went into them."""

    inner: BaseGeometry
    outer: BaseGeometry
    radius: float
    stats: dict[str, Any] = field(default_factory=dict)


@numba.njit(cache=True)
def _seg_dist2(px, py, ax, ay, bx, by):
    """Squared distance from (px, py) to the closed segment a b (a point when a = b)."""
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    t = 0.0
    if ll > 0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / ll, 0.0), 1.0)
    ex, ey = px - ax - t * dx, py - ay - t * dy
    return ex * ex + ey * ey


@numba.njit(cache=True)
def _element_dist2(px, py, el):
    """Squared distance from (px, py) to element ``el``: a segment (2, 2) or a closed
    triangle (3, 2) (0 inside it; degenerate ones are their edges)."""
    m = el.shape[0]
    d2 = math.inf
    for e in range(m if m > 2 else 1):
        f = (e + 1) % m
        d2 = min(d2, _seg_dist2(px, py, el[e, 0], el[e, 1], el[f, 0], el[f, 1]))
    if m == 3 and d2 > 0:
        s0 = (el[1, 0] - el[0, 0]) * (py - el[0, 1]) - (el[1, 1] - el[0, 1]) * (px - el[0, 0])
        s1 = (el[2, 0] - el[1, 0]) * (py - el[1, 1]) - (el[2, 1] - el[1, 1]) * (px - el[1, 0])
        s2 = (el[0, 0] - el[2, 0]) * (py - el[2, 1]) - (el[0, 1] - el[2, 1]) * (px - el[2, 0])
        if (s0 > 0 and s1 > 0 and s2 > 0) or (s0 < 0 and s1 < 0 and s2 < 0):
            return 0.0
    return d2


@numba.njit(cache=True)
def _mark(mask, ox, oy, cell, elements, reach):
    """Cells whose four corners are within ``reach[k]`` of element k (a segment or a
    triangle), for some k."""
    nx, ny = mask.shape
    for k in range(elements.shape[0]):
        rk = reach[k]
        if rk <= 0:
            continue
        el = elements[k]
        r2 = rk * rk
        x_lo, x_hi = el[:, 0].min(), el[:, 0].max()
        y_lo, y_hi = el[:, 1].min(), el[:, 1].max()
        i0, i1 = cell_span(x_lo - rk, x_hi + rk, ox, cell, nx)
        j0, j1 = cell_span(y_lo - rk, y_hi + rk, oy, cell, ny)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if mask[i, j]:
                    continue
                inside = True
                for c in range(4):
                    if _element_dist2(ox + (i + (c % 2)) * cell, oy + (j + (c // 2)) * cell,
                                      el) > r2:
                        inside = False
                        break
                if inside:
                    mask[i, j] = True


def _exact_barriers(elements: np.ndarray, reach: np.ndarray) -> BaseGeometry:
    """⋃ E_k ⊕ B(reach_k) inside the exact set: GEOS round buffers of the segments (a
    triangle's: its three edges, arc vertices on the circle) and the triangles themselves
    (a triangle ⊕ B(d) is the triangle and its edges ⊕ B(d))."""
    m = elements.shape[1]
    if m == 2:
        return shapely.union_all(shapely.buffer(shapely.linestrings(elements), reach,
                                                quad_segs=_EXACT_QUAD_SEGS))
    edges = np.concatenate([elements[:, [e, (e + 1) % 3]] for e in range(3)])
    walls = shapely.buffer(shapely.linestrings(edges), np.tile(reach, 3),
                           quad_segs=_EXACT_QUAD_SEGS)
    a, b, c = elements[:, 0], elements[:, 1], elements[:, 2]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flat = elements[np.abs(cross) > 0]
    faces = shapely.polygons(flat) if len(flat) else np.empty(0, dtype=object)
    faces = faces[shapely.is_valid(faces)] if len(faces) else faces
    return shapely.union_all(np.concatenate([walls, faces]))


def barrier_polygons(surface: SurfaceElements, radius: float, box: tuple[float, ...]
                     ) -> tuple[BaseGeometry, dict[str, Any]]:
    """⋃ E_k ⊕ B(radius − w_k) inside ``box`` (rounded inwards), and its counts.

    The elements are segments (k, 2, 2) or, for a slice of 3D bounds
    (:func:`~scan2cage.perception.slicing.slice_surface`), triangles (k, 3, 2).
    """
    use = surface.usable(radius)
    elements = np.ascontiguousarray(surface.vertices[use], dtype=float)
    reach = np.ascontiguousarray(radius - surface.tolerance[use], dtype=float) \
        * (1 - ROUNDING_SLACK)
    stats = {"elements": len(surface), "elements_used": int(use.sum()),
             "elements_skipped_tolerance_not_below_radius": int((~use).sum())}
    if not len(elements):
        return Polygon(), stats
    if elements.ndim != 3 or elements.shape[1] not in (2, 3) or elements.shape[2] != 2:
        raise InvalidInput(f"planar surface elements must be segments (k, 2, 2) or triangles "
                           f"(k, 3, 2), found shape {elements.shape}")
    if len(elements) <= MAX_EXACT_ELEMENTS:
        stats["method"] = "exact (GEOS buffers, arc vertices on the circle)"
        return _exact_barriers(elements, reach), stats
    x0, y0, x1, y1 = box
    cell = min(max(float(np.quantile(reach, 0.25)) / _CELLS_PER_REACH, radius / 64),
               radius / 8)
    cells = (x1 - x0) * (y1 - y0) / cell ** 2
    if cells > MAX_BARRIER_CELLS:
        cell *= math.sqrt(cells / MAX_BARRIER_CELLS)
    stats["method"] = "raster"
    stats["raster_cell_m"] = cell
    shape = (max(1, math.ceil((x1 - x0) / cell)), max(1, math.ceil((y1 - y0) / cell)))
    mask = np.zeros(shape, dtype=bool)
    _mark(mask, float(x0), float(y0), cell, elements, reach)
    return mask_polygons(mask, np.array([x0, y0]), cell), stats


def planar_cspace(inner: BaseGeometry, outer: BaseGeometry, radius: float,
                  surface: SurfaceElements | None = None) -> PlanarCSpace:
    """C⁻ and C⁺ (hole-filled) for disc fingers of ``radius`` around the family inner ⊆ P ⊆ outer.

    ``surface`` adds the observed surface's barriers to C⁻ (None: P⁻ ⊕ B(r) alone).
    """
    radius = check_finger_radius(radius)
    t0 = time.perf_counter()
    c_outer = dilate_outer(outer, radius)
    c_inner = dilate_inner(inner, radius)
    stats: dict[str, Any] = {"finger_radius_m": radius}
    if surface is not None and radius > 0 and not c_outer.is_empty:
        lo_x, lo_y, hi_x, hi_y = c_outer.bounds
        walls, counts = barrier_polygons(surface, radius, (lo_x, lo_y, hi_x, hi_y))
        stats.update(counts)
        if not walls.is_empty:
            c_inner = shapely.union(c_inner, walls) if not c_inner.is_empty else walls
    c_inner = fill_holes(c_inner) if not c_inner.is_empty else c_inner
    if not c_inner.is_empty:
        clipped = c_inner.intersection(c_outer)
        stats["inner_area_cut_to_outer_m2"] = float(c_inner.area - clipped.area)
        c_inner = fill_holes(clipped) if not clipped.is_empty else Polygon()
    stats.update({"inner_area_m2": float(c_inner.area), "outer_area_m2": float(c_outer.area),
                  "time_s": time.perf_counter() - t0})
    return PlanarCSpace(c_inner, c_outer, radius, stats)
