"""A log → the records the bounds need (or posed colour views), one at a time, with a report.

Topics are found by message type (LaserScan → 2D; PointCloud2 and depth
Images with a CameraInfo → 3D) unless given. The fixed frame is the one
asked for, else the ``scan2cage.scene`` metadata's, else the root of the TF
tree. The report counts messages used and skipped (by reason), lists what
is suspicious but not skipped (``warnings``: sensor messages that repeat a
stamp, repeated, ambiguous or out-of-order TF samples), records the
parameters — among them the maximum TF interpolation gap, given or derived
from the log's TF rate (:func:`~scan2cage.ingest.sync.tf_max_gaps`) — and
carries the scene metadata and ground-truth attachments when the log has them.

Example:
    >>> import tempfile, pathlib
    >>> from scan2cage.ingest.writer import Ros2LogWriter
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "scan.mcap"
    >>> with Ros2LogWriter(path) as log:
    ...     log.write("/scan", "sensor_msgs/msg/LaserScan",
    ...               {"header": {"frame_id": "laser"}, "angle_max": 0.1,
    ...                "angle_increment": 0.1, "range_max": 5.0, "ranges": [1.0, 2.0]}, 0)
    >>> with open_range_log(path) as src:
    ...     scans = list(src.records())
    ...     src.report.dimension, dict(src.report.used), src.report.fixed_frame
    (2, {'/scan': 1}, 'laser')
"""

from __future__ import annotations

import os
import posixpath
import re
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scan2cage.errors import InvalidInput, UnsupportedMessage
from scan2cage.ingest.camera import camera_model_from_info
from scan2cage.ingest.colourimage import COLOUR_ENCODINGS, CameraView, read_colour_image
from scan2cage.ingest.depthimage import DEPTH_ENCODINGS, read_depth_image
from scan2cage.ingest.laserscan import DEFAULT_MAX_TILT_RAD, read_laserscan
from scan2cage.ingest.pointcloud2 import read_pointcloud2
from scan2cage.ingest.records import PlanarScan, RayBundle
from scan2cage.ingest.source import LogSource, open_log
from scan2cage.ingest.sync import (
    DEFAULT_CACHE_NS,
    DEFAULT_LOOKAHEAD_NS,
    GAP_FACTOR,
    PosedMessage,
    posed_messages,
    tf_max_gaps,
)
from scan2cage.ingest.tf import TransformBuffer

__all__ = [
    "GROUND_TRUTH_ATTACHMENTS",
    "SCENE_METADATA",
    "IngestReport",
    "LogIngest",
    "SceneMetadata",
    "data_kind",
    "log_data_kind",
    "open_range_log",
    "open_view_log",
]

SCENE_METADATA = "scan2cage.scene"
GROUND_TRUTH_ATTACHMENTS = ("ground_truth.geojson", "ground_truth.ply", "generation.json")
_LASER, _CLOUD = "sensor_msgs/LaserScan", "sensor_msgs/PointCloud2"
_IMAGE, _COMPRESSED = "sensor_msgs/Image", "sensor_msgs/CompressedImage"
_INFO = "sensor_msgs/CameraInfo"


@dataclass(frozen=True)
class SceneMetadata:
    """The ``scan2cage.scene`` metadata record: fixed frame, region of interest, dimension."""

    fixed_frame: str | None
    roi: tuple[float, ...] | None  # (xmin, ymin[, zmin], xmax, ymax[, zmax]) in metres
    dimension: int | None

    @staticmethod
    def parse(record: dict[str, str], where: str) -> SceneMetadata:
        """Validate a metadata string map; ``where`` names it in errors.

        >>> SceneMetadata.parse({"roi": "0,0,1,2", "dimension": "2"}, "log").roi
        (0.0, 0.0, 1.0, 2.0)
        """
        dimension = record.get("dimension")
        if dimension is not None and dimension.strip() not in ("2", "3"):
            raise InvalidInput(
                f"{where}: {SCENE_METADATA} dimension {dimension!r}; expected 2 or 3")
        dim = int(dimension) if dimension is not None else None
        roi = None
        if record.get("roi"):
            try:
                roi = tuple(float(v) for v in record["roi"].split(","))
            except ValueError as err:
                raise InvalidInput(f"{where}: {SCENE_METADATA} roi {record['roi']!r} is not "
                                   "comma-separated numbers") from err
            half = len(roi) // 2
            if (len(roi) not in (4, 6) or (dim is not None and len(roi) != 2 * dim)
                    or not all(np.isfinite(roi))
                    or not all(roi[i] < roi[i + half] for i in range(half))):
                raise InvalidInput(
                    f"{where}: {SCENE_METADATA} roi {record['roi']!r}; expected "
                    "xmin,ymin,xmax,ymax (2D) or xmin,ymin,zmin,xmax,ymax,zmax (3D), min < max"
                )
        return SceneMetadata(record.get("fixed_frame") or None, roi, dim)


