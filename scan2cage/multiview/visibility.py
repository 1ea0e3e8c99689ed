"""Drop points that other cameras see through: the signature of features on occluding contours.

A keypoint on a silhouette (a rim against the background, a T-junction of
two surfaces) images a different surface point in every view; on smooth or
rotationally symmetric objects the rays can still meet within the error
model, at a "virtual" point in the air. Such a point is typically crossed
by other cameras' free rays. A point is dropped when some ray's free
segment passes within ``fraction``·ε of it *and* reaches more than ε beyond
it. Dropping points only removes information (P⁺ grows, P⁻ shrinks), so
this filter can never make a bound unsound; it guards the model's premise
that every kept point is one visible surface point.

Example:
    >>> from scan2cage.ingest.records import RayBundle
    >>> ray = RayBundle(0, "c", np.zeros(3), np.array([[0.0, 0, 1]]), np.array([2.0]),
    ...                 np.zeros((0, 3), int), 2.0, range_noise=np.array([0.01]))
    >>> seen_through([ray], np.array([[0.001, 0, 1.0], [0.001, 0, 1.995]]), np.full(2, 0.01),
    ...              0.25).tolist()
    [True, False]
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from scan2cage.ingest.records import RayBundle
from scan2cage.tolerances import ROUNDING_SLACK

__all__ = ["seen_through"]


def seen_through(bundles: list[RayBundle], points: np.ndarray, eps: np.ndarray,
                 fraction: float) -> np.ndarray:
    """(n,) True for the points (finite ``eps``) some bundle's free segment passes through.

    Only the returns (finite ranges) of each bundle count; ``range_noise`` shortens them.
    """
    out = np.zeros(len(points), dtype=bool)
    todo = np.flatnonzero(np.isfinite(eps))
    for b in bundles:
        ret = np.flatnonzero(np.isfinite(b.ranges))
        noise = b.range_noise[ret] if b.range_noise is not None else 0.0
        free, directions = b.ranges[ret] - noise, b.directions[ret]
        offset = points[todo] - b.origin
        dist = np.linalg.norm(offset, axis=1)
        sine = np.minimum(fraction * eps[todo] / np.maximum(dist, 1e-300), 1.0)
        chord = 2 * np.sin(np.arcsin(sine) / 2) * (1 + ROUNDING_SLACK)
        tree = cKDTree(directions)
        candidates = tree.query_ball_point(offset / dist[:, None], chord)
        for k, rays in enumerate(candidates):
            if not rays:
                continue
            p = todo[k]
            rays = np.asarray(rays)
            along = directions[rays] @ offset[k]
            perp = np.sqrt(np.maximum(dist[k] ** 2 - along ** 2, 0.0))
            if np.any((along > 0) & (perp <= fraction * eps[p]) & (along + eps[p] < free[rays])):
                out[p] = True
    return out
