"""Write MCAP logs of ROS 2 messages the way rosbag2 does.

Profile ``ros2``, schemas ``ros2msg`` with rosbag2's full-text layout
(``schemas.full_text``), messages ``cdr``, channel metadata
``offered_qos_profiles`` in rosbag2's YAML, zstd-compressed chunks. The file
appears at ``path`` only when the writer closes without an error.

Example:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "tiny.mcap"
    >>> with Ros2LogWriter(path) as log:
    ...     log.write("/scan", "sensor_msgs/msg/LaserScan",
    ...               {"header": {"frame_id": "laser"}, "ranges": [1.0]}, 5)
    >>> path.stat().st_size > 0
    True
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import EncoderFunction, serialize_dynamic

from scan2cage.errors import InvalidInput
from scan2cage.ingest.schemas import MSG_DEFINITIONS, full_text, short_name

__all__ = ["LIBRARY", "Ros2LogWriter", "qos_profile_yaml", "to_cdr_value"]

LIBRARY = "scan2cage ros2 writer (mcap-python)"

# rmw enum values as rosbag2 stores them: reliability 1 = reliable,
# durability 1 = transient_local / 2 = volatile, history 3 = unknown (as
# recorded from discovery), liveliness 1 = automatic; durations "infinite".
_INFINITE = "    sec: 2147483647\n    nsec: 4294967295\n"
_LATCHED_TOPICS = frozenset({"/tf_static"})


def qos_profile_yaml(transient_local: bool = False) -> str:
    """rosbag2's ``offered_qos_profiles`` value for one reliable publisher.

    >>> print(qos_profile_yaml().splitlines()[3])
      durability: 2
    """
    return (
        "- history: 3\n"
        "  depth: 0\n"
        "  reliability: 1\n"
        f"  durability: {1 if transient_local else 2}\n"
        f"  deadline:\n{_INFINITE}"
        f"  lifespan:\n{_INFINITE}"
        "  liveliness: 1\n"
        f"  liveliness_lease_duration:\n{_INFINITE}"
        "  avoid_ros_namespace_conventions: false"
    )


def to_cdr_value(value: Any) -> Any:
    """Make a message value acceptable to the CDR encoder (no numpy, lists not tuples).

    ``uint8`` arrays become ``bytes``, other arrays lists.

    >>> to_cdr_value({"data": np.zeros(2, np.uint8), "k": (np.float64(1.0),)})
    {'data': b'\\x00\\x00', 'k': [1.0]}
    """
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {k: to_cdr_value(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_cdr_value(v) for v in value]
    return value


class Ros2LogWriter:
    """Context manager writing one rosbag2-style MCAP file.

    ``write(topic, msgtype, message, log_time_ns)`` takes ``msgtype`` as
    ``"sensor_msgs/msg/LaserScan"`` and the message as a nested dict
    (numpy arrays allowed); the header stamp is the caller's business.
    """

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = 1024 * 1024):
        self.path = Path(path)
        self._partial = self.path.with_name(self.path.name + ".partial")
        self._stream = open(self._partial, "wb")  # closed in close()
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile=Profile.ROS2, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._encoders: dict[str, EncoderFunction] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._closed = False

    def __enter__(self) -> Ros2LogWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close(keep=exc_type is None)

    def close(self, keep: bool = True) -> None:
        """Finish the file and move it into place (or delete it when ``keep`` is false)."""
        if self._closed:
            return
        self._closed = True
        try:
            if keep:
                self._writer.finish()
        finally:
            self._stream.close()
        if keep:
            self._partial.replace(self.path)
        else:
            self._partial.unlink(missing_ok=True)

    def _channel(self, topic: str, msgtype: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != msgtype:
                raise InvalidInput(
                    f"{self.path}: topic {topic} already carries {known[1]}, not {msgtype}"
                )
            return known[0]
        if msgtype not in self._schemas:
            if short_name(msgtype) not in MSG_DEFINITIONS:
                raise InvalidInput(
                    f"{self.path}: no message definition for {msgtype}; "
                    f"known: {sorted(MSG_DEFINITIONS)}"
                )
            text = full_text(msgtype)
            self._schemas[msgtype] = self._writer.register_schema(
                msgtype, SchemaEncoding.ROS2, text.encode()
            )
            self._encoders[msgtype] = serialize_dynamic(msgtype, text)[msgtype]
        channel_id = self._writer.register_channel(
            topic=topic,
            message_encoding=MessageEncoding.CDR,
            schema_id=self._schemas[msgtype],
            metadata={"offered_qos_profiles": qos_profile_yaml(topic in _LATCHED_TOPICS)},
        )
        self._channels[topic] = (channel_id, msgtype)
        return channel_id

    def write(self, topic: str, msgtype: str, message: dict, log_time_ns: int) -> None:
        """Encode ``message`` as CDR and append it to ``topic``."""
        channel_id = self._channel(topic, msgtype)
        try:
            data = self._encoders[msgtype](to_cdr_value(message))
        except (TypeError, ValueError, KeyError, AttributeError) as err:
            raise InvalidInput(
                f"{self.path}: cannot encode a {msgtype} for {topic}: {err}"
            ) from err
        log_time_ns = int(log_time_ns)
        self._writer.add_message(channel_id, log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns)

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        """Attach a file (e.g. the ground-truth shape) to the log."""
        self._writer.add_attachment(0, 0, name, media_type, bytes(data))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (a string map), e.g. ``"scan2cage.scene"``."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
