"""What a log holds, before any bound is made: ``scan2cage info LOG``.

Topics (type, encoding, message count), the time span, the TF tree (each
edge with its sample count, static or not), the sensors' frames and range
limits, and — read through the same ingest as ``bounds`` — the extent of the
returns in the fixed frame, with a suggested ``--roi`` and neighbour gap.

The suggestions are starting points, not assumptions the bounds may rest on:

* ``--roi``: the box of every return, grown on each side by
  ``ROI_MARGIN`` × its largest side (P⁺ must fit inside the ROI with room
  around it; a log of a whole room gives the room, to be narrowed by hand);
* neighbour gap: ``GAP_FACTOR`` × the median distance between neighbouring
  returns of one scan (neighbouring beams in 2D, the rays' triangles in 3D),
  which grows with the scene's ranges: an indoor map gets a larger gap than
  a tabletop object;
* 3D: the objects standing on the largest horizontal plane, each with its
  ``--roi`` and ``--z-cut`` (:mod:`~scan2cage.perception.scene_objects`; what
  ``bounds`` and ``run`` use for the largest one when the log records no ROI).

Example:
    >>> import tempfile, pathlib
    >>> from scan2cage.ingest.writer import Ros2LogWriter
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "scan.mcap"
    >>> with Ros2LogWriter(path) as log:
    ...     log.write("/scan", "sensor_msgs/msg/LaserScan",
    ...               {"header": {"frame_id": "laser"}, "angle_min": 0.0, "angle_max": 0.1,
    ...                "angle_increment": 0.1, "range_max": 5.0, "ranges": [1.0, 1.0]}, 0)
    >>> doc = log_info(path)
    >>> doc["topics"]["/scan"]["count"], doc["returns"]["count"], doc["returns"]["fixed_frame"]
    (1, 2, 'laser')
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.ingest.depthimage import DEPTH_ENCODINGS
from scan2cage.ingest.loader import SCENE_METADATA, open_range_log
from scan2cage.ingest.records import PlanarScan, RayBundle
from scan2cage.ingest.source import LogSource, open_log
from scan2cage.perception.scene_objects import find_objects

__all__ = ["GAP_FACTOR", "ROI_MARGIN", "format_info", "log_info"]

ROI_MARGIN = 0.1
GAP_FACTOR = 3.0
_SPACINGS_PER_SCAN = 2000  # neighbour distances kept per scan for the median
_SAMPLE_PER_FRAME = 100_000  # 3D returns per frame kept to look for objects on a plane
_SENSORS = ("sensor_msgs/LaserScan", "sensor_msgs/PointCloud2", "sensor_msgs/Image")


def log_info(path: str | os.PathLike[str], fixed_frame: str | None = None,
             topics: Sequence[str] | None = None, max_range: float = float("inf")
             ) -> dict[str, Any]:
    """A JSON-ready description of the log at ``path`` (see the module's docstring).

    The log itself must open (else InvalidInput); a log whose range data cannot be read
    (none, no TF to the fixed frame, ...) still gets its topics and TF tree, with
    ``returns`` = ``{"error": why}``.
    """
    with open_log(path) as log:
        doc: dict[str, Any] = {
            "path": str(log.path), "format": log.profile,
            "topics": {t: {"type": c.schema_name, "encoding": c.message_encoding,
                           "count": c.message_count} for t, c in sorted(log.channels.items())},
            "time_span": _time_span(log.time_span_ns),
            "tf": _tf_tree(log),
            "sensors": _sensors(log),
            "scene_metadata": log.metadata().get(SCENE_METADATA),
            "damage": log.damage,
        }
    frames = set(doc["tf"]["frames"])
    frames.update(f for s in doc["sensors"].values() for f in s["frames"])
    doc["frames"] = sorted(frames - {""})
    try:
        doc["returns"] = _returns(path, fixed_frame, topics, max_range)
    except InvalidInput as err:
        doc["returns"] = {"error": str(err)}
    return doc


def _time_span(span: tuple[int, int] | None) -> dict[str, Any] | None:
    if span is None:
        return None
    return {"start_ns": span[0], "end_ns": span[1], "duration_s": (span[1] - span[0]) * 1e-9}


def _tf_tree(log: LogSource) -> dict[str, Any]:
    """Edges parent → child of /tf and /tf_static with their sample counts, and the roots."""
    samples: Counter[tuple[str, str, bool]] = Counter()
    for topic, static in (("/tf", False), ("/tf_static", True)):
        if topic not in log.channels:
            continue
        for message in log.messages([topic]):
            for t in getattr(message.message, "transforms", ()):
                samples[(str(t.header.frame_id), str(t.child_frame_id), static)] += 1
    edges = [{"parent": p, "child": c, "static": s, "samples": n}
             for (p, c, s), n in sorted(samples.items())]
    children = {e["child"] for e in edges}
    frames = {e["parent"] for e in edges} | children
    return {"edges": edges, "frames": sorted(frames), "roots": sorted(frames - children)}


def _sensors(log: LogSource) -> dict[str, dict[str, Any]]:
    """Range sensors' frames and the range limits their messages state (LaserScan only:
    PointCloud2 and depth images record none, ``bounds --max-range`` gives it). Images count
    as range sensors when their encoding is a depth one."""
    out: dict[str, dict[str, Any]] = {}
    for topic in log.topics_of_type(*_SENSORS):
        kind = log.channels[topic].schema_name
        frames: set[str] = set()
        low: set[float] = set()
        high: set[float] = set()
        for message in log.messages([topic]):
            msg = message.message
            if kind == "sensor_msgs/Image" and str(msg.encoding) not in DEPTH_ENCODINGS:
                continue
            frames.add(str(msg.header.frame_id))
            if kind == "sensor_msgs/LaserScan":
                low.add(float(msg.range_min))
                high.add(float(msg.range_max))
        if not frames:  # no depth image (or no message)
            continue
        entry: dict[str, Any] = {"type": kind, "frames": sorted(frames)}
        if kind == "sensor_msgs/LaserScan":  # JSON has no inf: an unlimited range is None
            entry["range_min_m"] = [v if math.isfinite(v) else None for v in sorted(low)]
            entry["range_max_m"] = [v if math.isfinite(v) else None for v in sorted(high)]
        else:
            entry["range_limits"] = "not recorded in the messages (give bounds --max-range)"
        out[topic] = entry
    return out


def _points_and_spacings(record: PlanarScan | RayBundle) -> tuple[np.ndarray, np.ndarray]:
    """The record's returns and the distances between its neighbouring returns."""
    points = record.origin + record.ranges[:, None] * record.directions
    finite = np.isfinite(record.ranges)
    if isinstance(record, PlanarScan):
        pairs = np.stack([np.arange(len(points) - 1), np.arange(1, len(points))], axis=1)
        pairs = pairs[record.neighbours]
    else:
        tri = record.triangles
        pairs = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    pairs = pairs[finite[pairs[:, 0]] & finite[pairs[:, 1]]]
    gaps = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    if len(gaps) > _SPACINGS_PER_SCAN:  # evenly spread, so large clouds do not dominate
        gaps = gaps[np.linspace(0, len(gaps) - 1, _SPACINGS_PER_SCAN).astype(int)]
    return points[finite], gaps


