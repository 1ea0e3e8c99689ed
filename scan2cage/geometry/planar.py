"""2D shapes: read GeoJSON or WKT, check them, fill holes, split into convex pieces."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, mapping, shape
from shapely.geometry.base import BaseGeometry
from shapely.validation import explain_validity

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.convex_partition import polygon_pieces
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope

__all__ = [
    "check_polygonal",
    "family_from_polygons",
    "fill_holes",
    "polygon_to_geojson",
    "read_polygon",
]

_GEOJSON_GEOMETRIES = {"Polygon", "MultiPolygon", "GeometryCollection"}
#: Coordinates from this size on are refused: squared distances of them overflow
_LARGEST = 1e150


def _geojson_geometries(obj: object, where: str) -> list[BaseGeometry]:
    if not isinstance(obj, dict) or "type" not in obj:
        raise InvalidInput(f"{where}: expected a GeoJSON object with a 'type'")
    kind = obj["type"]
    if not isinstance(kind, str):
        raise InvalidInput(f"{where}: 'type' is {type(kind).__name__} {kind!r:.40}; expected a "
                           f"string such as \"Polygon\"")
    if kind == "FeatureCollection":
        feats = obj.get("features")
        if not isinstance(feats, list):
            raise InvalidInput(f"{where}: FeatureCollection without a 'features' list")
        return [g for i, f in enumerate(feats)
                for g in _geojson_geometries(f, f"{where} feature {i}")]
    if kind == "Feature":
        if obj.get("geometry") is None:
            raise InvalidInput(f"{where}: Feature without geometry")
        return _geojson_geometries(obj["geometry"], where)
    if kind not in _GEOJSON_GEOMETRIES:
        raise InvalidGeometry(f"{where}: geometry type {kind!r}; expected Polygon or MultiPolygon")
    try:
        return [shape(obj)]
    except Exception as exc:  # shapely raises several types for malformed coordinates
        raise InvalidGeometry(f"{where}: malformed {kind} coordinates ({exc})") from exc


def read_polygon(path: str | Path) -> BaseGeometry:
    """A polygonal shape from a GeoJSON (.geojson/.json) or WKT (.wkt) file, checked.

    Raises InvalidGeometry for empty, non-finite, self-intersecting, 3D or
    non-polygonal input, naming the file.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot read ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise InvalidInput(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); expected "
                           f"a GeoJSON or WKT text file") from exc
    with warnings.catch_warnings():  # NaN coordinates: refused below with the file's name,
        warnings.simplefilter("ignore", RuntimeWarning)  # not after a RuntimeWarning first
        return check_polygonal(_parse_polygon_text(path, text), str(path))