@dataclass
class IngestReport:
    """What was read from a log and what was left out, and why (filled in while streaming)."""

    path: str
    dimension: int | None
    fixed_frame: str | None
    topics: dict[str, str]  # topic → message type, the topics read
    parameters: dict[str, Any]  # numbers, except tf_max_gap_ns per edge and its source
    scene: SceneMetadata | None = None
    ground_truth: dict[str, bytes] = field(default_factory=dict)
    ignored_topics: dict[str, str] = field(default_factory=dict)  # topic → why not read
    used: Counter[str] = field(default_factory=Counter)  # topic → messages used
    skipped: Counter[str] = field(default_factory=Counter)  # reason → messages
    skip_examples: dict[str, str] = field(default_factory=dict)  # reason → first case
    warnings: list[str] = field(default_factory=list)  # suspicious, though nothing skipped
    damage: str | None = None

    def skip(self, reason: str, detail: str) -> None:
        """Count one skipped message."""
        self.skipped[reason] += 1
        self.skip_examples.setdefault(reason, detail)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (attachment names, not their bytes)."""
        scene = None
        if self.scene is not None:
            scene = {"fixed_frame": self.scene.fixed_frame, "roi": self.scene.roi,
                     "dimension": self.scene.dimension}
        return {
            "path": self.path, "dimension": self.dimension, "fixed_frame": self.fixed_frame,
            "topics": self.topics, "scene": scene,
            "parameters": {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                           for k, v in self.parameters.items()},
            "ground_truth": sorted(self.ground_truth), "ignored_topics": self.ignored_topics,
            "messages_used": dict(self.used), "messages_used_total": sum(self.used.values()),
            "messages_skipped": dict(self.skipped),
            "messages_skipped_total": sum(self.skipped.values()),
            "skip_examples": self.skip_examples, "warnings": self.warnings,
            "damage": self.damage,
        }


class LogIngest:
    """An open log with its topics chosen; ``records()`` (range data) or ``views()`` (colour)."""

    def __init__(self, path: str | os.PathLike[str] | LogSource, kind: str,
                 fixed_frame: str | None = None, topics: Sequence[str] | None = None,
                 dimension: int | None = None, *,
                 tf_tolerance_ns: int = 10_000_000,
                 lookahead_ns: int = DEFAULT_LOOKAHEAD_NS,
                 cache_ns: int = DEFAULT_CACHE_NS,
                 max_tf_gap_ns: int | None = None,
                 max_tilt_rad: float = DEFAULT_MAX_TILT_RAD,
                 max_range: float = float("inf")):
        if max_tf_gap_ns is not None and not (
                isinstance(max_tf_gap_ns, int) and not isinstance(max_tf_gap_ns, bool)
                and max_tf_gap_ns > 0):
            raise InvalidInput(f"the maximum TF interpolation gap must be a positive number of "
                               f"nanoseconds, got {max_tf_gap_ns!r}")
        self._max_gap = max_tf_gap_ns
        self._owns_log = isinstance(path, str | os.PathLike)  # else an open log, not closed here
        self.log: LogSource = open_log(path) if self._owns_log else path
        try:
            self._setup(kind, fixed_frame, topics, dimension, tf_tolerance_ns, lookahead_ns,
                        cache_ns, max_tilt_rad, max_range)
        except BaseException:
            self.close()
            raise

    def _setup(self, kind: str, fixed_frame: str | None, topics: Sequence[str] | None,
               dimension: int | None, tf_tolerance_ns: int, lookahead_ns: int,
               cache_ns: int, max_tilt_rad: float, max_range: float) -> None:
        log = self.log
        where = str(log.path)
        scene = None
        meta = log.metadata()
        if SCENE_METADATA in meta:
            scene = SceneMetadata.parse(meta[SCENE_METADATA], where)
        self.report = IngestReport(
            path=where, dimension=None, fixed_frame=fixed_frame or (scene and scene.fixed_frame),
            topics={}, scene=scene,
            parameters={"tf_tolerance_ns": tf_tolerance_ns, "tf_lookahead_ns": lookahead_ns,
                        "tf_cache_ns": cache_ns, "tf_max_gap_ns": self._max_gap,
                        "tf_max_gap_source": "given" if self._max_gap is not None else
                        "derived from the log's TF rate once the messages are read",
                        "max_scan_tilt_rad": max_tilt_rad, "max_range_m": max_range},
        )
        # CRC-checked: a corrupted truth is refused, never audited against
        self.report.ground_truth = {a.name: a.data
                                    for a in log.attachments(GROUND_TRUTH_ATTACHMENTS)}
        self._tolerance, self._lookahead, self._cache = tf_tolerance_ns, lookahead_ns, cache_ns
        self._max_tilt, self._max_range = max_tilt_rad, max_range
        self._kind = kind
        if kind == "range":
            chosen = self._range_topics(topics, dimension or (scene and scene.dimension))
        elif kind == "colour":
            chosen = self._colour_topics(topics)
            self.report.dimension = 3
        else:
            raise ValueError(f"kind {kind!r}; expected 'range' or 'colour'")
        self.report.topics = {t: log.channels[t].schema_name for t in chosen}
        self._info_topics = {t: self._camera_info_topic(t) for t in chosen
                             if log.channels[t].schema_name in (_IMAGE, _COMPRESSED)}

    # -- topic discovery -----------------------------------------------------------------

    def _first_encoding(self, topic: str) -> str | None:
        return _first_encoding(self.log, topic)

    def _camera_info_topic(self, image_topic: str) -> str:
        return _camera_info_topic(self.log, image_topic)

    def _has_camera_info(self, topic: str) -> bool:
        return _has_camera_info(self.log, topic)

    def _range_topics(self, topics: Sequence[str] | None, dimension: int | None) -> list[str]:
        log, report = self.log, self.report
        dims = {_LASER: 2, _CLOUD: 3, _IMAGE: 3}
        if topics:
            missing = [t for t in topics if t not in log.channels]
            if missing:
                raise InvalidInput(f"{log.path}: topics {missing} are not in the log; "
                                   f"it has {sorted(log.channels)}")
            wrong = {t: log.channels[t].schema_name for t in topics
                     if log.channels[t].schema_name not in dims}
            if wrong:
                raise InvalidInput(f"{log.path}: topics {wrong} are not LaserScan, PointCloud2 "
                                   "or depth Image")
            found = {dims[log.channels[t].schema_name] for t in topics}
            if len(found) > 1:
                raise InvalidInput(f"{log.path}: topics {list(topics)} mix 2D and 3D sources")
            report.dimension = found.pop()
            return list(topics)
        candidates: dict[int, list[str]] = {2: log.topics_of_type(_LASER),
                                            3: log.topics_of_type(_CLOUD)}
        for topic in log.topics_of_type(_IMAGE):
            encoding = self._first_encoding(topic)
            if encoding not in DEPTH_ENCODINGS:
                report.ignored_topics[topic] = f"Image encoding {encoding!r} is not depth"
            elif not self._has_camera_info(topic):
                report.ignored_topics[topic] = "depth Image without a CameraInfo topic"
            else:
                candidates[3].append(topic)
        present = [d for d in (2, 3) if candidates[d]]
        if dimension is not None:
            present = [d for d in present if d == dimension]
        if not present:
            kinds = {t: c.schema_name for t, c in log.channels.items()}
            raise InvalidInput(
                f"{log.path}: no {'2D ' if dimension == 2 else '3D ' if dimension == 3 else ''}"
                f"range data (LaserScan, PointCloud2, or depth Image with CameraInfo); "
                f"topics: {kinds}; not usable: {report.ignored_topics}"
            )
        if len(present) == 2:
            raise InvalidInput(
                f"{log.path}: the log has 2D sources {candidates[2]} and 3D sources "
                f"{candidates[3]}; choose with topics or dimension"
            )
        report.dimension = present[0]
        return candidates[present[0]]

    def _colour_topics(self, topics: Sequence[str] | None) -> list[str]:
        log = self.log
        if topics:
            missing = [t for t in topics if t not in log.channels]
            if missing:
                raise InvalidInput(f"{log.path}: topics {missing} are not in the log")
            wrong = {t: log.channels[t].schema_name for t in topics
                     if log.channels[t].schema_name not in (_IMAGE, _COMPRESSED)}
            if wrong:
                raise InvalidInput(f"{log.path}: topics {wrong} are not Image or CompressedImage")
            return list(topics)
        chosen = []
        for topic in log.topics_of_type(_IMAGE, _COMPRESSED):
            if log.channels[topic].schema_name == _IMAGE:
                encoding = self._first_encoding(topic)
                if encoding in DEPTH_ENCODINGS:
                    self.report.ignored_topics[topic] = f"Image encoding {encoding!r} is depth"
                    continue
            if not self._has_camera_info(topic):
                self.report.ignored_topics[topic] = "no CameraInfo topic"
                continue
            chosen.append(topic)
        if not chosen:
            raise InvalidInput(f"{log.path}: no colour Image or CompressedImage topic with a "
                               f"CameraInfo; not usable: {self.report.ignored_topics}")
        return chosen

    # -- streaming ----------------------------------------------------------------------------

    def _max_gaps(self) -> int | dict[tuple[str, str], int]:
        """The maximum interpolation gap: the one given, else derived per /tf edge (reported)."""
        if self._max_gap is not None:
            return self._max_gap
        gaps = tf_max_gaps(self.log)
        self.report.parameters["tf_max_gap_ns"] = {f"{p} -> {c}": g
                                                   for (p, c), g in sorted(gaps.items())}
        self.report.parameters["tf_max_gap_source"] = (
            f"derived: {GAP_FACTOR:g} × the median interval between each /tf edge's samples")
        return gaps

    def _posed(self) -> Iterator[PosedMessage]:
        report = self.report
        stream = posed_messages(
            self.log, list(report.topics), report.fixed_frame, self._info_topics,
            TransformBuffer(self._tolerance, self._max_gaps()), self._lookahead, self._cache,
            report.skipped, report.warnings)
        for posed in stream:
            if report.fixed_frame is None and posed.fixed_frame:
                report.fixed_frame = posed.fixed_frame
            if posed.problem is not None:
                report.skip(*posed.problem)
                continue
            yield posed

    def _read(self, posed: PosedMessage) -> PlanarScan | RayBundle | CameraView:
        message = posed.message
        kind = message.schema_name
        if self._kind == "colour":
            camera = camera_model_from_info(posed.camera_info, message.source)
            return read_colour_image(message.message, camera, posed.pose, message.source)
        if kind == _LASER:
            return read_laserscan(message.message, posed.pose, message.source, self._max_tilt)
        if kind == _CLOUD:
            return read_pointcloud2(message.message, posed.pose, message.source,
                                    self._max_range)
        camera = camera_model_from_info(posed.camera_info, message.source)
        return read_depth_image(message.message, camera, posed.pose, message.source,
                                self._max_range)

    def _items(self) -> Iterator[Any]:
        report = self.report
        for posed in self._posed():
            try:
                item = self._read(posed)
            except UnsupportedMessage as err:
                reason = str(err).split(": ", 1)[-1]
                report.skip(f"{posed.message.topic}: {_generic(reason)}", str(err))
                continue
            report.used[posed.message.topic] += 1
            yield item
        for reason, count in self.log.skipped.items():
            report.skipped[reason] += count
        report.damage = self.log.damage
        if not report.used:
            raise InvalidInput(
                f"{self.log.path}: no usable message on {sorted(report.topics)}; skipped: "
                f"{dict(report.skipped)}; first cases: {report.skip_examples}"
                + (f"; {report.damage}" if report.damage else "")
            )

    def records(self) -> Iterator[PlanarScan | RayBundle]:
        """PlanarScans (2D) or RayBundles (3D) in the fixed frame, in log order.

        Raises InvalidInput at the end if no message was usable.
        """
        if self._kind != "range":
            raise ValueError("records() is for range logs; use views() for colour logs")
        return self._items()

    def views(self) -> Iterator[CameraView]:
        """Posed colour pictures, in log order; InvalidInput at the end if none was usable."""
        if self._kind != "colour":
            raise ValueError("views() is for colour logs; use records() for range logs")
        return self._items()

    def close(self) -> None:
        """Close the log (unless it was given open: its opener closes it)."""
        if self._owns_log:
            self.log.close()

    def __enter__(self) -> LogIngest:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _first_encoding(log: LogSource, topic: str) -> str | None:
    for message in log.messages([topic]):
        return str(getattr(message.message, "encoding", ""))
    return None


def _camera_info_topic(log: LogSource, image_topic: str) -> str:
    infos = log.topics_of_type(_INFO)
    namespace = posixpath.dirname(image_topic)
    for candidate in infos:
        if posixpath.dirname(candidate) == namespace:
            return candidate
    if len(infos) == 1:
        return infos[0]
    raise InvalidInput(
        f"{log.path}: no CameraInfo topic for {image_topic} (looked for one in "
        f"{namespace or '/'}; the log has {infos or 'none'})"
    )


def _has_camera_info(log: LogSource, topic: str) -> bool:
    try:
        _camera_info_topic(log, topic)
    except InvalidInput:
        return False
    return True


def log_data_kind(path: str | os.PathLike[str], topics: Sequence[str] | None = None) -> str:
    """Which bounds a log can give: ``"range"`` (LaserScan, PointCloud2, depth Image with a
    CameraInfo) or, failing that, ``"colour"`` (colour Image / CompressedImage with a
    CameraInfo, for multi-view). ``topics`` (if given) decide by their type alone.

    Raises :class:`InvalidInput` naming every topic and why it is not usable when the
    log (or ``topics``) holds neither kind.

    >>> import tempfile, pathlib
    >>> from scan2cage.ingest.writer import Ros2LogWriter
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "scan.mcap"
    >>> with Ros2LogWriter(path) as log:
    ...     log.write("/scan", "sensor_msgs/msg/LaserScan", {"ranges": [1.0]}, 0)
    >>> log_data_kind(path)
    'range'
    """
    with open_log(path) as log:
        return data_kind(log, topics)


def data_kind(log: LogSource, topics: Sequence[str] | None = None) -> str:
    """:func:`log_data_kind` of a log already open (a run probes its log once)."""
    path = log.path
    chosen = list(topics) if topics else list(log.channels)
    missing = [t for t in chosen if t not in log.channels]
    if missing:
        raise InvalidInput(f"{log.path}: topics {missing} are not in the log; "
                           f"it has {sorted(log.channels)}")
    why: dict[str, str] = {}
    found = {"range": [], "colour": []}
    for topic in chosen:
        kind = log.channels[topic].schema_name
        if kind in (_LASER, _CLOUD):
            found["range"].append(topic)
            continue
        if kind not in (_IMAGE, _COMPRESSED):
            why[topic] = kind or "no schema"
            continue
        if not _has_camera_info(log, topic):
            why[topic] = f"{kind} without a CameraInfo topic"
            continue
        encoding = _first_encoding(log, topic) if kind == _IMAGE else None
        if encoding in DEPTH_ENCODINGS:
            found["range"].append(topic)
        elif kind == _COMPRESSED or encoding in COLOUR_ENCODINGS:
            found["colour"].append(topic)
        else:
            why[topic] = f"Image encoding {encoding!r} is neither depth nor colour"
    for kind in ("range", "colour"):
        if found[kind]:
            if topics and found["range"] and found["colour"]:
                raise InvalidInput(f"{path}: topics {list(topics)} mix range data "
                                   f"{found['range']} and colour images {found['colour']}")
            return kind
    raise InvalidInput(
        f"{path}: no range data (LaserScan, PointCloud2, depth Image + CameraInfo) and no "
        f"colour images (Image / CompressedImage + CameraInfo) to bound from; not usable: "
        f"{why or 'the log has no topics'}")


def _generic(reason: str) -> str:
    """A reason with its numbers replaced by '#', so equal causes count together.

    >>> _generic("tilted 3.5° (at most 0.57°); more")
    'tilted #° (at most #°)'
    """
    return re.sub(r"\d+(?:\.\d+)?(?:e[-+]?\d+)?", "#", reason.split(";")[0])


def open_range_log(path: str | os.PathLike[str], fixed_frame: str | None = None,
                   topics: Sequence[str] | None = None, dimension: int | None = None,
                   **options: Any) -> LogIngest:
    """Open a log of LaserScans (2D) or PointCloud2 / depth Images (3D) for the bounds.

    ``options``: tf_tolerance_ns, lookahead_ns, cache_ns, max_tf_gap_ns (None: derived
    from the log's TF rate, see :func:`~scan2cage.ingest.sync.tf_max_gaps`), max_tilt_rad,
    max_range.
    """
    return LogIngest(path, "range", fixed_frame, topics, dimension, **options)


def open_view_log(path: str | os.PathLike[str], fixed_frame: str | None = None,
                  topics: Sequence[str] | None = None, **options: Any) -> LogIngest:
    """Open a log of colour Images / CompressedImages with CameraInfo and TF."""
    return LogIngest(path, "colour", fixed_frame, topics, **options)
