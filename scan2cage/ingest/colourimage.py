"""Colour ``sensor_msgs/Image`` (rgb8, bgr8, mono8, rgba8, bgra8) and ``CompressedImage``
(jpeg, png, decoded with Pillow) → CameraView, a posed RGB picture for multi-view work.

Example:
    >>> from types import SimpleNamespace as NS
    >>> img = NS(header=NS(stamp=NS(sec=0, nanosec=0), frame_id="cam"), height=1, width=1,
    ...          encoding="bgr8", is_bigendian=0, step=3, data=bytes([1, 2, 3]))
    >>> decode_colour(img).tolist()
    [[[3, 2, 1]]]
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image as PILImage

from scan2cage.errors import UnsupportedMessage
from scan2cage.ingest.camera import CameraModel
from scan2cage.ingest.depthimage import image_rows
from scan2cage.ingest.fields import as_bytes, header_of

__all__ = ["COLOUR_ENCODINGS", "CameraView", "decode_colour", "read_colour_image"]

# encoding → (channels, order of R, G, B among them)
COLOUR_ENCODINGS = {
    "rgb8": (3, [0, 1, 2]), "bgr8": (3, [2, 1, 0]), "rgba8": (4, [0, 1, 2]),
    "bgra8": (4, [2, 1, 0]), "mono8": (1, [0, 0, 0]),
}


@dataclass(frozen=True)
class CameraView:
    """One colour picture with its camera and pose (optical frame: x right, y down, z forward)."""

    stamp_ns: int
    source: str  # "topic#index"
    frame_id: str
    image: np.ndarray  # (H, W, 3) uint8, RGB
    camera: CameraModel
    pose: np.ndarray  # (4, 4) optical frame → fixed frame


def decode_colour(message: Any, source: str = "the message") -> np.ndarray:
    """(H, W, 3) uint8 RGB pixels of an Image or a CompressedImage (one with ``format``).

    ``source`` names the message in errors (Pillow would name its in-memory buffer).

    >>> from types import SimpleNamespace as NS
    >>> try:
    ...     decode_colour(NS(format="png", data=b"oops"), "/cam#4")
    ... except UnsupportedMessage as err:
    ...     print(str(err).split(": ")[1])
    cannot identify image file '/cam#4'
    """
    if hasattr(message, "format"):
        buffer = io.BytesIO(as_bytes(message.data))
        try:
            with PILImage.open(buffer) as picture:
                return np.asarray(picture.convert("RGB"))
        except (OSError, ValueError, PILImage.DecompressionBombError) as err:
            reason = str(err).replace(repr(buffer), repr(source))
            raise UnsupportedMessage(
                f"CompressedImage format {message.format!r} cannot be decoded: {reason}"
            ) from err
    encoding = str(message.encoding)
    if encoding not in COLOUR_ENCODINGS:
        raise UnsupportedMessage(
            f"Image encoding {encoding!r}; colour images need one of {sorted(COLOUR_ENCODINGS)}"
        )
    channels, order = COLOUR_ENCODINGS[encoding]
    pixels = image_rows(message, np.dtype(np.uint8), channels)
    if channels == 1:
        pixels = pixels[..., None]
    return np.ascontiguousarray(pixels[..., order])


def read_colour_image(message: Any, camera: CameraModel, pose: np.ndarray,
                      source: str) -> CameraView:
    """A colour (Compressed)Image, its camera and its pose in the fixed frame → CameraView."""
    stamp, frame = header_of(message)
    try:
        image = decode_colour(message, source)
    except UnsupportedMessage as err:
        raise UnsupportedMessage(f"{source}: {err}") from err
    if image.shape[:2] != (camera.height, camera.width):
        raise UnsupportedMessage(
            f"{source}: image in {frame!r} is {image.shape[1]}×{image.shape[0]} but its "
            f"CameraInfo is {camera.width}×{camera.height}"
        )
    return CameraView(stamp, source, frame, image, camera, np.asarray(pose, dtype=float))
