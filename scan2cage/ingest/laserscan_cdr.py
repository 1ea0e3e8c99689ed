"""Decode ROS 2 ``sensor_msgs/msg/LaserScan`` CDR with numpy.

mcap-ros2-support reads ``float32[]`` one number at a time (≈ 1 ms for 720
beams, two thirds of ingesting a 2D log); this reads the two arrays in one
``np.frombuffer`` each. It applies only when the log's schema has exactly the
standard LaserScan fields (``is_standard_laserscan``); it returns an object
with the generic decoder's attribute names (ranges as a float32 array).

Example:
    >>> from mcap_ros2._dynamic import serialize_dynamic
    >>> from scan2cage.ingest.schemas import full_text
    >>> text = full_text("sensor_msgs/msg/LaserScan")
    >>> encode = serialize_dynamic("sensor_msgs/msg/LaserScan", text)["sensor_msgs/msg/LaserScan"]
    >>> data = encode({"header": {"stamp": {"sec": 3, "nanosec": 9}, "frame_id": "laser"},
    ...                "range_max": 8.0, "ranges": [1.5, 2.5]})
    >>> scan = decode_laserscan(data)
    >>> scan.header.frame_id, scan.header.stamp.nanosec, scan.range_max, scan.ranges.tolist()
    ('laser', 9, 8.0, [1.5, 2.5])
    >>> is_standard_laserscan(text)
    True
"""

from __future__ import annotations

import re
import struct
from types import SimpleNamespace

import numpy as np

from scan2cage.ingest.schemas import MSG_DEFINITIONS

__all__ = ["decode_laserscan", "is_standard_laserscan"]

_FLOATS = ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time",
           "range_min", "range_max")


def _fields(text: str) -> list[tuple[str, str]]:
    """(type, name) of each field line of one ``.msg`` text, comments and blanks dropped."""
    lines = (re.sub(r"#.*", "", line).split() for line in text.splitlines())
    return [(words[0], words[1]) for words in lines if len(words) >= 2]


_STANDARD = _fields(MSG_DEFINITIONS["sensor_msgs/LaserScan"])


def is_standard_laserscan(schema_text: str) -> bool:
    """True if a ``ros2msg`` schema's top-level definition has the standard LaserScan fields."""
    top = schema_text.split("\n" + "=" * 80 + "\n")[0]
    return _fields(top) == _STANDARD


def decode_laserscan(data: bytes) -> SimpleNamespace:
    """A LaserScan from its CDR bytes (little- or big-endian encapsulation)."""
    order = "<" if data[1] & 1 else ">"
    sec, nanosec, length = struct.unpack_from(order + "iII", data, 4)
    frame = data[16 : 16 + length - 1].decode()
    offset = 16 + length
    offset += -(offset - 4) % 4
    values = struct.unpack_from(order + "7f", data, offset)
    offset += 28
    arrays = []
    for _ in range(2):
        (count,) = struct.unpack_from(order + "I", data, offset)
        offset += 4
        arrays.append(np.frombuffer(data, dtype=order + "f4", count=count, offset=offset))
        offset += 4 * count
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id=frame)
    return SimpleNamespace(header=header, **dict(zip(_FLOATS, values, strict=True)),
                           ranges=arrays[0], intensities=arrays[1])
