"""Sound simplification of 2D bounds: far fewer vertices, P⁻ only shrinks, P⁺ only grows.

Grid bounds are staircases with a vertex at every cell corner, and the cell
complex (so the solver's work, ≈ cells^φ) grows with the vertex count.
Douglas–Peucker with tolerance τ moves the boundary by about τ; the distance
h from the original boundary to the simplified one is *measured* (GEOS was
seen to stray 1.6 τ where it drops a ring's start point): on points τ/8
apart, plus τ/16 for between them. Every point between the two boundaries
is within h of the simplified one, so the simplified P⁻ eroded by h lies
inside P⁻ and the simplified P⁺ dilated by h contains P⁺. Holes are filled
first (as the solver does). Results are snapped to one fine grid (so P⁻ and P⁺ share
coordinates exactly instead of differing in the last bits, which leaves
zero-area slivers in the cell complex) and only then *proved* nested against
the unsnapped input with an exact predicate (GEOS ``covers``); when a proof
fails a larger offset is tried, and in the end a part of P⁻ is dropped (sound)
or P⁺ is kept unsimplified, and the result says so.

>>> from shapely.geometry import box
>>> stairs = shapely.union_all([box(i, 0, i + 1, 10 - i) for i in range(10)])
>>> s = simplify_bounds(stairs, stairs, 0.75)
>>> stairs.covers(s.inner) and s.outer.covers(stairs)
True
>>> s.inner_vertices[1] < s.inner_vertices[0] and s.outer_vertices[1] < s.outer_vertices[0]
True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from scan2cage.errors import InvalidInput
from scan2cage.geometry.planar import fill_holes

__all__ = ["PlanarSimplification", "grow", "shrink", "simplify_bounds", "simplify_to_budget"]

#: Offsets tried in turn, as (factor on h, join style): mitre joins first (no arc chords;
#: outward they contain the round offset), then round joins with one segment per quarter
#: circle, whose chord error 1 − cos 45° ≈ 0.29 the factor 1.5 covers, then twice that.
_ATTEMPTS = ((1.0, "mitre"), (1.5, "round"), (3.0, "round"))
#: Snapping grid as a fraction of the geometry's extent.
_GRID = 1e-9


@dataclass(frozen=True)
class PlanarSimplification:
    """The simplified bounds with what it cost (vertex counts and areas before → after)."""

    inner: BaseGeometry
    outer: BaseGeometry
    tolerance_m: float
    inner_vertices: tuple[int, int]
    outer_vertices: tuple[int, int]
    inner_area_m2: tuple[float, float]
    outer_area_m2: tuple[float, float]
    notes: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"tolerance_m": self.tolerance_m,
                "inner_vertices": list(self.inner_vertices),
                "outer_vertices": list(self.outer_vertices),
                "inner_area_m2": list(self.inner_area_m2),
                "outer_area_m2": list(self.outer_area_m2),
                "notes": list(self.notes)}


def _polygons(geom: BaseGeometry) -> BaseGeometry:
    parts = [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and p.area > 0]
    return shapely.union_all(parts) if parts else Polygon()


def _grid(geom: BaseGeometry) -> float:
    lo_x, lo_y, hi_x, hi_y = geom.bounds
    return _GRID * max(hi_x - lo_x, hi_y - lo_y, abs(lo_x), abs(lo_y), abs(hi_x), abs(hi_y))


def _simplified(geom: BaseGeometry, tolerance: float) -> tuple[BaseGeometry, float]:
    """Douglas–Peucker of ``geom`` and a bound h on how far its boundary moved (metres)."""
    simple = shapely.simplify(geom, tolerance, preserve_topology=True)
    probes = shapely.points(shapely.get_coordinates(
        shapely.segmentize(geom.boundary, tolerance / 8)))
    moved = float(np.max(shapely.distance(simple.boundary, probes), initial=0.0))
    return simple, max(moved, tolerance) + tolerance / 16


def _offset(geom: BaseGeometry, distance: float, join: str, grid: float) -> BaseGeometry:
    # a mitre corner reaches at most twice the distance out (then it is bevelled, which
    # still clears the distance): bounds what a sharp corner costs
    moved = geom.buffer(distance, quad_segs=1, join_style=join, mitre_limit=2.0)
    return _polygons(shapely.set_precision(moved, grid))


def shrink(geom: BaseGeometry, tolerance: float,
           grid: float | None = None) -> tuple[BaseGeometry, str | None]:
    """A simpler geometry inside ``geom`` (proved by ``covers``), and a note on what was dropped.

    Each part is simplified on its own; a part too thin to survive the erosion is
    kept, eroded only by a few snapping steps (it is small, and dropping it would
    throw knowledge away).

    >>> from shapely.geometry import box
    >>> small, note = shrink(box(0, 0, 4, 4), 0.5)
    >>> box(0, 0, 4, 4).covers(small), note
    (True, None)
    """
    if geom.is_empty:
        return geom, None
    g = _grid(geom) if grid is None else grid
    kept, dropped = [], 0
    for part in shapely.get_parts(geom):
        tries = []
        if tolerance > 0:
            simple, h = _simplified(part, tolerance)
            tries = [(simple, -(f * h + 2 * g), j) for f, j in _ATTEMPTS]
        tries.append((part, -2 * g, "mitre"))
        for source, distance, join in tries:
            out = _offset(source, distance, join, g)
            if not out.is_empty and part.covers(out):
                kept.append(out)
                break
        else:
            dropped += 1
    note = (f"{dropped} part(s) of P⁻ dropped: too thin to keep after snapping to the "
            f"{g:.2g} m grid") if dropped else None
    return (shapely.union_all(kept) if kept else Polygon()), note


def grow(geom: BaseGeometry, tolerance: float, keep_shape: BaseGeometry | None = None,
         grid: float | None = None) -> tuple[BaseGeometry, str | None]:
    """A simpler geometry around ``geom`` (proved by ``covers``), and a note if none was found.

    Parts that do not meet ``keep_shape`` (P⁻: regions merely not proven free, such as
    corners no ray reached) are replaced by their convex hulls, which only grow them.

    >>> from shapely.geometry import box
    >>> big, note = grow(box(0, 0, 4, 4), 0.5)
    >>> big.covers(box(0, 0, 4, 4)), note
    (True, None)
    """
    if geom.is_empty:
        return geom, None
    g = _grid(geom) if grid is None else grid
    parts = shapely.get_parts(geom)
    if keep_shape is not None and not keep_shape.is_empty and tolerance > 0:
        parts = [p if p.intersects(keep_shape) else p.convex_hull for p in parts]
    simple, h = _simplified(shapely.union_all(parts), tolerance) if tolerance > 0 else (
        geom, 0.0)
    for factor, join in _ATTEMPTS:
        out = fill_holes(_offset(simple, factor * h + 2 * g, join, g))
        if out.covers(geom):
            return out, None
    return geom, f"P⁺ kept unsimplified: no dilated simplification was proved to contain it " \
                 f"(τ = {tolerance:g} m)"


def simplify_bounds(inner: BaseGeometry, outer: BaseGeometry,
                    tolerance: float) -> PlanarSimplification:
    """Hole-filled, simplified P⁻ ⊆ inner and P⁺ ⊇ outer (τ = ``tolerance`` metres, 0: none)."""
    if not (tolerance >= 0 and np.isfinite(tolerance)):
        raise InvalidInput(f"simplify tolerance must be finite and >= 0 m, got {tolerance!r}")
    filled_in = fill_holes(_polygons(inner)) if not inner.is_empty else Polygon()
    filled_out = fill_holes(_polygons(outer)) if not outer.is_empty else Polygon()
    g = _grid(filled_out if not filled_out.is_empty else filled_in) if not (
        filled_in.is_empty and filled_out.is_empty) else 0.0
    new_in, note_in = shrink(filled_in, tolerance, g)
    new_out, note_out = grow(filled_out, tolerance, new_in, g)
    count = shapely.get_num_coordinates
    return PlanarSimplification(
        inner=new_in, outer=new_out, tolerance_m=float(tolerance),
        inner_vertices=(int(count(inner)), int(count(new_in))),
        outer_vertices=(int(count(outer)), int(count(new_out))),
        inner_area_m2=(float(inner.area), float(new_in.area)),
        outer_area_m2=(float(outer.area), float(new_out.area)),
        notes=tuple(n for n in (note_in, note_out) if n))


def simplify_to_budget(inner: BaseGeometry, outer: BaseGeometry, budget: int, start: float,
                       largest: float) -> PlanarSimplification | None:
    """None when ``inner`` and ``outer`` have at most ``budget`` vertices together; else
    :func:`simplify_bounds` at τ = ``start``, 2·``start``, … up to ``largest`` (metres):
    the first result within the budget, or the one at the largest τ tried.

    The solver's work grows with the square (φ = 2) of the cell count, which follows the
    vertex count: this is what keeps a finely sampled outline from running for hours.

    >>> circle = shapely.Point(0, 0).buffer(1, quad_segs=256)
    >>> s = simplify_to_budget(circle, circle, 200, 1e-3, 1e-2)
    >>> s.tolerance_m, s.inner_vertices[0], s.inner_vertices[1] + s.outer_vertices[1] <= 200
    (0.002, 1025, True)
    >>> circle.covers(s.inner) and s.outer.covers(circle)
    True
    """
    count = shapely.get_num_coordinates
    if int(count(inner)) + int(count(outer)) <= budget:
        return None
    tolerance = start
    while True:
        s = simplify_bounds(inner, outer, tolerance)
        if s.inner_vertices[1] + s.outer_vertices[1] <= budget or 2 * tolerance > largest:
            return s
        tolerance *= 2
