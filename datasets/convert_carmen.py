"""Convert a CARMEN log (FLASER lines, e.g. the Intel Research Lab data) to a ROS 2 MCAP.

Each ``FLASER n r1..rn x y theta odom_x odom_y odom_theta timestamp host
logger_timestamp`` line becomes a ``sensor_msgs/LaserScan`` on ``/scan`` and a
``/tf`` transform map → base_link from the (corrected) pose x y theta;
base_link → laser is a static identity (CARMEN's front-laser offset is folded
into the pose). Readings of 81.83 m or more mean no return and are written as
+inf (REP 117).

Beam angles follow CARMEN's own reader of these old-style lines (``readlog.c``:
``start_angle = -M_PI / 2``, ``carmen_laser_guess_angle_increment``): beam i
points at -90° + i·Δ, counter-clockwise, with Δ = 1° for 180 or 181 beams,
0.5° for 360 or 361, 0.25° for 400 or 401, else 180°/(n − 1). For the Intel
log (180 beams: -90° … +89°) the scans themselves confirm it: across all 910
scans, returns that fall inside another scan's free space are fewest for
exactly this layout (``tests/test_bounds_realdata_carmen.py``).

Usage: ``python datasets/convert_carmen.py intel-corrected.log.gz intel.mcap``
"""

from __future__ import annotations

import argparse
import gzip
import math
import os
from collections.abc import Iterator
from pathlib import Path

from scan2cage.errors import InvalidInput
from scan2cage.ingest.writer import Ros2LogWriter

__all__ = ["NO_RETURN_M", "beam_increment", "convert", "main", "read_flaser"]

NO_RETURN_M = 81.83
_SICK_INCREMENTS_DEG = {180: 1.0, 181: 1.0, 360: 0.5, 361: 0.5, 400: 0.25, 401: 0.25}


def beam_increment(n: int) -> float:
    """Angle (radians) between neighbouring beams of an ``n``-beam FLASER line, as CARMEN has it.

    >>> [round(math.degrees(beam_increment(n)), 4) for n in (180, 181, 361, 91)]
    [1.0, 1.0, 0.5, 2.0]
    """
    if n < 2:
        raise InvalidInput(f"a FLASER line needs at least 2 beams, found {n}")
    return math.radians(_SICK_INCREMENTS_DEG.get(n, 180.0 / (n - 1)))


def read_flaser(src: str | os.PathLike[str]) -> Iterator[tuple[list[float], float, float,
                                                               float, float]]:
    """``(ranges, x, y, theta, timestamp)`` of every FLASER line of a (gzipped) CARMEN log."""
    opener = gzip.open if str(src).endswith(".gz") else open
    with opener(src, "rt") as lines:
        for number, line in enumerate(lines, start=1):
            words = line.split()
            if not words or words[0] != "FLASER":
                continue
            try:
                n = int(words[1])
                ranges = [float(w) for w in words[2 : 2 + n]]
                x, y, theta = (float(w) for w in words[2 + n : 5 + n])
                timestamp = float(words[8 + n])
            except (IndexError, ValueError) as err:
                raise InvalidInput(f"{src}:{number}: malformed FLASER line ({err})") from err
            yield ranges, x, y, theta, timestamp


def _header(stamp_ns: int, frame: str) -> dict:
    return {"stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000},
            "frame_id": frame}


def convert(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> int:
    """Write ``dst`` from the CARMEN log ``src``; returns the number of scans."""
    count = 0
    with Ros2LogWriter(dst) as log:
        for ranges, x, y, theta, timestamp in read_flaser(src):
            stamp = round(timestamp * 1e9)
            if count == 0:
                log.write("/tf_static", "tf2_msgs/msg/TFMessage", {"transforms": [{
                    "header": _header(stamp, "base_link"), "child_frame_id": "laser",
                    "transform": {"rotation": {"w": 1.0}}}]}, stamp)
            log.write("/tf", "tf2_msgs/msg/TFMessage", {"transforms": [{
                "header": _header(stamp, "map"), "child_frame_id": "base_link",
                "transform": {"translation": {"x": x, "y": y, "z": 0.0},
                              "rotation": {"z": math.sin(theta / 2), "w": math.cos(theta / 2)}},
            }]}, stamp)
            increment = beam_increment(len(ranges))
            log.write("/scan", "sensor_msgs/msg/LaserScan", {
                "header": _header(stamp, "laser"),
                "angle_min": -math.pi / 2,
                "angle_max": -math.pi / 2 + increment * (len(ranges) - 1),
                "angle_increment": increment,
                "range_min": 0.01,
                "range_max": NO_RETURN_M,
                "ranges": [math.inf if r >= NO_RETURN_M else r for r in ranges],
            }, stamp)
            count += 1
        if count == 0:
            raise InvalidInput(f"{src}: no FLASER line; is it a CARMEN log?")
    return count


def main(argv: list[str] | None = None) -> None:
    """Command line: ``convert_carmen.py SRC DST``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", type=Path, help="CARMEN log (.log or .log.gz)")
    parser.add_argument("dst", type=Path, help="output MCAP")
    args = parser.parse_args(argv)
    print(f"{convert(args.src, args.dst)} scans written to {args.dst}")


if __name__ == "__main__":
    main()