def _returns(path: str | os.PathLike[str], fixed_frame: str | None,
             topics: Sequence[str] | None, max_range: float) -> dict[str, Any]:
    """Extent of the returns in the fixed frame, and the suggested ROI and neighbour gap."""
    low = high = None
    count = beyond = invalid = 0
    spacings = []
    sample: list[np.ndarray] = []
    with open_range_log(path, fixed_frame, topics, max_range=max_range) as src:
        for record in src.records():
            points, gaps = _points_and_spacings(record)
            spacings.append(gaps)
            beyond += int(np.isposinf(record.ranges).sum())
            invalid += int(np.isnan(record.ranges).sum())
            if len(points) and points.shape[1] == 3:
                sample.append(points[:: max(1, len(points) // _SAMPLE_PER_FRAME)])
            if len(points):
                count += len(points)
                lo, hi = points.min(axis=0), points.max(axis=0)
                low = lo if low is None else np.minimum(low, lo)
                high = hi if high is None else np.maximum(high, hi)
        report = src.report
    out: dict[str, Any] = {
        "dimension": report.dimension, "fixed_frame": report.fixed_frame,
        "topics": report.topics, "messages_used": sum(report.used.values()),
        "messages_skipped": dict(report.skipped), "count": count,
        "no_return_within_range": beyond, "invalid_readings": invalid,
    }
    if low is None:
        out["error"] = "no return in the messages used (every range is a miss)"
        return out
    margin = ROI_MARGIN * float(np.max(high - low))
    gaps = np.concatenate(spacings)
    median = float(np.median(gaps)) if len(gaps) else None
    out.update({
        "min": low.tolist(), "max": high.tolist(),
        "suggested_roi": [*(low - margin).tolist(), *(high + margin).tolist()],
        "roi_margin_m": margin,
        "neighbour_spacing_median_m": median,
        "suggested_neighbour_gap_m": GAP_FACTOR * median if median else None,
    })
    if sample:
        try:
            out["scene_objects"] = find_objects(np.concatenate(sample)).to_dict()
        except InvalidInput as exc:
            out["scene_objects"] = {"error": str(exc)}
    return out


def _numbers(values: Sequence[float | None]) -> str:
    return ",".join("inf" if v is None else f"{v:.4g}" for v in values)


def format_info(doc: dict[str, Any]) -> str:
    """The description as text for a terminal."""
    lines = [f"{doc['path']} ({doc['format']})"]
    span = doc["time_span"]
    if span is not None:
        lines.append(f"time span: {span['start_ns']} .. {span['end_ns']} ns "
                     f"({span['duration_s']:.3f} s)")
    if doc["damage"]:
        lines.append(f"damaged: {doc['damage']}")
    lines.append("topics:")
    for topic, t in doc["topics"].items():
        lines.append(f"  {topic}  {t['type'] or '(no schema)'}  [{t['encoding']}]  "
                     f"{t['count']} messages")
    tf = doc["tf"]
    lines.append(f"frames: {', '.join(doc['frames']) or '(none)'}")
    lines.append(f"TF tree (roots: {', '.join(tf['roots']) or 'none'}):")
    for e in tf["edges"]:
        lines.append(f"  {e['parent']} -> {e['child']}  "
                     f"{'static' if e['static'] else 'dynamic'}, {e['samples']} samples")
    if doc["sensors"]:
        lines.append("sensors:")
    for topic, s in doc["sensors"].items():
        if "range_max_m" in s:
            limits = (f"range {_numbers(s['range_min_m'])} .. {_numbers(s['range_max_m'])} m")
        else:
            limits = s["range_limits"]
        lines.append(f"  {topic}  frame {', '.join(f or '(empty)' for f in s['frames'])}; {limits}")
    if doc["scene_metadata"]:
        lines.append(f"{SCENE_METADATA} metadata: {doc['scene_metadata']}")
    r = doc["returns"]
    if "min" in r:
        lines.append(f"returns: {r['count']} in {r['dimension']}D, fixed frame "
                     f"{r['fixed_frame']}, from {r['messages_used']} messages")
        lines.append(f"  extent: min {_numbers(r['min'])}  max {_numbers(r['max'])} m")
        lines.append(f"  rays without a return: {r['no_return_within_range']} with none within "
                     f"range (+inf; they carve only with --no-return-is-free), "
                     f"{r['invalid_readings']} invalid (NaN, -inf, out of range; never carve)")
        lines.append(f"  suggested --roi={_numbers(r['suggested_roi'])}  "
                     f"(the returns' box + {r['roi_margin_m']:.3g} m)")
        if r["suggested_neighbour_gap_m"] is not None:
            lines.append(f"  suggested --neighbour-gap={r['suggested_neighbour_gap_m']:.3g}  "
                         f"({GAP_FACTOR:g} × the median spacing of neighbouring returns, "
                         f"{r['neighbour_spacing_median_m']:.3g} m)")
        objects = r.get("scene_objects")
        if objects and "error" in objects:
            lines.append(f"  objects on a support plane: none found ({objects['error']})")
        elif objects:
            lines.append(f"  support plane at z = {objects['plane_z_m']:.4g} m "
                         f"(tilt {objects['tilt_deg']:.2g}°); {objects['assumption']}:")
            for k, o in enumerate(objects["objects"]):
                lines.append(f"    object {k + 1}: {o['returns']} returns  "
                             f"--roi={_numbers(o['roi'])} --z-cut={objects['z_cut_m']:.4g}")
    else:
        lines.append(f"returns: none readable: {r['error']}")
    return "\n".join(lines)
