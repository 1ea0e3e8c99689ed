"""Planar configuration space of disc fingers: polygons dilated by the finger radius, soundly.

A disc finger of radius r centred at x touches the object P iff x ∈ P ⊕ B(r),
so caging P with disc fingers is caging P ⊕ B(r) with point fingers (the
finger centres). For a family P⁻ ⊆ P ⊆ P⁺ the point-finger solver runs on
C⁻ ⊆ P⁻ ⊕ B(r) and C⁺ ⊇ P⁺ ⊕ B(r). A polygon cannot hold a disc's arc
exactly, so each side is rounded its own way:

* inward (C⁻): GEOS's round buffer puts its arc vertices *on* the circle, so
  its chords lie inside the disc; but it first simplifies its input by 1 % of
  the distance d (JTS/GEOS ``BufferParameters`` simplify factor 0.01), which
  may fill dents and so reach 1.01 d from the input. The buffer by
  d = r / 1.01 · (1 − 1e-9) is therefore inside P⁻ ⊕ B(r) (seen: without the
  factor, 2.6e-9 m beyond r on the star);
* outward (C⁺): the round buffer by r / cos(π / 4k) (k segments per quarter
  circle, so no chord spans more than π/2k) keeps every chord at least r
  from the vertex it rounds. It is then *proved*: it covers P⁺ and its
  boundary is at least r from P⁺ (GEOS distances between linework are exact
  minima), so every point within r of P⁺ lies inside it.

>>> from shapely.geometry import box
>>> square = box(0, 0, 1, 1)
>>> inner, outer = dilate_inner(square, 0.1), dilate_outer(square, 0.1)
>>> bool(inner.area < square.buffer(0.1, 256).area < outer.area)
True
"""

from __future__ import annotations

import math

import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.planar import fill_holes
from scan2cage.tolerances import ROUNDING_SLACK

__all__ = ["ARC_SEGMENTS", "check_finger_radius", "dilate_inner", "dilate_outer"]

#: Segments per quarter circle of the round buffers: chord error 1 − cos(π/32) ≈ 0.5 % of r.
ARC_SEGMENTS = 8
#: GEOS simplifies buffer input by this share of the distance (may move it outwards).
_GEOS_SIMPLIFY_FACTOR = 0.01
_INWARD = (1 - ROUNDING_SLACK) / (1 + _GEOS_SIMPLIFY_FACTOR)


def check_finger_radius(radius: object, where: str = "finger radius") -> float:
    """``radius`` as a float ≥ 0 (metres), or InvalidInput saying what was expected.

    >>> check_finger_radius(0.01)
    0.01
    >>> check_finger_radius(-1)
    Traceback (most recent call last):
    ...
    scan2cage.errors.InvalidInput: finger radius must be a finite number >= 0 (metres), got -1
    """
    if isinstance(radius, bool) or not isinstance(radius, int | float) \
            or not math.isfinite(radius) or radius < 0:
        raise InvalidInput(f"{where} must be a finite number >= 0 (metres), got {radius!r}")
    return float(radius)


def _polygons(geom: BaseGeometry) -> BaseGeometry:
    parts = [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and p.area > 0]
    return shapely.union_all(parts) if parts else Polygon()


def dilate_inner(inner: BaseGeometry, radius: float,
                 quad_segs: int = ARC_SEGMENTS) -> BaseGeometry:
    """A polygon inside ``inner`` ⊕ B(radius) (arc vertices on the circle, chords inside)."""
    if inner.is_empty or radius == 0:
        return inner
    return _polygons(inner.buffer(radius * _INWARD, quad_segs=quad_segs))


def dilate_outer(outer: BaseGeometry, radius: float,
                 quad_segs: int = ARC_SEGMENTS) -> BaseGeometry:
    """A hole-filled polygon containing ``outer`` ⊕ B(radius), proved by exact distances."""
    if outer.is_empty or radius == 0:
        return outer
    factor = 1 / math.cos(math.pi / (4 * quad_segs))
    for grow in (1.0, 1.001, 1.01):
        out = fill_holes(_polygons(outer.buffer(radius * factor * grow, quad_segs=quad_segs)))
        if out.covers(outer) and shapely.distance(outer, out.boundary) >= radius:
            return out
    raise InvalidGeometry(f"could not prove a dilation of P⁺ by {radius} m contains it; "
                          "the outer bound may be degenerate")
