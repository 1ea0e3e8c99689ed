"""Convert a CARMEN log (FLASER lines, e.g. the Intel Research Lab data) to a ROS 2 MCAP.

Each ``FLASER n r1..rn x y theta odom_x odom_y odom_theta timestamp host
logger_timestamp`` line becomes a ``sensor_msgs/LaserScan`` on ``/scan``
(beams from -90° at 180°/n apart, the SICK layout) and a ``/tf`` transform
map → base_link from the (corrected) pose x y theta; base_link → laser is a
static identity (CARMEN's front-laser offset is folded into the pose).
Readings of 81.83 m or more mean no return and are written as +inf (REP 117).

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

__all__ = ["NO_RETURN_M", "convert", "main", "read_flaser"]

NO_RETURN_M = 81.83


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
            increment = math.pi / len(ranges)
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
