"""Small planar shapes shared by the solver tests."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon, box


def dumbbell(head: float = 1.0, bar: float = 0.3, length: float = 1.0) -> Polygon:
    """Two square heads of side ``head`` joined by a bar of width ``bar`` (< head)."""
    y0 = (head - bar) / 2
    return shapely.union_all([
        box(0, 0, head, head),
        box(head + length, 0, 2 * head + length, head),
        box(head, y0, head + length, y0 + bar),
    ])


def u_shape(width: float = 3.0, height: float = 3.0, wall: float = 1.0) -> Polygon:
    """A U open at the top: two walls of thickness ``wall`` on a base of thickness ``wall``."""
    return Polygon([(0, 0), (width, 0), (width, height), (width - wall, height),
                    (width - wall, wall), (wall, wall), (wall, height), (0, height)])


def star(radii: np.ndarray, phase: float = 0.0) -> Polygon:
    """A star-shaped polygon with vertex k at angle 2πk/n and distance radii[k]."""
    a = phase + 2 * np.pi * np.arange(len(radii)) / len(radii)
    return Polygon(np.c_[radii * np.cos(a), radii * np.sin(a)])


def random_convex(rng: np.random.Generator, n: int = 7, scale: float = 1.0) -> Polygon:
    pts = rng.normal(size=(n, 2)) * scale
    return shapely.convex_hull(shapely.MultiPoint(pts))
