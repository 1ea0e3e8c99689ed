"""Sensor data in the fixed frame, as the bounds need it: rays with ranges.

Readers turn log messages into these records; the bounds (``perception``)
consume only these, never messages. Lengths are metres, times nanoseconds.
A range of NaN means "no return" on that ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scan2cage.ingest.tf import rotate

__all__ = ["PlanarScan", "RayBundle"]


@dataclass(frozen=True)
class PlanarScan:
    """One planar range scan (a LaserScan) in the fixed frame.

    Beams are in angular order; beams ``i`` and ``i + 1`` are neighbours (so
    the free triangle between them may be carved) exactly when
    ``neighbours[i]`` is true.
    """

    stamp_ns: int
    source: str  # "topic#index" of the message, for reports
    origin: np.ndarray  # (2,)
    directions: np.ndarray  # (n, 2) unit vectors
    ranges: np.ndarray  # (n,): NaN invalid, +inf no return within max_range (REP 117)
    neighbours: np.ndarray  # (n - 1,) bool
    max_range: float
    range_noise: np.ndarray | None = None  # (n,) per-beam noise bound ε_i; None: the global ε
    height: float = 0.0  # z of the scan's origin in the fixed frame (the plane it lies in)


@dataclass(frozen=True)
class RayBundle:
    """One 3D range frame (depth image, organised or unorganised cloud) in the fixed frame.

    ``triangles`` lists triples of neighbouring rays (grid cells split in two
    for organised data, a triangulation of ray directions otherwise); only
    those triples may span a free pyramid or an occupied prism. ``image_shape`` or
    ``pixels`` place the rays in the sensor's image grid: which rays are grid neighbours
    (:mod:`~scan2cage.perception.surface_volume` needs it; a direction triangulation proves
    no neighbourhood).
    """

    stamp_ns: int
    source: str
    origin: np.ndarray  # (3,)
    directions: np.ndarray  # (k, 3) unit vectors
    ranges: np.ndarray  # (k,): NaN invalid, +inf no return within max_range (REP 117/118)
    triangles: np.ndarray  # (t, 3) int indices into the rays
    max_range: float
    image_shape: tuple[int, int] | None = None  # (H, W) when the rays come from an image grid
    range_noise: np.ndarray | None = None  # (k,) per-ray noise bound ε_i; None: the global ε
    # (the carvers use max(ε, ε_i) per ray: ``perception.assumptions.ray_noise``)
    pixels: np.ndarray | None = None  # (k, 2) int (row, col) of each ray in its sensor's image
    # grid, when the rays are some of that grid's (organised clouds, depth images whose rays
    # of unknown direction were dropped); with ``image_shape`` ray i is pixel divmod(i, W)

    @classmethod
    def from_sensor(cls, stamp_ns: int, source: str, pose: np.ndarray, directions: np.ndarray,
                    ranges: np.ndarray, triangles: np.ndarray, max_range: float,
                    image_shape: tuple[int, int] | None = None,
                    pixels: np.ndarray | None = None) -> RayBundle:
        """The frame whose ``directions`` are in the sensor's frame, the sensor at the 4×4
        ``pose`` (its frame in the fixed frame): the readers' common last step."""
        pose = np.asarray(pose, dtype=float)
        return cls(stamp_ns=stamp_ns, source=source, origin=pose[:3, 3].copy(),
                   directions=rotate(directions, pose), ranges=ranges, triangles=triangles,
                   max_range=float(max_range), image_shape=image_shape, pixels=pixels)
