"""The importable API: shape family → cell complex → solve → cage map with queries.

>>> from shapely.geometry import box
>>> import shapely
>>> dumbbell = shapely.union_all([box(0, 0, 1, 1), box(2, 0, 3, 1), box(0.9, 0.4, 2.1, 0.6)])
>>> result = cage(family_from_polygons(dumbbell), fingers=2)
>>> [round(s.max_dispersion, 6) for s in result.caging_sets]   # d* = H² for square heads of side H
[1.0]
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import shapely
import shapely.geometry.polygon
from shapely.geometry.base import BaseGeometry

from scan2cage.cage.budget import (
    AUTO_SIMPLIFY_VERTICES,
    AUTO_TOLERANCE,
    MAX_ROADMAP_VERTICES,
    RATE,
    SAY_AFTER_S,
)
from scan2cage.cage.cagemap import CageMap
from scan2cage.cage.complex import CellComplex
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.solver import SolverOptions, solve
from scan2cage.cells.planar import build_planar_complex
from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.cspace import check_finger_radius
from scan2cage.geometry.family import BOX_MARGIN, ShapeFamily
from scan2cage.geometry.planar import family_from_polygons, read_polygon
from scan2cage.perception.cspace_planar import planar_cspace
from scan2cage.perception.surface import SurfaceElements

__all__ = ["build_complex", "cage", "check_roadmap", "cspace_family", "family_from_polygons",
           "fewest_cells", "load_family", "read_surface"]

PLANAR_SUFFIXES = {".geojson", ".json", ".wkt"}
MESH_SUFFIXES = {".ply", ".obj", ".stl", ".off"}


def read_surface(path: str | Path) -> SurfaceElements:
    """Observed surface elements from ``surface.geojson`` (as ``bounds`` writes it):
    LineStrings (segments or polylines) each with a ``tolerance`` property in metres."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise InvalidInput(f"{path}: not a readable GeoJSON file ({exc})") from exc
    features = doc.get("features") if isinstance(doc, dict) else None
    if not isinstance(features, list):
        raise InvalidInput(f"{path}: expected a GeoJSON FeatureCollection of LineStrings")
    segments, tolerances = [], []
    for k, feature in enumerate(features):
        try:
            geometry, w = feature["geometry"], float(feature["properties"]["tolerance"])
            coords = np.asarray(geometry["coordinates"], dtype=float)
            ok = geometry["type"] == "LineString" and coords.ndim == 2 \
                and coords.shape[1] == 2 and len(coords) >= 2
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"{path}: feature {k} is not a LineString with a numeric "
                               f"'tolerance' property ({exc!r})") from exc
        if not ok or not np.all(np.isfinite(coords)) or not (np.isfinite(w) and w >= 0):
            raise InvalidInput(f"{path}: feature {k} needs a 2D LineString with finite "
                               f"coordinates and a tolerance >= 0 m")
        segments.append(np.stack([coords[:-1], coords[1:]], axis=1))
        tolerances.append(np.full(len(coords) - 1, w))
    if not segments:
        return SurfaceElements.empty(2)
    return SurfaceElements(np.concatenate(segments), np.concatenate(tolerances))


def cspace_family(inner: BaseGeometry, outer: BaseGeometry | None, finger_radius: float,
                  surface: SurfaceElements | None = None) -> ShapeFamily:
    """The planar family for disc fingers of ``finger_radius``: C⁻ ⊆ P ⊕ B(r) ⊆ C⁺.

    Formations are finger centres; ``surface`` adds the observed surface's barriers
    (:mod:`scan2cage.perception.cspace_planar`). Radius 0 is the point-finger family.
    """
    r = check_finger_radius(finger_radius)
    if r == 0 and surface is None:
        return family_from_polygons(inner, outer)
    cs = planar_cspace(inner, outer if outer is not None else inner, r, surface)
    if cs.inner.is_empty:
        raise InvalidGeometry(f"C⁻ is empty for finger radius {r} m: nothing is certainly "
                              "within reach of the object")
    family = family_from_polygons(cs.inner, cs.outer)
    family.notes.update({"finger_radius_m": r, "cspace": cs.stats})
    return family


