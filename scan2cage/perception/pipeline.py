"""A log → sound bounds → files: ``compute_bounds`` and ``write_bounds`` (the ``bounds`` command).

``write_bounds`` fills a temporary directory next to the output and renames
it into place at the end, so a failure never leaves a half-written output.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import resource
import shutil
import time
import tracemalloc
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, box

from scan2cage.errors import InvalidInput
from scan2cage.geometry.planar import polygon_to_geojson
from scan2cage.ingest.loader import open_range_log
from scan2cage.output import commit_dir, json_default, make_temp_dir, write_error
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds, validate_roi
from scan2cage.perception.figure import plot_bounds
from scan2cage.perception.planar import PlanarCarver
from scan2cage.perception.scene_objects import SceneObjects, find_objects
from scan2cage.perception.volume import VolumeCarver

__all__ = ["BOUNDS_FORMAT_VERSION", "SURFACE_PLY_MEANING", "bound_shapes", "compute_bounds",
           "surface_geojson", "write_bounds", "write_mesh_ply", "write_surface_ply"]

BOUNDS_FORMAT_VERSION = 1


def _objects_of(log_path, fixed_frame, topics, max_range, gap_ns,
                max_points: int = 400_000) -> SceneObjects:
    """The objects on the support plane among every frame's returns (``scene_objects``)."""
    clouds = []
    with open_range_log(log_path, fixed_frame, topics, max_range=max_range,
                        max_tf_gap_ns=gap_ns) as src:
        for record in src.records():
            ok = np.isfinite(record.ranges)
            clouds.append(record.origin + record.ranges[ok, None] * record.directions[ok])
    points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    if len(points) > max_points:  # an even sample is enough to find a plane and clusters
        points = points[np.linspace(0, len(points) - 1, max_points).astype(np.int64)]
    return find_objects(points, where=f"{log_path}: no region of interest recorded, and "
                        f"finding the objects in the returns failed")


def compute_bounds(log_path: str | os.PathLike[str], *, roi: Sequence[float] | None = None,
                   fixed_frame: str | None = None,
                   assumptions: SensorAssumptions | None = None,
                   topics: Sequence[str] | None = None, z_cut: float | None = None,
                   max_range: float = math.inf, max_tf_gap: float | None = None,
                   progress: bool = False, scene_object: int = 1) -> Bounds:
    """Stream the range data of ``log_path`` into P⁻ and P⁺ inside ``roi``.

    ``roi`` defaults to the log's ``scan2cage.scene`` metadata, else (3D) to object
    ``scene_object`` (1: the largest) of those found on the support plane, with the
    plane as the height cut unless ``z_cut`` is given
    (:mod:`~scan2cage.perception.scene_objects`, recorded in the stats); ``z_cut``
    (3D) drops everything below that height (a table top); ``max_range``
    is the reach of PointCloud2 sensors, which do not say it; ``max_tf_gap``
    (seconds) the longest span between TF samples a pose may be interpolated
    across (None: derived from the log's TF rate). Raises
    :class:`InvalidInput` when the ROI holds no return.
    """
    a = assumptions or SensorAssumptions()
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    tracemalloc.reset_peak()
    t0 = time.perf_counter()
    try:
        gap_ns = None if max_tf_gap is None else round(max_tf_gap * 1e9)
        with open_range_log(log_path, fixed_frame, topics, max_range=max_range,
                            max_tf_gap_ns=gap_ns) as src:
            report = src.report
            dim = report.dimension
            box_ = roi if roi is not None else (report.scene.roi if report.scene else None)
            scene = None
            if box_ is None and dim == 3:  # find the objects on the support plane
                scene = _objects_of(log_path, fixed_frame, topics, max_range, gap_ns)
                if not 1 <= scene_object <= len(scene.objects):
                    raise InvalidInput(f"{log_path}: object {scene_object} asked for, but "
                                       f"{len(scene.objects)} stand on the support plane")
                box_ = scene.objects[scene_object - 1][0]
                z_cut = scene.z_cut if z_cut is None else z_cut
            if box_ is None:
                raise InvalidInput(f"{log_path}: no region of interest: give one (--roi) or "
                                   f"record it in the log's scan2cage.scene metadata "
                                   f"(`scan2cage info` suggests one)")
            box_ = validate_roi(box_, dim)
            if dim == 2:
                if z_cut is not None:
                    raise InvalidInput("a height cut (z_cut) needs 3D data; this log is 2D")
                carver: PlanarCarver | VolumeCarver = PlanarCarver(box_, a)
            else:
                carver = VolumeCarver(box_, a, z_cut=z_cut, surface_reach=0.0)
            records = src.records()
            if progress:
                from tqdm import tqdm

                records = tqdm(records, desc="bounds", unit="msg")
            for record in records:
                carver.add(record)
            bounds = carver.bounds()
            ingest = report.to_dict()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        if started:
            tracemalloc.stop()
    if len(bounds.points) == 0:
        raise InvalidInput(f"{log_path}: the region of interest {box_} holds no return (used "
                           f"{ingest['messages_used_total']} messages); check --roi and "
                           f"--fixed-frame")
    stats = dict(bounds.stats)
    if scene is not None:
        stats["scene_objects"] = scene.to_dict()
        if len(scene.objects) > 1:
            ingest.setdefault("warnings", []).append(
                f"{len(scene.objects)} objects stand on the support plane; bounded object "
                f"{scene_object} (1: the largest); the others' regions of interest are in "
                f"bounds.json (scene_objects): pass --object K or one as --roi")
    stats["ingest"] = ingest
    stats["fixed_frame"] = ingest["fixed_frame"]
    stats["timings_s"] = {**stats.get("timings_s", {}), "total_s": time.perf_counter() - t0}
    stats["peak_memory_bytes"] = {"traced_python": int(peak),
                                  "max_rss_process": _max_rss_bytes()}
    return dataclasses.replace(bounds, assumptions=a, stats=stats)


