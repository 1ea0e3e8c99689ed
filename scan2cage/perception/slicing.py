"""3D bounds → a 2D family at a given height (planar caging of a tabletop object).

For fingers moving in the slab z ∈ [z − h/2, z + h/2], the planar object is
what might block them somewhere in the slab and what surely blocks them
everywhere in it: P⁺ slice = columns with a non-free voxel touching the slab
(rounded outwards), P⁻ slice = columns whose voxels are certainly occupied
across the whole slab (rounded inwards). So proj(P⁻ voxels) ⊆ proj(P ∩ slab) ⊆
proj(P⁺ voxels), P the object the 3D bounds describe (P ∩ ROI ∩ {z ≥ z_cut}).

Surface barriers. A finger is a vertical cylinder of radius r through the slab;
its axis at x meets P ∩ slab iff x ∈ C_slice = proj(P ∩ slab) ⊕ B(r). A 3D
surface element E (a triangle or a return of ``Bounds.surface``) with
tolerance w has every point within w of P (:mod:`~scan2cage.perception.surface_volume`).
Let E' be E clipped to the box whose points' w-balls stay in the ROI, above
the cut and inside the slab: x, y within the ROI shrunk by w, z in
[max(z − h/2, ROI floor, z_cut) + w, min(z + h/2, ROI top) − w]. A point t of E'
has some p ∈ P with |t − p| ≤ w; p lies in the ROI, above the cut and in the
slab (|t_z − p_z| ≤ w), so p ∈ P ∩ slab, and |proj t − proj p| ≤ |t − p| ≤ w.
Hence proj(E') ⊕ B(r − w) ⊆ C_slice: a barrier for the cylinder's axis, built
as for 2D elements (:func:`~scan2cage.perception.cspace_planar.barrier_polygons`).
proj(E') is a convex polygon, kept as a fan of triangles (k, 3, 2) with E's w.
An element with 2w > h has nothing left (E' is empty): barriers need a slab of
positive thickness, hence the default ``slice_thickness`` of ``run``
(:data:`scan2cage.app.config.SLICE_THICKNESS`).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numba
import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from scan2cage.errors import InvalidInput
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.cspace_volume import clip_halfspace
from scan2cage.perception.grid import Grid, GridSet, unknown_fraction
from scan2cage.perception.surface import SurfaceElements

__all__ = ["mesh_section", "slab_projection", "slab_region", "slice_bounds", "slice_surface"]

#: Holes of a truth's slab projection below this area (m²) are float slits, not shape.
SPECK_M2 = 1e-9
#: A 3D element clipped to a box is a convex polygon of at most 3 + 6 corners: a fan of 7.
_MAX_FAN = 7


@numba.njit(cache=True)
def _clip_project(tri, tol, lo, hi):
    """Each element (k, 3, 3) clipped to [lo + w_k, hi − w_k] per axis, projected onto the
    plane as a fan of triangles: (triangles (n, 3, 2), their element's index (n,))."""
    out = np.empty((tri.shape[0] * _MAX_FAN, 3, 2))
    source = np.empty(tri.shape[0] * _MAX_FAN, dtype=np.int64)
    poly = np.empty((12, 3))
    tmp = np.empty((12, 3))
    n = 0
    for e in range(tri.shape[0]):
        w = tol[e]
        point = True
        for q in range(3):
            poly[q] = tri[e, q]
            point = point and tri[e, 0, q] == tri[e, 1, q] == tri[e, 2, q]
        m = 1 if point else 3
        for axis in (2, 0, 1):
            m = clip_halfspace(poly, m, axis, lo[axis] + w, True, tmp)
            poly[:m] = tmp[:m]
            if m == 0:
                break
            m = clip_halfspace(poly, m, axis, hi[axis] - w, False, tmp)
            poly[:m] = tmp[:m]
            if m == 0:
                break
        if m == 0:
            continue
        for f in range(max(m - 2, 1)):  # m = 1: a point, m = 2: a segment, else a fan
            for c, i in enumerate((0, min(f + 1, m - 1), min(f + 2, m - 1))):
                out[n, c, 0] = poly[i, 0]
                out[n, c, 1] = poly[i, 1]
            source[n] = e
            n += 1
    return out[:n], source[:n]


def slab_region(bounds: Bounds, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The box (low, high corners) whose points count for the slab [lo, hi]: the ROI, above
    the bounds' z-cut, inside the slab (the module docstring)."""
    low = np.asarray(bounds.roi[:3], dtype=float).copy()
    high = np.asarray(bounds.roi[3:], dtype=float).copy()
    z_cut = bounds.stats.get("z_cut_m")
    low[2] = max(low[2], lo, float(z_cut) if z_cut is not None else -np.inf)
    high[2] = min(high[2], hi)
    return low, high


def slice_surface(surface: SurfaceElements, low: np.ndarray, high: np.ndarray
                  ) -> SurfaceElements:
    """Planar barriers from 3D elements: each element clipped to the box ``low``–``high``
    shrunk by its tolerance w, projected (triangles (n, 3, 2), each with its element's w).

    >>> tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 0, 1]]])  # a vertical triangle
    >>> el = slice_surface(SurfaceElements(tri, np.array([0.1])), np.array([-1.0, -1, 0.4]),
    ...                    np.array([2.0, 2, 0.6]))
    >>> x = el.vertices[:, :, 0]  # z ∈ [0.5, 0.5] left: the segment x ∈ [0, 0.5] at y = 0
    >>> float(x.min()), float(x.max()), bool((el.tolerance == 0.1).all())
    (0.0, 0.5, True)
    """
    verts = np.ascontiguousarray(surface.vertices, dtype=float)
    if not len(verts):
        return SurfaceElements(np.empty((0, 3, 2)), np.empty(0))
    if verts.ndim != 3 or verts.shape[1:] != (3, 3):
        raise InvalidInput(f"3D surface elements must be triangles (k, 3, 3), found shape "
                           f"{verts.shape}")
    tol = np.ascontiguousarray(surface.tolerance, dtype=float)
    out, source = _clip_project(verts, tol, np.asarray(low, dtype=float),
                                np.asarray(high, dtype=float))
    outside = len(verts) - len(np.unique(source))
    return SurfaceElements(out, tol[source], Counter(
        {"no part 2w inside the slab (or w inside the ROI)": outside} if outside else {}))


def mesh_section(mesh: Any, z: float) -> BaseGeometry:
    """The section of the closed ``mesh`` (trimesh) at height ``z``, as polygons (empty when
    the plane misses it)."""
    section = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    if section is None:
        return Polygon()
    to_plane = np.eye(4)
    to_plane[2, 3] = -z
    planar, _ = section.to_2D(to_2D=to_plane)
    parts = [p for p in planar.polygons_full if p.area > 0]
    return shapely.union_all(parts) if parts else Polygon()


def slab_projection(mesh: Any, lo: float, hi: float) -> BaseGeometry:
    """proj(S ∩ {lo ≤ z ≤ hi}) for the solid S the closed ``mesh`` (trimesh) bounds: the
    exact planar shape of the slab.

    The topmost point of S ∩ slab on a vertical line through that set either lies below hi
    (then the points just above it are not in S: it is on S's boundary, inside the slab)
    or at z = hi. So the shape is the union of the boundary's triangles clipped to the
    slab and projected, and of the section at hi (both lie in it).

    >>> import trimesh
    >>> ball = trimesh.creation.icosphere(4, radius=1.0)
    >>> round(slab_projection(ball, 0.5, 0.6).area / np.pi, 2)  # radius² 0.75 at z = 0.5
    0.75
    >>> round(slab_projection(ball, -0.2, 0.6).area / np.pi, 2)  # the equator is inside
    1.0
    """
    tri = np.ascontiguousarray(mesh.triangles, dtype=float).reshape(-1, 3, 3)
    inf = np.inf
    flat, _ = _clip_project(tri, np.zeros(len(tri)), np.array([-inf, -inf, lo]),
                            np.array([inf, inf, hi]))
    a, b, c = flat[:, 0], flat[:, 1], flat[:, 2]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    faces = shapely.polygons(flat[np.abs(cross) > 0]) if len(flat) else np.empty(0, object)
    top = mesh_section(mesh, hi) if mesh.bounds[0][2] < hi < mesh.bounds[1][2] else Polygon()
    parts = [*faces[shapely.is_valid(faces)], top]
    return _without_specks(shapely.union_all(parts))


def _without_specks(shape: BaseGeometry) -> BaseGeometry:
    """``shape`` with holes below SPECK_M2 filled: the slits float rounding leaves between
    the projections of triangles that share an edge (clipped from either side)."""
    polys = [Polygon(p.exterior, [r for r in p.interiors if Polygon(r).area >= SPECK_M2])
             for p in shapely.get_parts(shape) if isinstance(p, Polygon) and not p.is_empty]
    return shapely.union_all(polys) if polys else Polygon()


def slice_bounds(bounds: Bounds, z: float, thickness: float) -> Bounds:
    """The 2D bounds of the slab [z − thickness/2, z + thickness/2] of 3D ``bounds``, with the
    observed surface's barriers for cylinder fingers (:func:`slice_surface`) when the 3D
    bounds keep their surface and the slab has a thickness.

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
    surface = None
    if bounds.surface is not None and thickness > 0:
        surface = slice_surface(bounds.surface, *slab_region(bounds, lo, hi))
    stats = {
        "slice_z_m": z, "slice_thickness_m": thickness, "layers": layers.tolist(),
        "roi_area_m2": area,
        "inner_area_m2": float(inner.sum()) * v * v,
        "outer_area_m2": float(outer.sum()) * v * v,
        "unknown_fraction": unknown_fraction(outer, inner, flat, (x0, y0, x1, y1)),
        "surface_barriers": (
            {"elements_3d": len(bounds.surface), "triangles_in_slab": len(surface),
             "elements_3d_in_slab": len(bounds.surface) - sum(surface.skipped.values())}
            if surface is not None else
            {"none": "the 3D bounds kept no surface" if bounds.surface is None else
             "the slab has no thickness (an element counts only 2w inside the slab)"}),
        "from_3d": bounds.stats,
    }
    pts = bounds.points
    keep = (pts[:, 2] >= lo) & (pts[:, 2] <= hi) if len(pts) else np.zeros(0, dtype=bool)
    return Bounds(dimension=2, roi=(x0, y0, x1, y1), inner=GridSet(flat, inner),
                  outer=GridSet(flat, outer), assumptions=bounds.assumptions,
                  points=pts[keep, :2] if len(pts) else np.zeros((0, 2)), stats=stats,
                  surface=surface)
