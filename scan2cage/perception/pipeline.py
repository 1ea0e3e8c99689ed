"""A log → sound bounds: ``compute_bounds`` (the ``bounds`` command's work).

:func:`~scan2cage.report.bounds_files.write_bounds` writes them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from shapely.geometry import box

from scan2cage.errors import InvalidInput
from scan2cage.ingest.loader import open_range_log
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds, validate_roi
from scan2cage.perception.planar import PlanarCarver
from scan2cage.perception.scene_objects import SceneObjects, find_objects
from scan2cage.perception.volume import VolumeCarver

__all__ = ["bound_shapes", "compute_bounds", "scene_objects_of"]


def scene_objects_of(log_path: str | os.PathLike[str], fixed_frame: str | None = None,
                     topics: Sequence[str] | None = None, max_range: float = math.inf,
                     gap_ns: int | None = None, max_points: int = 400_000) -> SceneObjects:
    """The objects on the support plane among every frame's returns of a 3D range log.

    What :func:`compute_bounds` finds when the log records no ROI, numbered the same
    (``batch`` counts a scene's objects with it); ``gap_ns``: the longest TF gap
    interpolated across (None: derived). Raises InvalidInput as ``find_objects`` does.
    """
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
    t0 = time.perf_counter()
    gap_ns = None if max_tf_gap is None else round(max_tf_gap * 1e9)
    with open_range_log(log_path, fixed_frame, topics, max_range=max_range,
                        max_tf_gap_ns=gap_ns) as src:
        report = src.report
        dim = report.dimension
        box_ = roi if roi is not None else (report.scene.roi if report.scene else None)
        scene = None
        if box_ is None and dim == 3:  # find the objects on the support plane
            scene = scene_objects_of(log_path, fixed_frame, topics, max_range, gap_ns)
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
                f"bounds.json (scene_objects): pass --object K (K = 1 .. "
                f"{len(scene.objects)}) or one as --roi, or run `scan2cage batch` on the "
                f"log's folder for one report per object")
    stats["ingest"] = ingest
    stats["fixed_frame"] = ingest["fixed_frame"]
    stats["timings_s"] = {**stats.get("timings_s", {}), "total_s": time.perf_counter() - t0}
    return dataclasses.replace(bounds, assumptions=a, stats=stats)


def bound_shapes(bounds: Bounds) -> tuple[Any, Any]:
    """(P⁻, P⁺) as exported: 2D shapely geometries clipped to the ROI, 3D trimesh meshes."""
    if bounds.dimension == 2:
        roi = box(*bounds.roi)
        return (bounds.inner.polygons().intersection(roi),
                bounds.outer.polygons().intersection(roi))
    return bounds.inner.mesh(), bounds.outer.mesh()