def _max_rss_bytes() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def bound_shapes(bounds: Bounds) -> tuple[Any, Any]:
    """(P⁻, P⁺) as exported: 2D shapely geometries clipped to the ROI, 3D trimesh meshes."""
    if bounds.dimension == 2:
        roi = box(*bounds.roi)
        return (bounds.inner.polygons().intersection(roi),
                bounds.outer.polygons().intersection(roi))
    return bounds.inner.mesh(), bounds.outer.mesh()


def _geojson(geom: Any, bound: str) -> dict[str, Any]:
    polys = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon" and not p.is_empty]
    out = polygon_to_geojson(MultiPolygon(polys))
    out["features"][0]["properties"] = {"bound": bound, "units": "m"}
    return out


def surface_geojson(surface: Any) -> dict[str, Any]:
    """The observed surface elements as GeoJSON LineStrings, each with its ``tolerance`` (m)."""
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"tolerance": float(w), "units": "m"},
         "geometry": {"type": "LineString", "coordinates": seg.tolist()}}
        for seg, w in zip(surface.vertices, surface.tolerance, strict=True)]}


#: What ``surface.ply`` holds, for its header and ``bounds.json``.
SURFACE_PLY_MEANING = ("observed surface elements: every point of a face lies within its "
                       "'tolerance' (m) of the object; a face with three equal corners is a "
                       "single return")


def write_mesh_ply(mesh: Any, path: Path) -> None:
    """A triangle mesh as a binary PLY with double-precision vertices: the bounds' corners
    read back exactly (trimesh's PLY export rounds them to float32, which could move P⁺
    inwards and P⁻ outwards by 6e-8 m at 1 m, beyond the 1e-9 m numeric margin)."""
    verts = np.ascontiguousarray(mesh.vertices, dtype="<f8")
    faces = np.zeros(len(mesh.faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    faces["n"] = 3
    faces["v"] = np.asarray(mesh.faces)
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", f"element vertex {len(verts)}",
        "property double x", "property double y", "property double z",
        f"element face {len(faces)}", "property list uchar int vertex_indices",
        "end_header"]) + "\n"
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(verts.tobytes())
        fh.write(faces.tobytes())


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
                write_mesh_ply(mesh, tmp / f"{name}.ply")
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
