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
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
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
from scan2cage.perception.grid import Grid
from scan2cage.perception.surface import SurfaceElements

__all__ = ["SurfacePly", "build_complex", "cage", "check_roadmap", "cspace_family",
           "family_from_polygons", "fewest_cells", "load_family", "read_surface",
           "read_surface_ply"]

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


@dataclass(frozen=True)
class SurfacePly:
    """What ``surface.ply`` holds: the triangles with their tolerances, the ROI and z_cut
    they speak for (an element is within w of the object; only the object inside them is
    bounded), and the voxel grid of the bounds' meshes."""

    elements: SurfaceElements
    roi: tuple[float, ...]
    z_cut: float | None
    grid: Grid


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def read_surface_ply(path: str | Path) -> SurfacePly:
    """The observed 3D surface from ``surface.ply`` (as ``bounds`` writes it): triangles
    with a per-face ``tolerance`` property (metres), ASCII or binary, and the header's
    ``roi``, ``z_cut`` and ``grid`` comments."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot be read ({exc})") from exc
    end = data.find(b"end_header")
    stop = data.find(b"\n", end) + 1 if end >= 0 else 0
    lines = data[:stop].decode("ascii", "replace").splitlines() if stop else []
    if not lines or lines[0].strip() != "ply":
        raise InvalidInput(f"{path}: not a PLY file (expected 'ply' on the first line and an "
                           f"'end_header')")

    def bad(what: str) -> InvalidInput:
        return InvalidInput(f"{path}: {what}")

    fmt, comments, elements = None, {}, []
    for line in lines[1:-1]:
        words = line.split()
        if not words:
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "comment" and len(words) >= 2:
            comments[words[1]] = words[2:]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
        elif words[0] not in ("obj_info",):
            raise bad(f"unreadable PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise bad(f"unknown PLY format {fmt!r}")
    if [e[0] for e in elements] != ["vertex", "face"]:
        raise bad(f"expected a 'vertex' and a 'face' element, found "
                  f"{[e[0] for e in elements]}")
    (_, n_vert, vprops), (_, n_face, fprops) = elements
    try:
        vdt = [(p[1], _PLY_TYPES[p[0]]) for p in vprops]
        lists = [p for p in fprops if p[0] == "list"]
        if len(lists) != 1 or lists[0][3] not in ("vertex_indices", "vertex_index"):
            raise KeyError("one list property 'vertex_indices' per face")
        fdt = []
        for p in fprops:
            if p[0] == "list":
                fdt += [("n", _PLY_TYPES[p[1]]), ("v", _PLY_TYPES[p[2]], (3,))]
            else:
                fdt.append((p[1], _PLY_TYPES[p[0]]))
    except (KeyError, IndexError) as exc:
        raise bad(f"unreadable PLY properties ({exc})") from exc
    if not {"x", "y", "z"} <= {n for n, _ in vdt}:
        raise bad("the vertices need x, y and z")
    if "tolerance" not in {n for n, *_ in fdt}:
        raise bad("the faces have no 'tolerance' property (metres each face's points lie "
                  "within of the object)")
    body = data[stop:]
    try:
        if fmt == "ascii":
            rows = body.decode("ascii").split("\n")
            rows = [r for r in rows if r.strip()]
            verts = np.array([r.split() for r in rows[:n_vert]], dtype=float).reshape(
                n_vert, len(vdt))
            faces = np.array([r.split() for r in rows[n_vert:n_vert + n_face]],
                             dtype=float).reshape(n_face, len(fdt) + 2)
            names = [n for n, *_ in vdt]
            v = verts[:, [names.index(c) for c in "xyz"]]
            fnames = []
            for name, *_ in fdt:
                fnames += ["v"] * 3 if name == "v" else [name]
            count = faces[:, fnames.index("n")]
            at = fnames.index("v")
            index, w = faces[:, at:at + 3], faces[:, fnames.index("tolerance")]
            if len(rows) != n_vert + n_face:
                raise ValueError(f"{len(rows)} data lines for {n_vert + n_face} elements")
        else:
            order = "<" if fmt == "binary_little_endian" else ">"
            vd = np.dtype([(n, order + t) for n, t in vdt])
            fd = np.dtype([(n, order + t[0], *t[1:]) for n, *t in fdt])
            if len(body) != n_vert * vd.itemsize + n_face * fd.itemsize:
                raise ValueError("the data size does not match the header (every face must "
                                 "be a triangle)")
            vrec = np.frombuffer(body, vd, n_vert)
            frec = np.frombuffer(body, fd, n_face, offset=n_vert * vd.itemsize)
            v = np.stack([vrec[c].astype(float) for c in "xyz"], axis=1)
            count, index, w = frec["n"], frec["v"], frec["tolerance"].astype(float)
    except (ValueError, UnicodeDecodeError) as exc:
        raise bad(f"unreadable PLY data ({exc})") from exc
    if np.any(count != 3):
        raise bad("every face must be a triangle (3 vertex indices)")
    if not np.all(np.isfinite(v)):
        raise bad("a vertex has a non-finite coordinate")
    if n_face and (index.min() < 0 or index.max() >= n_vert or np.any(index % 1)):
        raise bad(f"face indices must be vertex numbers 0..{n_vert - 1}")
    ok = np.isfinite(w) & (w >= 0)
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        raise bad(f"face {k} has tolerance {w[k]!r}; expected a finite number >= 0 (metres)")
    tri = v[np.asarray(index, dtype=np.int64)]
    try:
        roi = tuple(float(x) for x in comments["roi"])
        z_text = comments["z_cut"]
        z_cut = None if z_text == ["none"] else float(z_text[0])
        g = [float(x) for x in comments["grid"]]
        shape = tuple(int(x) for x in g[4:])
        grid = Grid(origin=np.array(g[:3]), cell=g[3], shape=shape)
        if len(roi) != 6 or len(shape) != 3 or not (g[3] > 0 and all(map(math.isfinite, g))):
            raise ValueError("wrong number of values")
    except (KeyError, IndexError, ValueError) as exc:
        raise bad(f"not a scan2cage surface: the header needs 'comment roi x0 y0 z0 x1 y1 z1', "
                  f"'comment z_cut Z|none' and 'comment grid ox oy oz voxel nx ny nz' "
                  f"({exc!r})") from exc
    return SurfacePly(SurfaceElements(tri, w), roi, z_cut, grid)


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


def load_family(inner: str | Path | None, outer: str | Path | None = None, *,
                finger_radius: float = 0.0, surface: str | Path | None = None,
                simplify_tolerance: float | None = 0.0,
                inspect: Callable[[BaseGeometry], None] | None = None,
                **mesh_options) -> ShapeFamily:
    """The family {P : P⁻ ⊆ P ⊆ P⁺} from files: GeoJSON/WKT (2D) or meshes (3D).

    ``outer`` defaults to ``inner`` (the shape is known exactly). Mixing a 2D
    and a 3D file is rejected. ``finger_radius`` > 0 (metres) gives the family
    of finger centres: for disc fingers (:func:`cspace_family`), with the observed
    ``surface`` (``surface.geojson`` from ``bounds``) as extra barriers; for ball
    fingers, each convex piece dilated (:func:`~scan2cage.geometry.cspace_mesh.dilate_family`),
    or, with ``surface.ply`` from ``bounds`` and that run's ``inner.ply``/``outer.ply``, the
    voxel C-space family ``run`` builds (:func:`_surface_family_3d`; ``inner`` None: P⁻ is
    empty, as ``bounds`` writes no ``inner.ply`` then).
    2D bounds are simplified soundly (P⁻ only shrinks, P⁺ only grows) by
    ``simplify_tolerance`` input units; None: only bounds of more than
    AUTO_SIMPLIFY_VERTICES vertices, by the AUTO_TOLERANCE rule; the family's
    ``notes["bounds_simplified"]`` says what was done. ``inspect`` is called with a 2D P⁻ of
    point fingers before its convex pieces are built, which takes minutes for 10⁵ vertices
    (e.g. to refuse a roadmap too large with :func:`fewest_cells` and :func:`check_roadmap`).
    """
    if inner is None:
        if surface is None or Path(surface).suffix.lower() != ".ply" or outer is None:
            raise InvalidInput("no inner bound: P⁻ may be left out (empty) only for 3D bounds "
                               "with their outer bound and surface.ply")
        return _surface_family_3d(None, Path(outer), Path(surface), check_finger_radius(
            finger_radius), mesh_options)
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
        if Path(surface).suffix.lower() != ".ply":
            raise InvalidInput(f"{surface}: 3D surface barriers are read from surface.ply "
                               f"(as 'bounds' writes it)")
        return _surface_family_3d(paths[0], paths[1] if outer is not None else paths[0],
                                  Path(surface), r, mesh_options)
    from scan2cage.geometry.simplify import load_mesh_family

    with _naming(paths):
        family = load_mesh_family(paths[0], paths[1] if outer is not None else None,
                                  **mesh_options)
    if r == 0:
        return family
    from scan2cage.geometry.cspace_mesh import dilate_family

    return dilate_family(family, r, **({"max_facets": mesh_options["max_facets"]}
                                       if mesh_options.get("max_facets") else {}))


def _surface_family_3d(inner: Path | None, outer: Path, surface: Path, radius: float,
                       mesh_options: dict) -> ShapeFamily:
    """The 3D C-space family from ``bounds`` files, as ``run`` builds it: the meshes read
    back into the voxels they bound (exact), C⁻ = fill(P⁻ ⊕ B(r) ∪ ⋃ E ⊕ B(r − w)) ∩ C⁺ on
    that grid, then its convex pieces
    (:func:`~scan2cage.perception.cspace_volume.volume_cspace_family`)."""
    from scan2cage.geometry.mesh import read_mesh
    from scan2cage.geometry.simplify import SimplifyOptions, load_mesh_family
    from scan2cage.perception.assumptions import SensorAssumptions
    from scan2cage.perception.bounds import Bounds
    from scan2cage.perception.cspace_volume import volume_cspace_family
    from scan2cage.perception.grid import GridSet, voxel_mask

    sp = read_surface_ply(surface)
    if radius == 0:  # every element has w >= 0 = r: none bars anything
        if inner is None:
            raise InvalidGeometry(f"{outer}: no inner bound and finger radius 0: P⁻ is empty")
        family = load_mesh_family(inner, outer, **mesh_options)
        family.notes["surface"] = {"file": str(surface), "elements": len(sp.elements),
                                   "skipped_tolerance_not_below_radius": len(sp.elements)}
        return family
    try:
        opts = SimplifyOptions(**mesh_options)
    except TypeError as exc:
        raise InvalidInput(f"unknown simplification option: {exc}") from exc
    grid = sp.grid
    where = f" (the voxel grid of {surface})"
    p_plus = voxel_mask(read_mesh(outer), grid, f"{outer}{where}")
    p_minus = (np.zeros(grid.shape, dtype=bool) if inner is None else
               voxel_mask(read_mesh(inner), grid, f"{inner}{where}"))
    if (p_minus & ~p_plus).any():
        raise InvalidGeometry(f"{inner} and {outer}: P⁻ is not inside P⁺")
    bounds = Bounds(3, sp.roi, GridSet(grid, p_minus), GridSet(grid, p_plus),
                    SensorAssumptions(voxel_size=grid.cell), np.zeros((0, 3)),
                    {"z_cut_m": sp.z_cut})
    _, family = volume_cspace_family(bounds, radius, sp.elements, opts,
                                     sources=("C⁻ mesh", str(outer)))
    family.notes["surface"] = {"file": str(surface), "elements": len(sp.elements)}
    return family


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
