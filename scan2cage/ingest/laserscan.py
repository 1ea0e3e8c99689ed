"""``sensor_msgs/LaserScan`` → PlanarScan in the fixed frame.

A beam has a return when ``range_min <= r < range_max`` and r is finite.
REP 117's +inf ("nothing within range_max") stays +inf: only such a beam
carves its whole range, and only under ``no_return_is_free``. Everything else
(NaN, -inf, negative, at or beyond range_max — some drivers write range_max
for "nothing seen", which REP 117 does not promise) becomes NaN, an invalid
reading that carves nothing. The scan plane must be
parallel to the fixed x-y plane within ``max_tilt_rad``; ranges are then
projected onto that plane (exact for objects that are vertical prisms).

Beam i points at ``angle_min + i·angle_increment``, and the last of the n
beams must be at ``angle_max``: a scan whose ``ranges`` were cropped or
padded (angles unchanged) is refused rather than read with shifted angles
(``check_angle_span``). The tolerance allows float32 rounding of the three
angle fields; it is far below one increment, so one beam too many or too
few is always caught. (Drivers that write ``angle_max = angle_min +
n·angle_increment``, one increment past the last beam, are refused too:
their layout cannot be told from a scan cropped by one beam.)

Example:
    >>> from types import SimpleNamespace as NS
    >>> msg = NS(header=NS(stamp=NS(sec=1, nanosec=0), frame_id="laser"),
    ...          angle_min=0.0, angle_max=1.5 * np.pi, angle_increment=np.pi / 2,
    ...          range_min=0.1, range_max=10.0, ranges=[1.0, float("nan"), 2.0, 3.0])
    >>> scan = read_laserscan(msg, np.eye(4), "/scan#0")
    >>> scan.ranges.tolist(), scan.neighbours.tolist()
    ([1.0, nan, 2.0, 3.0], [False, False, True])
"""

from __future__ import annotations

from typing import Any

import numpy as np

from scan2cage.errors import UnsupportedMessage
from scan2cage.ingest.fields import header_of
from scan2cage.ingest.records import PlanarScan

__all__ = ["ANGLE_SPAN_ROUNDINGS", "DEFAULT_MAX_TILT_RAD", "check_angle_span",
           "read_laserscan", "valid_ranges"]

DEFAULT_MAX_TILT_RAD = 0.01  # scan plane vs. fixed x-y plane
#: float32 roundings (2⁻²⁴ relative each) of |angle_min| + |angle_max| + (n−1)·|angle_increment|
#: allowed between angle_min + (n−1)·angle_increment and angle_max: rounding each field once
#: costs at most 1, a producer computing them in float32 a few. For a 270° scan of 0.25° beams
#: that is 9·10⁻⁶ rad (0.2 % of an increment, 0.1 mm at 10 m); one beam more or less is 0.0044.
ANGLE_SPAN_ROUNDINGS = 16
_FLOAT32_ROUNDING = 2.0**-24


def valid_ranges(ranges: np.ndarray, range_min: float, range_max: float) -> np.ndarray:
    """Returns kept, +inf kept (REP 117: no return within range_max), every other reading
    (NaN, -inf, < range_min, >= range_max) set to NaN (invalid).

    >>> valid_ranges(np.array([-1.0, 0.5, np.inf, 10.0, -np.inf, np.nan]), 0.1, 10.0).tolist()
    [nan, 0.5, inf, nan, nan, nan]
    """
    r = np.asarray(ranges, dtype=float)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= range_min) & (r < range_max)
    return np.where(ok | (r == np.inf), r, np.nan)


def check_angle_span(count: int, angle_min: float, angle_max: float,
                     increment: float) -> str | None:
    """Why ``count`` beams disagree with the angle fields, or None when they agree.

    >>> check_angle_span(3, 0.0, 0.2, 0.1) is None
    True
    >>> check_angle_span(2, 0.0, 0.2, 0.1)
    '2 ranges, but angle_min 0, angle_max 0.2, angle_increment 0.1 make 3 beams'
    """
    span = angle_min + (count - 1) * increment - angle_max
    tolerance = ANGLE_SPAN_ROUNDINGS * _FLOAT32_ROUNDING * (
        abs(angle_min) + abs(angle_max) + (count - 1) * abs(increment))
    if abs(span) <= tolerance:  # NaN or inf fields fail here too
        return None
    beams = (angle_max - angle_min) / increment + 1
    return (f"{count} ranges, but angle_min {angle_min:.9g}, angle_max {angle_max:.9g}, "
            f"angle_increment {increment:.9g} make {beams:.6g} beams")


def read_laserscan(message: Any, pose: np.ndarray, source: str,
                   max_tilt_rad: float = DEFAULT_MAX_TILT_RAD) -> PlanarScan:
    """A decoded LaserScan and the 4×4 pose of its frame in the fixed frame → PlanarScan."""
    stamp, frame = header_of(message)
    ranges = np.asarray(message.ranges, dtype=float)
    if ranges.size == 0:
        raise UnsupportedMessage(f"{source}: LaserScan in {frame!r} has no beams")
    increment = float(message.angle_increment)
    if not np.isfinite(increment) or increment == 0.0 or not np.isfinite(message.angle_min):
        raise UnsupportedMessage(
            f"{source}: LaserScan angle_min={message.angle_min}, "
            f"angle_increment={increment}; expected finite values and a non-zero increment"
        )
    mismatch = check_angle_span(ranges.size, float(message.angle_min),
                                float(message.angle_max), increment)
    if mismatch is not None:
        raise UnsupportedMessage(f"{source}: LaserScan in {frame!r} has {mismatch}; a cropped "
                                 "or padded scan is not read (its angles would be wrong)")
    rotation = np.asarray(pose, dtype=float)[:3, :3]
    tilt = float(np.arccos(np.clip(abs(rotation[2, 2]), -1.0, 1.0)))
    if tilt > max_tilt_rad:
        raise UnsupportedMessage(
            f"{source}: the scan plane of {frame!r} is tilted {np.degrees(tilt):.3f}° from the "
            f"fixed x-y plane; at most {np.degrees(max_tilt_rad):.3f}° is supported in 2D"
        )
    angles = float(message.angle_min) + increment * np.arange(ranges.size)
    beams = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    planar = (beams @ rotation.T)[:, :2]
    scale = np.linalg.norm(planar, axis=1)  # cos of each beam's elevation, ≥ cos(tilt)
    r = valid_ranges(ranges, float(message.range_min), float(message.range_max))
    has_return = np.isfinite(r)
    return PlanarScan(
        stamp_ns=stamp,
        source=source,
        origin=np.asarray(pose, dtype=float)[:2, 3].copy(),
        directions=planar / scale[:, None],
        ranges=r * scale,
        neighbours=has_return[:-1] & has_return[1:],
        max_range=float(message.range_max),
        height=float(np.asarray(pose, dtype=float)[2, 3]),
    )
