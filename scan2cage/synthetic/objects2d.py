"""Planar test objects (shapely polygons, metres) with declared feature radius and wall thickness.

Every object is *ρ-regular*: all corners, convex and concave, are rounded
with the fillet radius ρ (a morphological opening then closing), so each
boundary point has a disc of radius ρ inside the object and one outside
touching it. That is the minimum feature radius the bounds' sagitta margin
assumes (docs/design.md, 'Sharp corners (the corner allowance)'); concave
corners are rounded too because the inner bound's margin needs the same
radius on the other side. Arcs are polygons (``quad_segs`` segments per
quarter circle of radius ρ, more for larger circles) inside the true arcs:
the polygon is within ``surface_tolerance_m`` of the ideal ρ-regular shape.

The minimum wall thickness t is the shortest *normal chord*: from any
boundary point, the segment of length t along the inward normal lies in
the object. It is measured on the final polygon (rounded down to 0.1 mm).

Example:
    >>> obj = dumbbell()
    >>> obj.min_feature_radius_m, round(obj.min_wall_thickness_m, 4)
    (0.005, 0.02)
    >>> obj.polygon.is_valid
    True
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TypeVar

import manifold3d
import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import MultiPolygon, Point, Polygon, box, mapping
from shapely.geometry.polygon import orient

from scan2cage.errors import InvalidGeometry, InvalidInput

__all__ = [
    "OBJECTS_2D",
    "Object2D",
    "arc_sagitta",
    "build_named",
    "dumbbell",
    "gear",
    "key",
    "l_shape",
    "make_object2d",
    "normal_chord_thickness",
    "peanut",
    "round_corners",
    "star",
    "thickness_assumption",
    "u_shape",
]

DEFAULT_FILLET_M = 0.005
DEFAULT_QUAD_SEGS = 16
_THICKNESS_STEP_M = 1e-4  # declared thickness is rounded down to this step
_DUPLICATE_M = 1e-6  # vertices closer than this are merged
_SHORT_EDGE_M = 1e-5  # normals of shorter edges are rounding noise: no chords from them
T = TypeVar("T")


def thickness_assumption(wall_m: float, feature_radius_m: float,
                         convex_radius_m: float | None) -> float:
    """The minimum thickness t the bounds may assume of a synthetic object: min(wall, 2 · convex
    radius), the convex radius defaulting to the feature radius ρ.

    The bounds need every surface point on a disc (2D) or ball (3D) of diameter t inside
    the object; at a convex fillet of radius ρ none wider than 2ρ touches the surface from
    inside, however thick the wall (the shortest normal chord) is. This is what the logs'
    ground-truth ``assumptions`` report as ``min_wall_thickness_m``.

    >>> thickness_assumption(0.03, 0.005, None), thickness_assumption(0.02, 0.005, 0.5)
    (0.01, 0.02)
    """
    convex = convex_radius_m or feature_radius_m
    return round(min(wall_m, 2 * convex), 9)


@dataclass(frozen=True)
class Object2D:
    """A planar object in its own frame (centre of its bounding box at the origin).

    ``params`` holds every construction parameter (lengths in metres).
    """

    name: str
    polygon: Polygon
    min_feature_radius_m: float
    min_wall_thickness_m: float
    surface_tolerance_m: float
    params: dict[str, float | int | str] = field(default_factory=dict)
    min_convex_radius_m: float | None = None  # smallest convex curvature radius; None: ρ

    @property
    def thickness_assumption_m(self) -> float:
        """The minimum thickness t the bounds may assume (:func:`thickness_assumption`).

        Objects with rounded convex corners have convex radius ρ; the dumbbell has
        none (its joints are concave).

        >>> l_shape().min_wall_thickness_m, l_shape().thickness_assumption_m  # 5 mm fillets
        (0.03, 0.01)
        >>> dumbbell().thickness_assumption_m  # the bar: no convex fillet
        0.02
        """
        return thickness_assumption(self.min_wall_thickness_m, self.min_feature_radius_m,
                                    self.min_convex_radius_m)

    def placed(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> Polygon:
        """The polygon rotated by ``yaw`` (radians) about its origin, then moved to (x, y).

        >>> [round(v, 3) for v in l_shape().placed(1.0, 2.0, math.pi / 2).bounds]
        [0.92, 1.94, 1.08, 2.06]
        """
        turned = affinity.rotate(self.polygon, yaw, origin=(0.0, 0.0), use_radians=True)
        return affinity.translate(turned, x, y)

    def geojson(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> dict:
        """The placed polygon as a GeoJSON geometry object (``shapely.geometry.shape`` reads it).

        >>> star().geojson()["type"]
        'Polygon'
        """
        return mapping(self.placed(x, y, yaw))


def round_corners(geometry: Polygon, radius: float,
                  quad_segs: int = DEFAULT_QUAD_SEGS, *,
                  concave_only: bool = False) -> Polygon | MultiPolygon:
    """Round every convex corner (opening) and then every concave corner (closing) by ``radius``
    (``concave_only``: the closing alone).

    Offsets are Clipper2's (through manifold3d), exact up to the polygonal
    arcs: GEOS buffers simplify their input by 1 % of the distance, which
    would move the boundary by tens of micrometres.

    >>> sq = round_corners(box(0, 0, 1, 1), 0.1)
    >>> round(sq.area, 3)  # the unit square loses (4 - π)·0.1² at its corners
    0.991
    """
    if radius <= 0:
        raise InvalidInput(f"fillet radius must be positive, got {radius}")
    poly = orient(geometry, 1.0)
    rings = [np.asarray(poly.exterior.coords)[:-1]]
    rings += [np.asarray(r.coords)[:-1] for r in poly.interiors]
    section = manifold3d.CrossSection(rings, manifold3d.FillRule.Positive)
    for delta in (radius, -radius) if concave_only else (-radius, radius, radius, -radius):
        section = section.offset(delta, manifold3d.JoinType.Round,
                                 circular_segments=4 * quad_segs)
    return _from_rings([np.asarray(r) for r in section.to_polygons()])


def _from_rings(rings: list[np.ndarray]) -> Polygon | MultiPolygon:
    """Shapely geometry from CCW outer rings and CW holes, each hole in the outer containing it."""
    outers = [Polygon(r) for r in rings if Polygon(r).exterior.is_ccw]
    holes = [Polygon(r) for r in rings if not Polygon(r).exterior.is_ccw]
    parts = []
    for outer in outers:
        inside = [h.exterior.coords for h in holes if outer.contains(h.representative_point())]
        parts.append(Polygon(outer.exterior.coords, inside))
    shape = parts[0] if len(parts) == 1 else MultiPolygon(parts)
    return shapely.remove_repeated_points(shape, _DUPLICATE_M)  # Clipper leaves 1e-8 m edges


def normal_chord_thickness(polygon: Polygon, chunk: int = 512) -> float:
    """Shortest chord along the inward normal, from both ends and the middle of every edge.

    >>> round(normal_chord_thickness(box(0, 0, 0.3, 0.02)), 6)
    0.02
    """
    poly = orient(polygon, 1.0)  # exterior CCW, holes CW: the material is on the left
    rings = [poly.exterior, *poly.interiors]
    a = np.vstack([np.asarray(r.coords)[:-1] for r in rings])
    b = np.vstack([np.asarray(r.coords)[1:] for r in rings])
    e = b - a
    normals = np.column_stack([-e[:, 1], e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
    fractions = np.array([0.0, 0.5, 1.0])  # ends with each edge's own normal: both sides
    origin = np.linalg.norm(e, axis=1) >= _SHORT_EDGE_M
    points = (a[origin, None, :] + fractions[None, :, None] * e[origin, None, :]).reshape(-1, 2)
    dirs = np.repeat(normals[origin], len(fractions), axis=0)
    best = math.inf
    for start in range(0, len(points), chunk):
        p, d = points[start:start + chunk, None, :], dirs[start:start + chunk, None, :]
        w = a[None, :, :] - p
        denom = d[..., 0] * e[None, :, 1] - d[..., 1] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / denom
            u = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / denom
        hit = (np.abs(denom) > 1e-15) & (s > 1e-9) & (u >= 0.0) & (u <= 1.0)
        best = min(best, float(np.where(hit, s, np.inf).min()))
    return best


def _finish(name: str, raw: Polygon, fillet: float, quad_segs: int,
            params: dict[str, float | int | str],
            convex_radius: float | None = None, concave_only: bool = False) -> Object2D:
    """Round (``concave_only``: only the concave corners), check, centre and measure a raw
    construction."""
    shape = round_corners(raw, fillet, quad_segs, concave_only=concave_only)
    if not isinstance(shape, Polygon) or shape.is_empty or not shape.is_valid:
        raise InvalidGeometry(
            f"{name}: rounding with fillet {fillet} m gave a {shape.geom_type} "
            f"(valid={shape.is_valid}); expected one valid polygon: fillet too large for the "
            f"parameters {params}"
        )
    holes = len(raw.interiors) if isinstance(raw, Polygon) else 0
    if len(shape.interiors) != holes:
        raise InvalidGeometry(f"{name}: rounding with fillet {fillet} m changed the number of "
                              f"holes from {holes} to {len(shape.interiors)}")
    xmin, ymin, xmax, ymax = shape.bounds
    shape = affinity.translate(shape, -(xmin + xmax) / 2, -(ymin + ymax) / 2)
    thickness = math.floor(normal_chord_thickness(shape) / _THICKNESS_STEP_M + 1e-6)
    thickness *= _THICKNESS_STEP_M
    if not concave_only and thickness < 2 * fillet - _THICKNESS_STEP_M:
        raise InvalidGeometry(
            f"{name}: wall thickness {thickness} m is below twice the fillet radius "
            f"{fillet} m; expected thickness ≥ 2·fillet (a thinner wall has no round rim "
            f"of that radius)"
        )
    return Object2D(name, shape, fillet, round(thickness, 6), _tolerance(fillet, quad_segs),
                    {**params, "fillet_radius": fillet, "quad_segs": quad_segs}, convex_radius)


def _tolerance(fillet: float, quad_segs: int) -> float:
    """Declared distance to the ideal shape: twice the fillets' sagitta (measured: ≤ 1.1×) plus
    the merged-vertex tolerance."""
    return 2 * arc_sagitta(fillet, quad_segs) + _DUPLICATE_M


def arc_sagitta(radius: float, quad_segs: int = DEFAULT_QUAD_SEGS) -> float:
    """Largest gap between an arc of ``radius`` and its inscribed polygon.

    >>> round(arc_sagitta(0.005) * 1e6, 2)  # micrometres
    6.02
    """
    return radius * (1.0 - math.cos(math.pi / (4 * quad_segs)))


def _disc(x: float, y: float, r: float, quad_segs: int, fillet: float) -> Polygon:
    """A polygonal disc whose sagitta is no larger than that of the ρ-fillets."""
    segs = max(quad_segs, math.ceil(quad_segs * math.sqrt(r / fillet)))
    return Point(x, y).buffer(r, quad_segs=segs)


def dumbbell(length: float = 0.18, head_radius: float = 0.035, bar_width: float = 0.02,
             fillet_radius: float = DEFAULT_FILLET_M,
             quad_segs: int = DEFAULT_QUAD_SEGS) -> Object2D:
    """Two discs joined by a bar along x (the classic two-finger caging case).

    >>> round(dumbbell().polygon.bounds[2] * 2, 3)
    0.18
    """
    c = length / 2 - head_radius
    heads = [_disc(x, 0, head_radius, quad_segs, fillet_radius) for x in (-c, c)]
    raw = shapely.union_all([*heads, box(-c, -bar_width / 2, c, bar_width / 2)])
    return _finish("dumbbell", raw, fillet_radius, quad_segs,  # convex parts: the heads
                   {"length": length, "head_radius": head_radius, "bar_width": bar_width},
                   convex_radius=head_radius)


def peanut(left_radius: float = 0.12, right_radius: float = 0.14, neck_width: float = 0.07,
           gap: float = 0.06, fillet_radius: float = 0.05,
           quad_segs: int = DEFAULT_QUAD_SEGS) -> Object2D:
    """Two round heads ``gap`` apart joined by a narrow neck: two fingers cage the neck.

    Only the concave joints are rounded (by ``fillet_radius``): the heads are discs, so
    the surface curves nowhere with a radius below ``fillet_radius``; as a union of discs
    (``min_feature_radius_m``) the neck allows discs of half its width at most.

    >>> p = peanut()
    >>> round(p.polygon.bounds[2] - p.polygon.bounds[0], 3), p.min_feature_radius_m
    (0.58, 0.035)
    """
    cl, cr = -(left_radius + gap / 2), right_radius + gap / 2
    heads = [_disc(cl, 0, left_radius, quad_segs, fillet_radius),
             _disc(cr, 0, right_radius, quad_segs, fillet_radius)]
    raw = shapely.union_all([*heads, box(cl, -neck_width / 2, cr, neck_width / 2)])
    obj = _finish("peanut", raw, fillet_radius, quad_segs,  # convex parts: the heads
                  {"left_radius": left_radius, "right_radius": right_radius,
                   "neck_width": neck_width, "gap": gap},
                  convex_radius=min(left_radius, right_radius), concave_only=True)
    # a union of discs of radius ρ: none wider than the neck fits in it
    return dataclasses.replace(obj, min_feature_radius_m=min(fillet_radius, neck_width / 2))


def l_shape(width: float = 0.12, height: float = 0.16, thickness: float = 0.03,
            fillet_radius: float = DEFAULT_FILLET_M,
            quad_segs: int = DEFAULT_QUAD_SEGS) -> Object2D:
    """An L: a horizontal leg of ``width`` and a vertical leg of ``height``.

    >>> round(l_shape().min_wall_thickness_m, 4)
    0.03
    """
    raw = box(0, 0, width, thickness).union(box(0, 0, thickness, height))
    return _finish("l_shape", raw, fillet_radius, quad_segs,
                   {"width": width, "height": height, "thickness": thickness})


def u_shape(width: float = 0.14, height: float = 0.12, thickness: float = 0.025,
            fillet_radius: float = DEFAULT_FILLET_M,
            quad_segs: int = DEFAULT_QUAD_SEGS) -> Object2D:
    """A U opening towards +y: a base and two arms of equal ``thickness``.

    >>> len(u_shape().polygon.interiors)
    0
    """
    raw = shapely.union_all([box(0, 0, width, thickness), box(0, 0, thickness, height),
                             box(width - thickness, 0, width, height)])
    return _finish("u_shape", raw, fillet_radius, quad_segs,
                   {"width": width, "height": height, "thickness": thickness})


def star(points: int = 5, outer_radius: float = 0.08, inner_radius: float = 0.035,
         fillet_radius: float = DEFAULT_FILLET_M,
         quad_segs: int = DEFAULT_QUAD_SEGS) -> Object2D:
    """A star with ``points`` tips, rounded at tips and valleys.

    >>> star().polygon.contains(Point(0, 0))
    True
    """
    angles = np.pi / 2 + np.arange(2 * points) * np.pi / points
    radii = np.where(np.arange(2 * points) % 2 == 0, outer_radius, inner_radius)
    raw = Polygon(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]))
    return _finish("star", raw, fillet_radius, quad_segs,
                   {"points": points, "outer_radius": outer_radius, "inner_radius": inner_radius})


def gear(teeth: int = 12, root_radius: float = 0.05, tip_radius: float = 0.062,
         tooth_width: float = 0.012, fillet_radius: float = DEFAULT_FILLET_M,
         quad_segs: int = DEFAULT_QUAD_SEGS) -> Object2D:
    """A spur-gear outline: a disc with ``teeth`` tapered teeth (90 % of the base width at the tip).

    >>> round(gear().polygon.bounds[3], 3)
    0.062
    """
    w0, w1 = tooth_width / 2, 0.45 * tooth_width
    r0 = root_radius - tooth_width / 2  # teeth start inside the disc
    tooth = Polygon([(r0, -w0), (tip_radius, -w1), (tip_radius, w1), (r0, w0)])
    parts = [_disc(0, 0, root_radius, quad_segs, fillet_radius)]
    parts += [affinity.rotate(tooth, 360.0 * k / teeth, origin=(0, 0)) for k in range(teeth)]
    return _finish("gear", shapely.union_all(parts), fillet_radius, quad_segs,
                   {"teeth": teeth, "root_radius": root_radius, "tip_radius": tip_radius,
                    "tooth_width": tooth_width})


def key(length: float = 0.13, bow_radius: float = 0.025, hole_radius: float = 0.01,
        shaft_width: float = 0.014, bit_width: float = 0.012,
        bits: tuple[tuple[float, float], ...] = ((0.06, 0.012), (0.085, 0.008)),
        fillet_radius: float = DEFAULT_FILLET_M,
        quad_segs: int = DEFAULT_QUAD_SEGS) -> Object2D:
    """A key: a ring-shaped bow (with a hole), a shaft along x and bits below it.

    ``bits`` are (distance from the bow centre, depth below the shaft) pairs.

    >>> len(key().polygon.interiors)
    1
    """
    parts = [_disc(0, 0, bow_radius, quad_segs, fillet_radius),
             box(0, -shaft_width / 2, length - bow_radius, shaft_width / 2)]
    for x, depth in bits:
        parts.append(box(x - bit_width / 2, -shaft_width / 2 - depth, x + bit_width / 2, 0))
    raw = shapely.union_all(parts).difference(_disc(0, 0, hole_radius, quad_segs, fillet_radius))
    return _finish("key", raw, fillet_radius, quad_segs,
                   {"length": length, "bow_radius": bow_radius, "hole_radius": hole_radius,
                    "shaft_width": shaft_width, "bit_width": bit_width,
                    "bits": str(list(bits))})


OBJECTS_2D: dict[str, Callable[..., Object2D]] = {
    "dumbbell": dumbbell,
    "peanut": peanut,
    "l_shape": l_shape,
    "u_shape": u_shape,
    "star": star,
    "gear": gear,
    "key": key,
}


def make_object2d(name: str, **params: float) -> Object2D:
    """Build a library object by name.

    >>> make_object2d("gear", teeth=10).params["teeth"]
    10
    """
    return build_named(OBJECTS_2D, "2D", name, params)


def build_named(library: Mapping[str, Callable[..., T]], kind: str, name: str,
                params: Mapping[str, float]) -> T:
    """``library[name](**params)``; an unknown name is InvalidInput listing the ``kind`` objects.

    >>> build_named(OBJECTS_2D, "2D", "disc", {})
    Traceback (most recent call last):
    ...
    scan2cage.errors.InvalidInput: unknown 2D object 'disc'; expected one of ['dumbbell', ...
    """
    try:
        builder = library[name]
    except KeyError:
        raise InvalidInput(f"unknown {kind} object {name!r}; expected one of {sorted(library)}") \
            from None
    return builder(**params)
