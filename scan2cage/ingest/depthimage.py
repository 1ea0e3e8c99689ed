"""Depth ``sensor_msgs/Image`` (16UC1 millimetres, 32FC1 metres) + CameraInfo → RayBundle.

Depth is the z coordinate in the optical frame (REP 118), so the range along
a pixel's unit ray u is depth / u_z. A 32FC1 +inf pixel (REP 118: too far
to measure) and a range beyond ``max_range`` are +inf, no return within range:
only they carve their whole range, under ``no_return_is_free``. 0, NaN and
-inf pixels are NaN, invalid: they carve nothing (16UC1 has only 0). Every
pixel is a ray, with two triangles per grid cell, and ``image_shape`` is
(H, W) — except pixels whose ray could not be undistorted (or points
backwards): they are left out, with their triangles, ``image_shape`` is then
None and ``pixels`` says where the others are. ``data`` must be exactly
step·height bytes and the image the size of its CameraInfo: anything else is
refused, not re-read.

Example:
    >>> from types import SimpleNamespace as NS
    >>> from scan2cage.ingest.camera import CameraModel
    >>> cam = CameraModel(2, 1, np.array([[1.0, 0, 0.5], [0, 1, 0], [0, 0, 1]]))
    >>> img = NS(header=NS(stamp=NS(sec=0, nanosec=0), frame_id="cam"), height=1, width=2,
    ...          encoding="16UC1", is_bigendian=0, step=4,
    ...          data=np.array([2000, 0], "<u2").tobytes())
    >>> read_depth_image(img, cam, np.eye(4), "/depth#0").ranges.round(4).tolist()
    [2.2361, nan]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from scan2cage.errors import UnsupportedMessage
from scan2cage.ingest.camera import CameraModel
from scan2cage.ingest.fields import as_bytes, header_of
from scan2cage.ingest.neighbours import grid_triangles
from scan2cage.ingest.records import RayBundle

__all__ = ["DEPTH_ENCODINGS", "depth_metres", "image_rows", "read_depth_image"]

# encoding → (dtype, metres per unit). Not mono16: it is as often a grey image as a depth
# one, and reading intensities as depths would put P⁻ where nothing is.
DEPTH_ENCODINGS = {"16UC1": ("u2", 0.001), "32FC1": ("f4", 1.0)}


def image_rows(message: Any, dtype: np.dtype, channels: int = 1) -> np.ndarray:
    """The pixels of an Image as an (H, W[, C]) array, honouring ``step`` padding."""
    height, width, step = int(message.height), int(message.width), int(message.step)
    item = np.dtype(dtype).itemsize * channels
    data = as_bytes(message.data)
    if step < width * item or len(data) != step * height:  # cropped or padded: misread
        raise UnsupportedMessage(
            f"Image {height}×{width} {message.encoding}: step {step}, {len(data)} bytes; "
            f"needs step ≥ {width * item} and exactly step·height = {step * height} bytes"
        )
    rows = np.frombuffer(data, dtype=np.uint8, count=step * height).reshape(height, step)
    pixels = np.ascontiguousarray(rows[:, : width * item]).view(dtype)
    return pixels.reshape((height, width, channels) if channels > 1 else (height, width))


def depth_metres(message: Any) -> np.ndarray:
    """(H, W) depth in metres from a 16UC1 (mm) or 32FC1 (m) Image: +inf (32FC1's "too far")
    kept, every other pixel without a depth (0, NaN, -inf) NaN."""
    encoding = str(message.encoding)
    if encoding not in DEPTH_ENCODINGS:
        raise UnsupportedMessage(
            f"Image encoding {encoding!r} is not depth; expected one of {sorted(DEPTH_ENCODINGS)}"
        )
    kind, scale = DEPTH_ENCODINGS[encoding]
    order = ">" if message.is_bigendian else "<"
    depth = image_rows(message, np.dtype(order + kind)).astype(np.float64) * scale
    return np.where((np.isfinite(depth) & (depth > 0)) | (depth == np.inf), depth, np.nan)


def read_depth_image(message: Any, camera: CameraModel, pose: np.ndarray, source: str,
                     max_range: float = np.inf) -> RayBundle:
    """A depth Image, its camera and the 4×4 optical-frame pose in the fixed frame → RayBundle."""
    stamp, frame = header_of(message)
    if (int(message.width), int(message.height)) != (camera.width, camera.height):
        raise UnsupportedMessage(
            f"{source}: Image in {frame!r} is {message.width}×{message.height} but its "
            f"CameraInfo is {camera.width}×{camera.height}"
        )
    try:
        depth = depth_metres(message)
    except UnsupportedMessage as err:
        raise UnsupportedMessage(f"{source}: {err}") from err
    rays = camera.pixel_rays().reshape(-1, 3)
    known = np.isfinite(rays).all(axis=1) & (rays[:, 2] > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ranges = depth.ravel() / rays[:, 2]
    ranges[ranges > max_range] = np.inf  # a return beyond the reach: none within it
    triangles = grid_triangles(camera.height, camera.width, known.reshape(depth.shape))
    shape: tuple[int, int] | None = (camera.height, camera.width)
    pixels = None
    if not known.all():  # rays of unknown direction are left out, and the grid with them
        triangles = (np.cumsum(known) - 1)[triangles]
        rays, ranges, shape = rays[known], ranges[known], None
        pixels = np.argwhere(known.reshape(depth.shape))
    return RayBundle.from_sensor(stamp, source, pose, rays, ranges, triangles, max_range,
                                 image_shape=shape, pixels=pixels)
