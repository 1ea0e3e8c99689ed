"""``sensor_msgs/PointCloud2`` → RayBundle in the fixed frame.

Any layout: fields x, y, z at any offsets and datatypes (INT8..FLOAT64), any
point_step and row_step, either byte order — as long as x, y, z lie within
point_step and ``data`` is exactly row_step·height bytes (a cloud cropped or
padded without its header fixed is refused rather than read shifted). A
point with a non-finite coordinate or at exactly (0, 0, 0) is no return and
gives no ray (its direction is unknown). Rays start at the sensor frame's
origin. Organised clouds (height > 1) get two triangles per grid cell whose
three rays exist, and ``pixels`` (each ray's row and column); unorganised ones
the spherical Delaunay triangulation of their directions.

Example:
    >>> from types import SimpleNamespace as NS
    >>> xyz = np.array([[1, 0, 0], [0, 0, 0], [0, 2, 0]], "<f4")
    >>> fields = [NS(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    >>> msg = NS(header=NS(stamp=NS(sec=0, nanosec=0), frame_id="lidar"), height=1, width=3,
    ...          fields=fields, is_bigendian=False, point_step=12, row_step=36,
    ...          data=xyz.tobytes())
    >>> cloud_points(msg)[1].tolist()
    [True, False, True]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from scan2cage.errors import UnsupportedMessage
from scan2cage.ingest.fields import as_bytes, header_of
from scan2cage.ingest.neighbours import direction_triangles, grid_triangles
from scan2cage.ingest.records import RayBundle

__all__ = ["POINTFIELD_DTYPES", "cloud_points", "read_pointcloud2"]

#: Largest coordinate read as a return (metres): its squared range still fits a float64
_FARTHEST = 1e150

POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def cloud_points(message: Any) -> tuple[np.ndarray, np.ndarray]:
    """(H·W, 3) float64 points in the sensor frame (row-major) and their has-return mask."""
    height, width = int(message.height), int(message.width)
    step, row_step = int(message.point_step), int(message.row_step)
    by_name = {f.name: f for f in message.fields}
    missing = [n for n in "xyz" if n not in by_name]
    if missing:
        raise UnsupportedMessage(
            f"PointCloud2 has fields {sorted(by_name)}; needs x, y, z (missing {missing})"
        )
    order = ">" if message.is_bigendian else "<"
    formats = []
    for name in "xyz":
        f = by_name[name]
        if f.datatype not in POINTFIELD_DTYPES:
            raise UnsupportedMessage(
                f"PointCloud2 field {name} has datatype {f.datatype}; expected 1..8"
            )
        formats.append(order + POINTFIELD_DTYPES[f.datatype])
        if int(f.offset) + np.dtype(formats[-1]).itemsize > step:
            raise UnsupportedMessage(
                f"PointCloud2 field {name} at offset {f.offset} ({formats[-1]}) does not fit "
                f"in point_step {step}"
            )
    data = as_bytes(message.data)
    # The layout must account for every byte (data is row_step·height long): a cloud cropped
    # or padded without its header fixed would be read with points shifted.
    if row_step < width * step or len(data) != row_step * height:
        raise UnsupportedMessage(
            f"PointCloud2 {height}×{width}, point_step {step}, row_step {row_step} needs "
            f"row_step ≥ {width * step} and {row_step * height} bytes; got {len(data)} bytes"
        )
    dtype = np.dtype({"names": list("xyz"), "formats": formats,
                      "offsets": [int(by_name[n].offset) for n in "xyz"], "itemsize": step})
    if height * width == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=bool)
    rows = np.lib.stride_tricks.as_strided(
        np.frombuffer(data, dtype=np.uint8), shape=(height, width * step),
        strides=(row_step, 1), writeable=False)
    structured = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    points = np.stack([structured[n].astype(np.float64) for n in "xyz"], axis=1)
    # NaN, ±inf (ROS's "no return") and coordinates no sensor measures, whose range
    # would overflow (FLOAT64 fields): no return, which asserts nothing (sound)
    valid = (np.abs(points) < _FARTHEST).all(axis=1) & (points != 0.0).any(axis=1)
    return points, valid


def read_pointcloud2(message: Any, pose: np.ndarray, source: str,
                     max_range: float = np.inf) -> RayBundle:
    """A decoded PointCloud2 and the 4×4 pose of its frame in the fixed frame → RayBundle.

    ``max_range`` is the sensor's reach (PointCloud2 does not say it).
    """
    stamp, _ = header_of(message)
    try:
        points, valid = cloud_points(message)
    except UnsupportedMessage as err:
        raise UnsupportedMessage(f"{source}: {err}") from err
    kept = points[valid]
    ranges = np.linalg.norm(kept, axis=1)
    directions = kept / ranges[:, None] if len(kept) else kept
    pixels = None
    if int(message.height) > 1:
        compact = np.cumsum(valid) - 1
        triangles = compact[grid_triangles(int(message.height), int(message.width), valid)]
        pixels = np.argwhere(valid.reshape(int(message.height), int(message.width)))
    else:
        triangles = direction_triangles(directions)
    return RayBundle.from_sensor(stamp, source, pose, directions, ranges,
                                 triangles.astype(np.int64), max_range, pixels=pixels)
