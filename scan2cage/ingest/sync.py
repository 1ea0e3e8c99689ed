"""Pair each sensor message with its pose (and CameraInfo) in one streaming pass over a log.

Messages arrive in log-time order, and a sensor message's transforms may
arrive a little after it. A message waits until the TF buffer holds samples
at or after its stamp on every dynamic edge to the fixed frame (and, when it
needs one, a CameraInfo has arrived), or until the log has moved on
``lookahead_ns`` past it; then it is resolved — with its pose, or with the
reason it has none. TF samples older than ``cache_ns`` before the oldest
waiting stamp are forgotten, so memory stays flat in the log's length.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from scan2cage.errors import MissingTransform
from scan2cage.ingest.fields import header_of
from scan2cage.ingest.source import LogMessage, LogSource
from scan2cage.ingest.tf import TransformBuffer

__all__ = ["DEFAULT_CACHE_NS", "DEFAULT_LOOKAHEAD_NS", "PosedMessage", "posed_messages"]

DEFAULT_LOOKAHEAD_NS = 1_000_000_000  # how long (log time) a message may wait for its TF
DEFAULT_CACHE_NS = 10_000_000_000  # TF history kept behind the oldest waiting message


@dataclass(frozen=True)
class PosedMessage:
    """A sensor message with the pose of its frame in the fixed frame, or why it has none."""

    message: LogMessage
    stamp_ns: int
    frame_id: str
    fixed_frame: str
    pose: np.ndarray | None  # (4, 4): sensor frame → fixed frame
    camera_info: Any | None
    problem: tuple[str, str] | None  # (reason to count, detail) when pose is None


class _Join:
    """The state of one pass: TF buffer, latest CameraInfo per topic, waiting messages."""

    def __init__(self, fixed_frame: str | None, info_topics: Mapping[str, str],
                 buffer: TransformBuffer, has_tf: bool):
        self.fixed_frame = fixed_frame
        self.has_tf = has_tf
        self.info_topics = info_topics
        self.buffer = buffer
        self.infos: dict[str, Any] = {}
        self.waiting: deque[tuple[LogMessage, int, str]] = deque()

    def ready(self, item: tuple[LogMessage, int, str]) -> bool:
        message, stamp, frame = item
        info_topic = self.info_topics.get(message.topic)
        if info_topic is not None and info_topic not in self.infos:
            return False
        if not frame:
            return True  # resolved at once, as a problem
        if self.fixed_frame is None and self.has_tf and frame not in self.buffer.frames:
            return False
        return self.buffer.ready(self.fixed_frame or self.buffer.root(frame), frame, stamp)

    def resolve(self, item: tuple[LogMessage, int, str]) -> PosedMessage:
        message, stamp, frame = item
        info_topic = self.info_topics.get(message.topic)
        info = self.infos.get(info_topic) if info_topic else None
        if self.fixed_frame is None and frame:
            # The TF root above the first posed frame; a log without TF poses in the
            # sensor frame. Never decide from a frame TF has not mentioned yet.
            if frame in self.buffer.frames:
                self.fixed_frame = self.buffer.root(frame)
            elif not self.has_tf:
                self.fixed_frame = frame
        fixed = self.fixed_frame or ""
        problem = None
        pose = None
        if not frame:
            problem = (f"{message.topic}: empty frame_id", message.source)
        elif not fixed:
            problem = (f"{message.topic}: frame {frame} not in the TF tree (yet)",
                       f"{message.source} at {stamp} ns; known frames: "
                       f"{sorted(self.buffer.frames)}")
        elif info_topic is not None and info is None:
            problem = (f"{message.topic}: no CameraInfo on {info_topic} yet",
                       f"{message.source} at {stamp} ns")
        else:
            try:
                pose = self.buffer.lookup(fixed, frame, stamp)
            except MissingTransform as err:
                problem = (f"{message.topic}: no transform {frame} -> {fixed}",
                           f"{message.source}: {err}")
        return PosedMessage(message, stamp, frame, fixed, pose, info, problem)


def posed_messages(log: LogSource, data_topics: list[str], fixed_frame: str | None,
                   info_topics: Mapping[str, str] | None = None,
                   buffer: TransformBuffer | None = None,
                   lookahead_ns: int = DEFAULT_LOOKAHEAD_NS,
                   cache_ns: int = DEFAULT_CACHE_NS,
                   skipped: Counter[str] | None = None) -> Iterator[PosedMessage]:
    """Messages of ``data_topics`` in log order, each with its pose in ``fixed_frame``.

    ``fixed_frame`` None means the root of the TF tree above the first message's
    frame TF knows (the sensor frame in a log without TF). ``info_topics``
    maps a data topic to the CameraInfo topic it needs.
    Unusable TF samples are counted in ``skipped``.
    """
    skipped = Counter() if skipped is None else skipped
    info_topics = dict(info_topics or {})
    tf_topics = [t for t in ("/tf", "/tf_static") if t in log.channels]
    join = _Join(fixed_frame, info_topics, buffer or TransformBuffer(), bool(tf_topics))
    wanted = set(data_topics) | set(tf_topics) | set(info_topics.values())
    data = set(data_topics)
    info_names = set(info_topics.values())
    horizon: int | None = None  # the oldest stamp still needed
    for message in log.messages(wanted):
        if message.topic == "/tf" or message.topic == "/tf_static":
            for reason in join.buffer.add_message(message.message,
                                                  static=message.topic == "/tf_static"):
                skipped[f"{message.topic}: {reason}"] += 1
        if message.topic in info_names:
            join.infos[message.topic] = message.message
        if message.topic in data:
            stamp, frame = header_of(message.message)
            join.waiting.append((message, stamp, frame))
        while join.waiting and (
            join.ready(join.waiting[0])
            or join.waiting[0][0].log_time_ns + lookahead_ns < message.log_time_ns
        ):
            resolved = join.resolve(join.waiting.popleft())
            horizon = resolved.stamp_ns
            yield resolved
        if join.waiting:
            horizon = min(s for _, s, _ in join.waiting)
        if horizon is not None:
            join.buffer.prune_before(horizon - cache_ns)
    while join.waiting:
        yield join.resolve(join.waiting.popleft())
