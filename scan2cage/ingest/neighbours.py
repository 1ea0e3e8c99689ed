"""Which rays of a 3D frame are neighbours: triangles over an image grid or over directions.

Examples:
    >>> grid_triangles(2, 2).tolist()
    [[0, 1, 2], [1, 3, 2]]
    >>> grid_triangles(2, 2, np.array([[False, True], [True, True]])).tolist()
    [[1, 3, 2]]
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import ConvexHull, QhullError

__all__ = ["direction_triangles", "grid_triangles"]


def grid_triangles(height: int, width: int, exists: np.ndarray | None = None) -> np.ndarray:
    """Two triangles per grid cell, indices into the row-major grid; with ``exists``
    (H, W) bool, only triangles whose three rays all exist. Read-only when unfiltered."""
    triangles = _all_grid_triangles(height, width)
    if exists is None or np.all(exists):
        return triangles
    return triangles[np.asarray(exists).ravel()[triangles].all(axis=1)]


@functools.lru_cache(maxsize=8)
def _all_grid_triangles(height: int, width: int) -> np.ndarray:
    index = np.arange(height * width, dtype=np.int64).reshape(height, width)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    triangles = np.stack([np.stack([a, b, c], 1), np.stack([b, d, c], 1)], axis=1).reshape(-1, 3)
    triangles.flags.writeable = False
    return triangles


def direction_triangles(directions: np.ndarray) -> np.ndarray:
    """The spherical Delaunay triangulation of unit ray directions (k, 3).

    The convex hull of the directions and the origin: its facets away from the
    origin are the spherical Delaunay triangles. Fewer than 4 directions, or all
    in one plane through the origin, have no triangles.

    >>> len(direction_triangles(np.eye(3)))
    1
    """
    k = len(directions)
    if k < 3:
        return np.zeros((0, 3), dtype=np.int64)
    points = np.vstack([directions, np.zeros((1, 3))])
    try:
        hull = ConvexHull(points, qhull_options="Qt QJ")
    except (QhullError, ValueError):
        return np.zeros((0, 3), dtype=np.int64)
    simplices = hull.simplices[(hull.simplices < k).all(axis=1)]
    return simplices.astype(np.int64)
