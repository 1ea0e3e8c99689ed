"""3D bounds → a 2D family at a given height (planar caging of a tabletop object).

For fingers moving in the slab z ∈ [z − h/2, z + h/2], the planar object is
what might block them somewhere in the slab and what surely blocks them
everywhere in it: P⁺ slice = columns with a non-free voxel touching the slab
(rounded outwards), P⁻ slice = columns whose voxels are certainly occupied
across the whole slab (rounded inwards).
"""

from __future__ import annotations

import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.grid import Grid, GridSet, unknown_fraction

__all__ = ["slice_bounds"]


def slice_bounds(bounds: Bounds, z: float, thickness: float) -> Bounds:
    """The 2D bounds of the slab [z − thickness/2, z + thickness/2] of 3D ``bounds``.

    The slab must lie inside the ROI's height range (P⁻ is unknown outside it).
    """
    if bounds.dimension != 3:
        raise InvalidInput(f"slice needs 3D bounds, found {bounds.dimension}D")
    if not (np.isfinite(z) and np.isfinite(thickness) and thickness >= 0):
        raise InvalidInput(f"slice height {z!r} and thickness {thickness!r} must be finite, "
                           f"thickness >= 0")
    grid = bounds.outer.grid
    v = grid.cell
    lo, hi = z - thickness / 2, z + thickness / 2
    z0 = grid.origin[2]
    zmin, zmax = bounds.roi[2], bounds.roi[5]
    if lo < zmin or hi > zmax:
        raise InvalidInput(f"slab [{lo:.4g}, {hi:.4g}] m leaves the ROI height range "
                           f"[{zmin:.4g}, {zmax:.4g}] m")
    bottoms = z0 + v * np.arange(grid.shape[2])
    layers = np.flatnonzero((bottoms + v >= lo) & (bottoms <= hi))
    inner = bounds.inner.mask[:, :, layers].all(axis=2)
    outer = bounds.outer.mask[:, :, layers].any(axis=2)
    flat = Grid(origin=grid.origin[:2].copy(), cell=v, shape=grid.shape[:2])
    x0, y0, _, x1, y1, _ = bounds.roi
    area = (x1 - x0) * (y1 - y0)
    stats = {
        "slice_z_m": z, "slice_thickness_m": thickness, "layers": layers.tolist(),
        "roi_area_m2": area,
        "inner_area_m2": float(inner.sum()) * v * v,
        "outer_area_m2": float(outer.sum()) * v * v,
        "unknown_fraction": unknown_fraction(outer, inner, flat, (x0, y0, x1, y1)),
        "from_3d": bounds.stats,
    }
    pts = bounds.points
    keep = (pts[:, 2] >= lo) & (pts[:, 2] <= hi) if len(pts) else np.zeros(0, dtype=bool)
    return Bounds(dimension=2, roi=(x0, y0, x1, y1), inner=GridSet(flat, inner),
                  outer=GridSet(flat, outer), assumptions=bounds.assumptions,
                  points=pts[keep, :2] if len(pts) else np.zeros((0, 2)), stats=stats)
