"""Field access that works on decoded ROS 1 and ROS 2 messages alike.

ROS 1 and ROS 2 differ in a few spellings (``stamp.secs`` / ``stamp.sec``,
CameraInfo ``K`` / ``k``); readers go through these helpers instead.

Examples:
    >>> from types import SimpleNamespace as NS
    >>> stamp_ns(NS(sec=2, nanosec=5)), stamp_ns(NS(secs=2, nsecs=5))
    (2000000005, 2000000005)
    >>> field(NS(K=[1.0]), "k")
    [1.0]
"""

from __future__ import annotations

from typing import Any

from scan2cage.errors import UnsupportedMessage

__all__ = ["as_bytes", "field", "header_of", "stamp_ns"]


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` (sec, nanosec) or ROS 1 ``time`` (secs, nsecs) in ns."""
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    if hasattr(stamp, "nsecs"):
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    raise UnsupportedMessage(f"not a time stamp: {stamp!r} (expected sec/nanosec or secs/nsecs)")


def header_of(message: Any) -> tuple[int, str]:
    """``(stamp_ns, frame_id)`` of a message's ``header``, leading '/' of ROS 1 frames removed."""
    header = message.header
    return stamp_ns(header.stamp), str(header.frame_id).lstrip("/")


def field(message: Any, name: str) -> Any:
    """Field ``name`` (ROS 2 spelling), falling back to its ROS 1 upper-case spelling."""
    if hasattr(message, name):
        return getattr(message, name)
    if hasattr(message, name.upper()):
        return getattr(message, name.upper())
    raise UnsupportedMessage(f"message {type(message).__name__} has no field {name!r}")


def as_bytes(data: Any) -> bytes:
    """A ``uint8[]`` field as bytes (decoders give bytes, lists or arrays)."""
    return data if isinstance(data, bytes) else bytes(bytearray(data))