def load_family(inner: str | Path, outer: str | Path | None = None, *,
                finger_radius: float = 0.0, surface: str | Path | None = None,
                simplify_tolerance: float | None = 0.0,
                inspect: Callable[[BaseGeometry], None] | None = None,
                **mesh_options) -> ShapeFamily:
    """The family {P : P⁻ ⊆ P ⊆ P⁺} from files: GeoJSON/WKT (2D) or meshes (3D).

    ``outer`` defaults to ``inner`` (the shape is known exactly). Mixing a 2D
    and a 3D file is rejected. ``finger_radius`` > 0 (metres) gives the family
    of finger centres: for disc fingers (:func:`cspace_family`), with the observed
    ``surface`` (``surface.geojson`` from ``bounds``) as extra barriers; for ball
    fingers, each convex piece dilated (:func:`~scan2cage.geometry.cspace_mesh.dilate_family`).
    2D bounds are simplified soundly (P⁻ only shrinks, P⁺ only grows) by
    ``simplify_tolerance`` input units; None: only bounds of more than
    AUTO_SIMPLIFY_VERTICES vertices, by the AUTO_TOLERANCE rule; the family's
    ``notes["bounds_simplified"]`` says what was done. ``inspect`` is called with a 2D P⁻ of
    point fingers before its convex pieces are built, which takes minutes for 10⁵ vertices
    (e.g. to refuse a roadmap too large with :func:`fewest_cells` and :func:`check_roadmap`).
    """
    paths = [Path(inner)] + ([Path(outer)] if outer is not None else [])
    kinds = set()
    for p in paths:
        suffix = p.suffix.lower()
        if suffix in PLANAR_SUFFIXES:
            kinds.add(2)
        elif suffix in MESH_SUFFIXES:
            kinds.add(3)
        else:
            raise InvalidInput(f"{p}: unknown shape format {suffix!r}; expected GeoJSON/WKT "
                               f"(2D) or PLY/OBJ/STL/OFF (3D)")
    if kinds == {2, 3}:
        raise InvalidInput("mixed dimensions: one bound is 2D (GeoJSON/WKT), the other 3D (mesh)")
    r = check_finger_radius(finger_radius)
    if kinds == {2}:
        inner_shape = read_polygon(paths[0])
        outer_shape = read_polygon(paths[1]) if outer is not None else None
        elements = read_surface(surface) if surface is not None else None
        with _naming(paths):
            simplified = _simplified(inner_shape, outer_shape, simplify_tolerance)
            if simplified is not None:
                inner_shape, outer_shape = simplified.inner, simplified.outer
            if inspect is not None and r == 0 and elements is None:  # P⁻ is what is caged
                inspect(inner_shape)
            family = cspace_family(inner_shape, outer_shape, r, elements)
        if simplified is not None:
            family.notes["bounds_simplified"] = {**simplified.to_dict(),
                                              "automatic": simplify_tolerance is None}
        return family
    if surface is not None:
        raise InvalidInput(f"{surface}: surface barriers are read for 2D families only")
    from scan2cage.geometry.simplify import load_mesh_family

    with _naming(paths):
        family = load_mesh_family(paths[0], paths[1] if outer is not None else None,
                                  **mesh_options)
    if r == 0:
        return family
    from scan2cage.geometry.cspace_mesh import dilate_family

    return dilate_family(family, r, **({"max_facets": mesh_options["max_facets"]}
                                       if mesh_options.get("max_facets") else {}))


def _simplified(inner: BaseGeometry, outer: BaseGeometry | None, tolerance: float | None):
    """The sound simplification of 2D bounds ``load_family`` asks for, or None."""
    from scan2cage.geometry.simplify_planar import simplify_bounds, simplify_to_budget

    outer = inner if outer is None else outer
    if not outer.covers(inner):  # refused as the family is built, not hidden by shrinking
        return None
    if tolerance is None:
        lo_x, lo_y, hi_x, hi_y = outer.bounds
        size = max(hi_x - lo_x, hi_y - lo_y)
        first, largest = AUTO_TOLERANCE
        return simplify_to_budget(inner, outer, AUTO_SIMPLIFY_VERTICES, first * size,
                                  largest * size)
    return simplify_bounds(inner, outer, tolerance) if tolerance > 0 else None


