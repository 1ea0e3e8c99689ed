"""One entry point for the ``bounds`` command: range logs and colour-only logs alike.

:func:`bounds_from_log` looks at the log's topics
(:func:`~scan2cage.ingest.loader.log_data_kind`) and sends range data
(LaserScan, PointCloud2, depth Image) to
:func:`~scan2cage.perception.pipeline.compute_bounds`, and a log of colour
images only to :func:`~scan2cage.multiview.pipeline.multiview_bounds`. Range
data wins when a log holds both. Either way the result is the same
:class:`~scan2cage.perception.bounds.Bounds`, with ``stats["data_kind"]``
saying which path ran; :func:`~scan2cage.report.bounds_files.write_bounds`
writes it. The range path's peak memory is measured here (``tracemalloc`` traces
the whole process), not in the carvers.
"""

from __future__ import annotations

import dataclasses
import math
import os
import resource
import tracemalloc
from collections.abc import Sequence
from typing import Any

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.ingest.loader import log_data_kind
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds

__all__ = ["bounds_from_log"]


def bounds_from_log(log_path: str | os.PathLike[str], fixed_frame: str | None = None,
                    roi: Sequence[float] | None = None,
                    assumptions: SensorAssumptions | None = None, *,
                    topics: Sequence[str] | None = None, z_cut: float | None = None,
                    max_range: float = math.inf, max_tf_gap: float | None = None,
                    progress: bool = False, multiview: Any = None,
                    scene_object: int = 1, threads: int | None = None,
                    kind: str | None = None) -> Bounds:
    """P⁻ and P⁺ of the object in ``roi`` from whatever the log holds.

    ``roi`` and ``fixed_frame`` default to the log's ``scan2cage.scene``
    metadata; ``topics`` restricts (and so decides) the data used.
    ``max_tf_gap`` (seconds; None: derived from the log's TF rate) bounds pose
    interpolation for both. ``max_range`` and ``progress`` apply to range data, ``multiview`` (a
    :class:`~scan2cage.multiview.pipeline.MultiviewOptions`) to colour logs;
    ``z_cut`` to both (3D); ``scene_object`` picks which object on the support plane is
    bounded (1: the largest) when a 3D range log records no ROI; ``threads`` sizes the
    multi-view thread pools ``multiview`` leaves unset (None: every CPU); ``kind``
    (``"range"`` or ``"colour"``) is the log's kind when the caller has probed it already. Raises
    :class:`~scan2cage.errors.InvalidInput` when the log has neither usable range data
    nor colour images with a CameraInfo, naming each topic and why.

    >>> import tempfile, pathlib
    >>> from scan2cage.ingest.writer import Ros2LogWriter
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "tf_only.mcap"
    >>> with Ros2LogWriter(path) as log:
    ...     log.write("/tf", "tf2_msgs/msg/TFMessage", {"transforms": []}, 0)
    >>> bounds_from_log(path)
    Traceback (most recent call last):
    ...
    scan2cage.errors.InvalidInput: ...: no range data (...) and no colour images (...) ...
    """
    if not max_range > 0:  # a reach, checked here: the readers would blame the first message
        raise InvalidInput(f"max_range must be a reach in metres > 0 (inf: unlimited), got "
                           f"{max_range!r}")
    try:
        bounds, kind = _bounds(log_path, fixed_frame, roi, assumptions, topics, z_cut,
                               max_range, max_tf_gap, progress, multiview, scene_object,
                               threads, kind)
    except InvalidGeometry as exc:  # e.g. scans contradicting the assumptions: name the log
        if str(log_path) in str(exc):
            raise
        raise type(exc)(f"{log_path}: {exc}") from exc
    return dataclasses.replace(bounds, stats={**bounds.stats, "data_kind": kind})


def _bounds(log_path, fixed_frame, roi, assumptions, topics, z_cut, max_range, max_tf_gap,
            progress, multiview, scene_object, threads, kind) -> tuple[Bounds, str]:
    """``bounds_from_log``'s work: the bounds and the log's kind of data."""
    kind = kind or log_data_kind(log_path, topics)
    if kind == "range":
        from scan2cage.perception.pipeline import compute_bounds

        started = not tracemalloc.is_tracing()
        if started:
            tracemalloc.start()
        tracemalloc.reset_peak()
        try:
            bounds = compute_bounds(log_path, roi=roi, fixed_frame=fixed_frame,
                                    assumptions=assumptions, topics=topics, z_cut=z_cut,
                                    max_range=max_range, max_tf_gap=max_tf_gap,
                                    progress=progress, scene_object=scene_object)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            if started:
                tracemalloc.stop()
        rss = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
        bounds = dataclasses.replace(bounds, stats={
            **bounds.stats,
            "peak_memory_bytes": {"traced_python": int(peak), "max_rss_process": rss}})
    else:
        from scan2cage.multiview.pipeline import MultiviewOptions, multiview_bounds

        options = multiview or MultiviewOptions()
        if topics:
            options = dataclasses.replace(options, topics=tuple(topics))
        if max_tf_gap is not None:
            options = dataclasses.replace(options, max_tf_gap_ns=round(max_tf_gap * 1e9))
        options = _with_threads(options, threads)
        bounds = multiview_bounds(log_path, fixed_frame=fixed_frame, roi=roi,
                                  assumptions=assumptions, options=options, z_cut=z_cut)
    return bounds, kind


def _with_threads(options: Any, threads: int | None) -> Any:
    """``options`` (MultiviewOptions) with ``threads`` for each pool it leaves unset."""
    if threads is None:
        return options
    if options.sfm.num_threads is None:
        options = dataclasses.replace(
            options, sfm=dataclasses.replace(options.sfm, num_threads=threads))
    if options.dense is not None and options.dense.num_threads is None:
        options = dataclasses.replace(
            options, dense=dataclasses.replace(options.dense, num_threads=threads))
    return options
