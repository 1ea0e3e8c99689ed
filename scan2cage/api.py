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
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from shapely.geometry.base import BaseGeometry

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

__all__ = ["build_complex", "cage", "cspace_family", "family_from_polygons", "load_family",
           "read_surface"]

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
                **mesh_options) -> ShapeFamily:
    """The family {P : P⁻ ⊆ P ⊆ P⁺} from files: GeoJSON/WKT (2D) or meshes (3D).

    ``outer`` defaults to ``inner`` (the shape is known exactly). Mixing a 2D
    and a 3D file is rejected. ``finger_radius`` > 0 (metres) gives the family
    of finger centres: for disc fingers (:func:`cspace_family`), with the observed
    ``surface`` (``surface.geojson`` from ``bounds``) as extra barriers; for ball
    fingers, each convex piece dilated (:func:`~scan2cage.geometry.cspace_mesh.dilate_family`).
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
            return cspace_family(inner_shape, outer_shape, r, elements)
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
) -> CageMap:
    """Every caging set of ``family`` for ``fingers`` point fingers (see ``scan2cage.cage``).

    For fingers with a radius, cage their centres around :func:`cspace_family`.
    """
    return solve(build_complex(family, margin), make_dispersion(dispersion, fingers), ceiling,
                 options)