def _parse_polygon_text(path: Path, text: str) -> list[BaseGeometry]:
    """The geometries of a GeoJSON or WKT text, not yet checked."""
    if path.suffix.lower() == ".wkt":
        try:
            geoms = [shapely.from_wkt(text.strip())]
        except shapely.errors.ShapelyError as exc:
            raise InvalidInput(f"{path}: not valid WKT ({exc})") from exc
    else:
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InvalidInput(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
        except RecursionError as exc:
            raise InvalidInput(f"{path}: JSON nested too deeply to be GeoJSON") from exc
        try:
            geoms = _geojson_geometries(obj, str(path))
        except RecursionError as exc:
            raise InvalidInput(f"{path}: GeoJSON features nested too deeply") from exc
    return geoms


def check_polygonal(geoms: list[BaseGeometry], where: str) -> BaseGeometry:
    """Union of ``geoms`` after checking each is a finite, valid, 2D polygonal geometry."""
    parts: list[BaseGeometry] = []
    for geom in geoms:
        for part in shapely.get_parts(geom):
            if part.is_empty:
                continue
            if not isinstance(part, Polygon):
                raise InvalidGeometry(f"{where}: found a {part.geom_type}; expected polygons only")
            if shapely.has_z(part):
                raise InvalidGeometry(f"{where}: polygon has z coordinates; mixed dimensions "
                                      "(2D input must be planar)")
            coords = shapely.get_coordinates(part)
            if not np.isfinite(coords).all():
                raise InvalidGeometry(f"{where}: polygon has non-finite coordinates")
            if np.abs(coords).max() >= _LARGEST:  # their squares would overflow
                raise InvalidGeometry(f"{where}: polygon coordinates reach "
                                      f"{np.abs(coords).max():.3g}; expected below {_LARGEST:g}")
            if not part.is_valid:
                raise InvalidGeometry(f"{where}: invalid polygon: {explain_validity(part)}")
            if part.area <= 0.0:
                raise InvalidGeometry(f"{where}: polygon has zero area")
            parts.append(part)
    if not parts:
        raise InvalidGeometry(f"{where}: no polygon with positive area")
    return shapely.union_all(parts)


def fill_holes(geom: BaseGeometry) -> BaseGeometry:
    """The geometry with every enclosed hole filled (a finger outside can never get in).

    A hole whose ring touches the exterior ring, directly or through holes touching each
    other, is open at a pinch: a finger passes through the touching point (touching the
    object is allowed), so it is kept (docs/design.md, 'One finger at a time').

    >>> ring = Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (3, 1), (3, 3), (1, 3)]])
    >>> fill_holes(ring).area
    16.0
    >>> pinched = Polygon([(0, 0), (4, 0), (4, 2), (3, 2), (3, 3), (4, 3), (4, 4), (0, 4)],
    ...                   [[(1, 1), (3, 1), (3, 2), (2, 2), (2, 3), (1, 3)]])  # touch at (3, 2)
    >>> pinched.is_valid, fill_holes(pinched).area == pinched.area
    (True, True)
    """
    polys = [_fill_enclosed(p) for p in shapely.get_parts(geom) if isinstance(p, Polygon)]
    return shapely.union_all(polys)


def _fill_enclosed(poly: Polygon) -> Polygon:
    """``poly`` without its enclosed holes (see ``fill_holes``)."""
    holes = list(poly.interiors)
    if not holes:
        return poly
    tree = shapely.STRtree(holes)
    stack = [int(i) for i in tree.query(poly.exterior, predicate="intersects")]
    opened = set(stack)
    while stack:
        for j in tree.query(holes[stack.pop()], predicate="intersects"):
            if int(j) not in opened:
                opened.add(int(j))
                stack.append(int(j))
    return Polygon(poly.exterior, [holes[i] for i in sorted(opened)])


def polygon_to_geojson(geom: BaseGeometry) -> dict:
    """A GeoJSON FeatureCollection holding ``geom`` as one MultiPolygon feature."""
    if isinstance(geom, Polygon):
        geom = MultiPolygon([geom])
    return {
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "properties": {}, "geometry": mapping(geom)}],
    }


def _pieces(geom: BaseGeometry) -> tuple[ConvexPolytope, ...]:
    return tuple(ConvexPolytope.from_points(np.asarray(p.exterior.coords)[:-1])
                 for p in polygon_pieces(geom))


def family_from_polygons(
    inner: BaseGeometry, outer: BaseGeometry | None = None, *, rel_tol: float = 1e-9
) -> ShapeFamily:
    """The 2D family {P : inner ⊆ P ⊆ outer}, holes filled; outer defaults to inner.

    Raises InvalidGeometry when inner is not inside outer (beyond ``rel_tol``
    of inner's area), with where the violation is.
    """
    inner_f = fill_holes(inner)
    if inner_f.is_empty or inner_f.area <= 0.0:
        raise InvalidGeometry("the inner bound P⁻ is empty")
    if outer is None:
        pieces = _pieces(inner_f)
        return ShapeFamily(2, pieces, pieces, inner_f, inner_f)
    outer_f = fill_holes(outer)
    outside = inner_f.difference(outer_f)
    if outside.area > rel_tol * inner_f.area:
        p = outside.representative_point()
        raise InvalidGeometry(
            f"P⁻ is not inside P⁺: {outside.area:.3g} of P⁻'s area {inner_f.area:.3g} lies "
            f"outside P⁺ (e.g. at {p.x:.6g}, {p.y:.6g})"
        )
    return ShapeFamily(2, _pieces(inner_f), _pieces(outer_f), inner_f, outer_f)