def fewest_cells(inner: BaseGeometry) -> int:
    """A lower bound on the cells of a 2D family's complex, from its P⁻ (C⁻) ``inner`` alone.

    Every corner of ``inner`` (a left turn of its counter-clockwise outline) is a reflex
    corner of the free space around it, and a convex partition resolves at most two with
    each cut, each cut adding a cell except the first one reaching each of the k parts (the
    free space's holes): at least ⌈r/2⌉ + 1 − k cells for r corners. Cheap: counted before
    the family's convex pieces are built.

    >>> from shapely.geometry import box
    >>> fewest_cells(box(0, 0, 1, 1)), build_complex(family_from_polygons(box(0, 0, 1, 1))).n_cells
    (2, 4)
    """
    parts = shapely.get_parts(inner)
    corners = 0
    for poly in parts:
        xy = np.asarray(shapely.geometry.polygon.orient(poly, 1.0).exterior.coords)[:-1]
        if len(xy) < 3:
            continue
        a, b = np.roll(xy, 1, axis=0) - xy, np.roll(xy, -1, axis=0) - xy
        corners += int(np.count_nonzero(b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0] > 0))
    return max((corners + 1) // 2 + 1 - len(parts), 1)


def check_roadmap(n_cells: int, fingers: int, symmetric: bool, ceiling: float | None,
                  limit: float = MAX_ROADMAP_VERTICES, at_least: bool = False) -> tuple[int, float]:
    """(roadmap vertices before pruning, estimated seconds); InvalidInput when there would be
    more than ``limit`` vertices and no ``ceiling`` prunes them (``at_least``: ``n_cells`` is
    a lower bound, so is the count)."""
    from scan2cage.cage.roadmap import vertex_count

    count = vertex_count(n_cells, fingers, symmetric)
    seconds = count * fingers / RATE
    if ceiling is None and count > limit:
        more = "at least " if at_least else ""
        raise InvalidInput(
            f"{fingers} fingers in {more}{n_cells} cells make a roadmap of {more}{count:.3g} "
            f"vertices, more than the {limit:.3g} that can be solved (about "
            f"{_duration(seconds)} and {count * (fingers + 2) * 8 / 1e9:.3g} GB); give "
            f"--ceiling or --max-opening (vertices above it are never built), fewer fingers, "
            f"or a larger --simplify-tolerance (2D; fewer cells)")
    return count, seconds


def _duration(seconds: float) -> str:
    """'40 s', '12 min', '3.5 h', '2.1e+05 years' for an estimate."""
    for unit, size in (("years", 3.15e7), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.2g} {unit}"
    return f"{seconds:.2g} s"


@contextmanager
def _naming(paths: list[Path]) -> Iterator[None]:
    """A geometry error about the bounds together (P⁻ not inside P⁺) names their files."""
    try:
        yield
    except InvalidGeometry as exc:
        if any(str(p) in str(exc) for p in paths):
            raise
        names = " and ".join(dict.fromkeys(str(p) for p in paths))
        raise type(exc)(f"{names}: {exc}") from exc


def build_complex(family: ShapeFamily, margin: float = BOX_MARGIN) -> CellComplex:
    """The cell complex of box \\ P⁻ cut along P⁺ (2D or 3D by the family's dimension)."""
    if family.dimension == 2:
        return build_planar_complex(family, margin)
    if family.dimension == 3:
        from scan2cage.cells.spatial import build_spatial_complex

        return build_spatial_complex(family, margin)
    raise InvalidInput(f"families of dimension {family.dimension} are not supported")


def cage(
    family: ShapeFamily,
    fingers: int,
    dispersion: str = "pairwise",
    ceiling: float | None = None,
    options: SolverOptions | None = None,
    margin: float = BOX_MARGIN,
    max_roadmap: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> CageMap:
    """Every caging set of ``family`` for ``fingers`` point fingers (see ``scan2cage.cage``).

    For fingers with a radius, cage their centres around :func:`cspace_family`.
    ``max_roadmap``: refuse (InvalidInput, with an estimate) a roadmap of more vertices
    without a ceiling, checked on a lower bound of the cells before the complex is built
    and on their number after; ``progress`` receives a line per stage of a long solve.
    """
    disp = make_dispersion(dispersion, fingers)
    if max_roadmap is not None and family.dimension == 2:
        check_roadmap(fewest_cells(family.inner_shape), fingers, disp.symmetric, ceiling,
                      max_roadmap, at_least=True)
    cx = build_complex(family, margin)
    count, seconds = check_roadmap(cx.n_cells, fingers, disp.symmetric, ceiling,
                                   max_roadmap if max_roadmap is not None else np.inf)
    if progress is not None and seconds >= SAY_AFTER_S:
        bound = "before pruning by the ceiling, " if ceiling is not None else ""
        progress(f"{cx.n_cells} cells, {count:,} roadmap vertices ({bound}about "
                 f"{_duration(seconds)} to solve)")
    return solve(cx, disp, ceiling, options)
