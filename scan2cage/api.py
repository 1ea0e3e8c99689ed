"""The importable API: shape family → cell complex → solve → cage map with queries.

>>> from shapely.geometry import box
>>> import shapely
>>> dumbbell = shapely.union_all([box(0, 0, 1, 1), box(2, 0, 3, 1), box(0.9, 0.4, 2.1, 0.6)])
>>> result = cage(family_from_polygons(dumbbell), fingers=2)
>>> [round(s.max_dispersion, 6) for s in result.caging_sets]   # d* = H² for square heads of side H
[1.0]
"""

from __future__ import annotations

from pathlib import Path

from scan2cage.cage.cagemap import CageMap
from scan2cage.cage.complex import CellComplex
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.solver import SolverOptions, solve
from scan2cage.cells.planar import build_planar_complex
from scan2cage.errors import InvalidInput
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.planar import family_from_polygons, read_polygon

__all__ = ["build_complex", "cage", "family_from_polygons", "load_family"]

PLANAR_SUFFIXES = {".geojson", ".json", ".wkt"}
MESH_SUFFIXES = {".ply", ".obj", ".stl", ".off"}


def load_family(inner: str | Path, outer: str | Path | None = None, **mesh_options) -> ShapeFamily:
    """The family {P : P⁻ ⊆ P ⊆ P⁺} from files: GeoJSON/WKT (2D) or meshes (3D).

    ``outer`` defaults to ``inner`` (the shape is known exactly). Mixing a 2D
    and a 3D file is rejected.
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
    if kinds == {2}:
        return family_from_polygons(read_polygon(paths[0]),
                                    read_polygon(paths[1]) if outer is not None else None)
    from scan2cage.geometry.simplify import load_mesh_family

    return load_mesh_family(paths[0], paths[1] if outer is not None else None, **mesh_options)


def build_complex(family: ShapeFamily, margin: float = 0.15) -> CellComplex:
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
    margin: float = 0.15,
) -> CageMap:
    """Every caging set of ``family`` for ``fingers`` point fingers (see ``scan2cage.cage``)."""
    return solve(build_complex(family, margin), make_dispersion(dispersion, fingers), ceiling,
                 options)
