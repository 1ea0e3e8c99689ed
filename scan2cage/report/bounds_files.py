"""The ``bounds`` folder: P⁻ and P⁺ as files, ``bounds.json`` and ``bounds.png``.

:func:`write_bounds` fills a temporary directory next to the output and renames
it into place at the end, so a failure never leaves a half-written output.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import trimesh
from shapely.geometry import MultiPolygon

from scan2cage.geometry.planar import polygon_to_geojson
from scan2cage.output import commit_dir, json_default, make_temp_dir, write_error
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.pipeline import bound_shapes
from scan2cage.report.plot_bounds import plot_bounds

__all__ = ["BOUNDS_FORMAT_VERSION", "SURFACE_PLY_MEANING", "surface_geojson", "write_bounds",
           "write_ply", "write_surface_ply"]

BOUNDS_FORMAT_VERSION = 1


def _geojson(geom: Any, bound: str) -> dict[str, Any]:
    polys = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon" and not p.is_empty]
    out = polygon_to_geojson(MultiPolygon(polys))
    out["features"][0]["properties"] = {"bound": bound, "units": "m"}
    return out


def surface_geojson(surface: Any) -> dict[str, Any]:
    """The observed surface elements as GeoJSON LineStrings, each with its ``tolerance`` (m).

    A slice's triangles (k, 3, 2) are written as closed rings a, b, c, a: read back
    (``api.read_surface``) they give their edges, a part of each barrier (sound).
    """
    verts = np.asarray(surface.vertices)
    if verts.ndim == 3 and verts.shape[1] == 3:
        verts = np.concatenate([verts, verts[:, :1]], axis=1)
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"tolerance": float(w), "units": "m"},
         "geometry": {"type": "LineString", "coordinates": seg.tolist()}}
        for seg, w in zip(verts, surface.tolerance, strict=True)]}


def write_ply(mesh: trimesh.Trimesh, path: str | os.PathLike[str]) -> None:
    """Write ``mesh`` as a binary PLY with float64 vertices: the bounds exactly as computed.

    trimesh writes float32 vertices, which rounds a vertex by up to 2⁻²⁴ of its coordinate
    (6 µm at 100 m from the fixed frame's origin) in any direction, so P⁻ could grow out
    of the object. Every PLY reader (Open3D, trimesh, MeshLab) reads ``double`` properties.

    >>> import tempfile
    >>> box = trimesh.creation.box(extents=(1, 1, 1))
    >>> box.vertices += [100.0 + 1e-9, 0, 0]
    >>> with tempfile.TemporaryDirectory() as d:
    ...     write_ply(box, f"{d}/b.ply")
    ...     back = trimesh.load(f"{d}/b.ply", process=False)
    >>> np.array_equal(back.vertices, box.vertices), np.array_equal(back.faces, box.faces)
    (True, True)
    """
    vertices = np.ascontiguousarray(mesh.vertices, dtype="<f8")
    faces = np.asarray(mesh.faces)
    packed = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    packed["n"] = 3
    packed["i"] = faces
    header = (f"ply\nformat binary_little_endian 1.0\ncomment scan2cage, metres\n"
              f"element vertex {len(vertices)}\nproperty double x\nproperty double y\n"
              f"property double z\nelement face {len(faces)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vertices.tobytes())
        fh.write(packed.tobytes())


#: What ``surface.ply`` holds, for its header and ``bounds.json``.
SURFACE_PLY_MEANING = ("observed surface elements: every point of a face lies within its "
                       "'tolerance' (m) of the object; a face with three equal corners is a "
                       "single return")


def write_surface_ply(surface: Any, path: Path, bounds: Bounds) -> None:
    """The 3D observed surface as a binary PLY: a ``tolerance`` (double, metres) per face,
    vertices as doubles (the triangles read back bit for bit), each element its own
    vertices (a single return: one vertex, the face's three indices equal).

    The header's comments give what the elements describe and what a reader needs to
    build the C-space family from them with the bounds' meshes: the ROI and z_cut (an
    element speaks only for the object inside them) and the voxel grid of
    ``inner.ply``/``outer.ply`` (:func:`scan2cage.api.read_surface`).
    """
    tri = np.ascontiguousarray(surface.vertices, dtype="<f8").reshape(-1, 3, 3)
    point = np.all(tri == tri[:, :1], axis=(1, 2))
    start = np.concatenate([[0], np.cumsum(np.where(point, 1, 3))[:-1]]).astype(np.int64)
    index = start[:, None] + np.where(point[:, None], 0, np.arange(3)[None, :])
    keep = np.ones((len(tri), 3), dtype=bool)
    keep[point, 1:] = False
    verts = tri[keep]  # row-major: each element's kept corners in order
    grid = bounds.outer.grid
    z_cut = bounds.stats.get("z_cut_m")

    def nums(values: Any) -> str:
        return " ".join(repr(float(x)) for x in values)

    header = "\n".join([
        "ply", "format binary_little_endian 1.0",
        f"comment scan2cage surface: {SURFACE_PLY_MEANING}",
        f"comment roi {nums(bounds.roi)}",
        f"comment z_cut {'none' if z_cut is None else repr(float(z_cut))}",
        f"comment grid {nums(grid.origin)} {float(grid.cell)!r} "
        f"{' '.join(str(int(n)) for n in grid.shape)}",
        f"element vertex {len(verts)}",
        "property double x", "property double y", "property double z",
        f"element face {len(tri)}",
        "property list uchar int vertex_indices", "property double tolerance",
        "end_header"]) + "\n"
    faces = np.zeros(len(tri), dtype=[("n", "u1"), ("v", "<i4", (3,)), ("w", "<f8")])
    faces["n"] = 3
    faces["v"] = index
    faces["w"] = np.asarray(surface.tolerance, dtype="<f8")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.ascontiguousarray(verts, dtype="<f8").tobytes())
        fh.write(faces.tobytes())


def write_bounds(bounds: Bounds, out_dir: str | os.PathLike[str], *,
                 extra: Callable[[Path], Any] | None = None) -> Path:
    """Write ``inner``/``outer`` (.geojson in 2D, .ply in 3D), ``bounds.json`` and ``bounds.png``,
    and the observed surface with each element's tolerance (``surface.geojson``, 2D;
    ``surface.ply``, 3D: :func:`write_surface_ply`).
    ``extra`` writes more into the finished folder before it is put in place (the
    ``bounds`` command's scene.mcap), so its failure too leaves nothing.

    An existing ``out_dir`` is replaced only once everything is written.
    """
    out = Path(out_dir)
    tmp = make_temp_dir(out)
    try:
        inner, outer = bound_shapes(bounds)
        files: dict[str, str | None] = {}
        notes: dict[str, Any] = {}
        if bounds.dimension == 2:
            for name, geom in (("inner", inner), ("outer", outer)):
                (tmp / f"{name}.geojson").write_text(json.dumps(_geojson(geom, name)))
                files[name] = f"{name}.geojson"
            measures = {"inner_area_m2": inner.area, "outer_area_m2": outer.area}
            if bounds.surface is not None:
                (tmp / "surface.geojson").write_text(json.dumps(surface_geojson(bounds.surface)))
                files["surface"] = "surface.geojson"
        else:
            for name, mesh in (("inner", inner), ("outer", outer)):
                if len(mesh.faces) == 0:  # no file: a PLY of 0 vertices is one many readers
                    files[name] = None    # (Open3D) refuse; bounds.json says it is empty
                    continue
                write_ply(mesh, tmp / f"{name}.ply")
                files[name] = f"{name}.ply"
            measures = {"inner_volume_m3": float(abs(inner.volume)) if len(inner.faces) else 0.0,
                        "outer_volume_m3": float(abs(outer.volume)) if len(outer.faces) else 0.0}
            if bounds.surface is not None:
                write_surface_ply(bounds.surface, tmp / "surface.ply", bounds)
                files["surface"] = "surface.ply"
                notes["surface_file"] = {
                    "file": "surface.ply", "meaning": SURFACE_PLY_MEANING,
                    "elements": len(bounds.surface),
                    "rests_on": ("surface_continuity (triangles of grid-neighbouring returns; "
                                 "single returns need no assumption)"
                                 if bounds.assumptions.surface_continuity else
                                 "nothing: single returns only (surface_continuity off)")}
        doc = {
            "format": "scan2cage.bounds", "version": BOUNDS_FORMAT_VERSION,
            "dimension": bounds.dimension, "units": "m", "roi": list(bounds.roi),
            "files": files, "assumptions": bounds.assumptions.to_dict(),
            "exported": measures, **notes, **bounds.stats,
        }
        (tmp / "bounds.json").write_text(json.dumps(doc, indent=2, default=json_default))
        plot_bounds(bounds, tmp / "bounds.png")
        if extra is not None:
            extra(tmp)
        commit_dir(tmp, out, "bounds")
    except OSError as exc:  # a full disk, a folder gone read-only
        shutil.rmtree(tmp, ignore_errors=True)
        raise write_error(out, exc) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
