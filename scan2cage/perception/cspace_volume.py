"""Voxel bounds for a ball finger of radius r: C⁻ ⊆ P ⊕ B(r) ⊆ C⁺ from P⁻, P⁺ and barriers.

A ball finger of radius r centred at x touches the object P iff
x ∈ P ⊕ B(r), so point fingers caging the family C⁻ ⊆ C ⊆ C⁺ are ball
fingers caging P⁻ ⊆ P ⊆ P⁺. Both sets are voxel sets of the bounds' grid
grown by ⌈r/v⌉ + 1 voxels on every side (v the voxel size), rounded the safe
way:

* C⁺ = every voxel whose closed cube may meet P⁺ ⊕ B(r). Two cubes with
  index offset Δ are v·|max(|Δ| − 1, 0)| apart (per axis), which is v times
  the distance from one cube's index to the other's 3×3×3 neighbourhood: so
  the exact Euclidean distance transform of P⁺ dilated by one voxel gives
  the exact cube-to-cube distance, and C⁺ holds every voxel within r
  (+ a numeric margin) of P⁺. Every point within r of P⁺ lies in such a
  voxel, so P⁺ ⊕ B(r) ⊆ C⁺.
* C⁻ = voxels whose whole cube lies in U ⊕ B(r) for a P⁻ voxel U, or in
  E_k ⊕ B(r − w_k) for a surface element E_k of tolerance w_k < r
  (:mod:`~scan2cage.perception.surface` says why every point of E_k is
  within w_k of P); both lie in P ⊕ B(r). A cube at index offset Δ from U
  lies in U ⊕ B(r) iff v|Δ| ≤ r (its farthest point is v|Δ| from U), read
  off the distance transform of P⁻. For an element, E ⊕ B(R) is convex, so a cube
  lies in it iff its 8 corners do: each corner's exact distance to the
  element (a triangle, or a point) decides — no sampling, nothing rounded
  the wrong way. An element that would add a voxel outside C⁺ has a point
  farther than w from P⁺ ⊇ P: the data contradict its assumption there, so
  it adds nothing (and is counted).

Region and height cut. The bounds describe P ∩ ROI ∩ {z ≥ z_cut} (the cut
of :class:`~scan2cage.perception.volume.VolumeCarver`; no cut: z_cut = −∞),
call it P_cut; then C⁻ ⊆ P_cut ⊕ B(r) ⊆ C⁺. An element point within w of P
is within w of P_cut only when the ball of radius w around it stays in
ROI ∩ {z ≥ z_cut}: so only the part of each element inside the ROI shrunk
by w_k (floor: max(ROI floor, z_cut) + w_k) counts. The C-space ROI is the
ROI grown by r: C⁻ and C⁺ reach r below the cut, where the real scene has
its table; the cut removes the table from the model (the object floats), as
it does for point fingers.

Enclosed voids are filled in both (as the planar bounds fill holes), so
with ``fill_voids`` the statement is C⁻ ⊆ fill(P_cut ⊕ B(r)) ⊆ C⁺: a void
of C⁻ is enclosed by every P ⊕ B(r) ⊇ C⁻ as well, so no finger in it can
escape, and it holds no formation (C⁺ covers it). (On dense scans C⁻ is
mostly a shell around the observed surface; filling adds the object's
inside.) Masks are then made well-composed (C⁻ by removing voxels, C⁺ by
adding them).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numba
import numpy as np
from scipy import ndimage

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.perception.assumptions import NUMERIC_MARGIN
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.grid import Grid, GridSet, unknown_fraction, well_composed
from scan2cage.perception.surface import SurfaceElements

__all__ = ["STEER_VOXELS", "clip_halfspace", "cspace_pieces", "dilate_volume_bounds",
           "point_triangle_distance", "volume_cspace_family"]

# per-element outcome codes of _mark_elements
_USED, _WIDE, _SMALL, _OUTSIDE, _CONTRADICTED = 0, 1, 2, 3, 4


@numba.njit(cache=True)
def _seg_dist2(px, py, pz, ax, ay, az, bx, by, bz):
    ux, uy, uz = bx - ax, by - ay, bz - az
    wx, wy, wz = px - ax, py - ay, pz - az
    uu = ux * ux + uy * uy + uz * uz
    t = 0.0
    if uu > 0:
        t = min(max((wx * ux + wy * uy + wz * uz) / uu, 0.0), 1.0)
    dx, dy, dz = wx - t * ux, wy - t * uy, wz - t * uz
    return dx * dx + dy * dy + dz * dz


@numba.njit(cache=True)
def _tri_dist2(px, py, pz, a, b, c):
    """Squared distance from a point to the closed triangle a, b, c (any shape, degenerate too)."""
    ux, uy, uz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    vx, vy, vz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    nn = nx * nx + ny * ny + nz * nz
    edges = min(_seg_dist2(px, py, pz, a[0], a[1], a[2], b[0], b[1], b[2]),
                _seg_dist2(px, py, pz, b[0], b[1], b[2], c[0], c[1], c[2]),
                _seg_dist2(px, py, pz, c[0], c[1], c[2], a[0], a[1], a[2]))
    scale = max(ux * ux + uy * uy + uz * uz, vx * vx + vy * vy + vz * vz)
    if not nn > 1e-24 * scale * scale:
        return edges  # (nearly) a segment or a point: its edges are all of it
    wx, wy, wz = px - a[0], py - a[1], pz - a[2]
    # barycentric coordinates of the projection onto the plane
    uu = ux * ux + uy * uy + uz * uz
    uv = ux * vx + uy * vy + uz * vz
    vv = vx * vx + vy * vy + vz * vz
    wu = wx * ux + wy * uy + wz * uz
    wv = wx * vx + wy * vy + wz * vz
    det = uu * vv - uv * uv
    s = (vv * wu - uv * wv) / det
    t = (uu * wv - uv * wu) / det
    if s >= 0 and t >= 0 and s + t <= 1:
        d = wx * nx + wy * ny + wz * nz
        return min(d * d / nn, edges)
    return edges


def point_triangle_distance(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Exact distance from each point (n, 3) to the closed triangle ``tri`` (3, 3).

    >>> t = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> point_triangle_distance(np.array([[0.2, 0.2, 1.0], [2.0, 0, 0], [-1, -1, 0]]), t)
    array([1.        , 1.        , 1.41421356])
    """
    pts = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
    t = np.ascontiguousarray(tri, dtype=float)
    return np.sqrt(_dist_many(pts, t[0], t[1], t[2]))


@numba.njit(cache=True)
def _dist_many(pts, a, b, c):
    out = np.empty(pts.shape[0])
    for i in range(pts.shape[0]):
        out[i] = _tri_dist2(pts[i, 0], pts[i, 1], pts[i, 2], a, b, c)
    return out


@numba.njit(cache=True)
def clip_halfspace(poly, m, axis, bound, keep_above, out):
    """Sutherland–Hodgman: the part of the convex polygon poly[:m] with x_axis ≥ (or ≤) bound."""
    k = 0
    for i in range(m):
        j = (i + 1) % m
        si = poly[i, axis] - bound if keep_above else bound - poly[i, axis]
        sj = poly[j, axis] - bound if keep_above else bound - poly[j, axis]
        if si >= 0:
            out[k] = poly[i]
            k += 1
        if (si >= 0) != (sj >= 0):
            f = si / (si - sj)
            for q in range(3):
                out[k, q] = poly[i, q] + f * (poly[j, q] - poly[i, q])
            out[k, axis] = bound  # on the plane exactly: never outside it
            k += 1
    return k


@numba.njit(cache=True)
def _poly_dist2(px, py, pz, poly, m):
    """Squared distance from a point to the convex polygon poly[:m] (m = 1: a point)."""
    if m == 1:
        return (px - poly[0, 0]) ** 2 + (py - poly[0, 1]) ** 2 + (pz - poly[0, 2]) ** 2
    if m == 2:
        return _seg_dist2(px, py, pz, poly[0, 0], poly[0, 1], poly[0, 2], poly[1, 0],
                          poly[1, 1], poly[1, 2])
    d2 = math.inf
    for f in range(1, m - 1):
        d2 = min(d2, _tri_dist2(px, py, pz, poly[0], poly[f], poly[f + 1]))
    return d2


@numba.njit(cache=True)
def _mark_elements(mask, allowed, g0, v, tri, tol, radius, lo, hi):
    """Mark voxels whose 8 corners are within radius − w_k of element k (clipped to the box).

    ``lo``/``hi`` bound the region whose points count, shrunk per element by its w. An
    element that would mark a voxel outside ``allowed`` (C⁺) has a point farther than w
    from P⁺: its claim is false, and it marks nothing.
    Returns an outcome code per element (_USED, _WIDE, _SMALL, _OUTSIDE, _CONTRADICTED).
    """
    nx, ny, nz = mask.shape
    half_diag = 0.5 * math.sqrt(3.0) * v
    out = np.full(tri.shape[0], _USED, dtype=np.int8)
    poly = np.empty((12, 3))
    tmp = np.empty((12, 3))
    bmin = np.empty(3)
    bmax = np.empty(3)
    state = np.zeros(4096, dtype=np.int8)
    for e in range(tri.shape[0]):
        w = tol[e]
        big_r = radius - w - NUMERIC_MARGIN
        if w >= radius:
            out[e] = _WIDE
            continue
        if big_r < half_diag:
            out[e] = _SMALL
            continue
        for q in range(3):
            poly[q] = tri[e, q]
        point = True
        for q in range(3):
            point = point and tri[e, 0, q] == tri[e, 1, q] == tri[e, 2, q]
        m = 1 if point else 3
        for axis in range(3):
            m = clip_halfspace(poly, m, axis, lo[axis] + w, True, tmp)
            for q in range(m):
                poly[q] = tmp[q]
            if m == 0:
                break
            m = clip_halfspace(poly, m, axis, hi[axis] - w, False, tmp)
            for q in range(m):
                poly[q] = tmp[q]
            if m == 0:
                break
        if m == 0:
            out[e] = _OUTSIDE
            continue
        for q in range(3):
            bmin[q] = poly[0, q]
            bmax[q] = poly[0, q]
            for i in range(1, m):
                bmin[q] = min(bmin[q], poly[i, q])
                bmax[q] = max(bmax[q], poly[i, q])
        i0 = max(math.ceil((bmin[0] - big_r - g0[0]) / v), 0)
        i1 = min(math.floor((bmax[0] + big_r - g0[0]) / v) - 1, nx - 1)
        j0 = max(math.ceil((bmin[1] - big_r - g0[1]) / v), 0)
        j1 = min(math.floor((bmax[1] + big_r - g0[1]) / v) - 1, ny - 1)
        k0 = max(math.ceil((bmin[2] - big_r - g0[2]) / v), 0)
        k1 = min(math.floor((bmax[2] + big_r - g0[2]) / v) - 1, nz - 1)
        if i1 < i0 or j1 < j0 or k1 < k0:
            continue
        ni, nj, nk = i1 - i0 + 2, j1 - j0 + 2, k1 - k0 + 2  # corner lattice
        if ni * nj * nk > state.shape[0]:
            state = np.zeros(2 * ni * nj * nk, dtype=np.int8)
        state[:ni * nj * nk] = 0  # 0 not computed, 1 within big_r, 2 farther
        r2 = big_r * big_r
        for ci in range(ni - 1):  # voxels not marked yet: covered iff all 8 corners are near
            for cj in range(nj - 1):
                for ck in range(nk - 1):
                    if mask[i0 + ci, j0 + cj, k0 + ck]:
                        continue
                    ok = True
                    for c in range(8):
                        a, b, d = ci + (c & 1), cj + ((c >> 1) & 1), ck + (c >> 2)
                        q = (a * nj + b) * nk + d
                        if state[q] == 0:
                            d2 = _poly_dist2(g0[0] + (i0 + a) * v, g0[1] + (j0 + b) * v,
                                             g0[2] + (k0 + d) * v, poly, m)
                            state[q] = 1 if d2 <= r2 else 2
                        if state[q] == 2:
                            ok = False
                            break
                    if ok and not allowed[i0 + ci, j0 + cj, k0 + ck]:
                        out[e] = _CONTRADICTED
        if out[e] == _CONTRADICTED:
            continue
        for ci in range(ni - 1):
            for cj in range(nj - 1):
                for ck in range(nk - 1):
                    ok = not mask[i0 + ci, j0 + cj, k0 + ck]
                    for c in range(8):
                        if not ok:
                            break
                        q = ((ci + (c & 1)) * nj + cj + ((c >> 1) & 1)) * nk + ck + (c >> 2)
                        ok = state[q] == 1
                    if ok:
                        mask[i0 + ci, j0 + cj, k0 + ck] = True
    return out


def _check_radius(radius: float, roi: tuple[float, ...]) -> float:
    if isinstance(radius, bool) or not isinstance(radius, int | float) or not math.isfinite(
            radius) or radius < 0:
        raise InvalidInput(f"finger radius must be a finite number >= 0 (metres), found "
                           f"{radius!r}")
    side = max(roi[3 + i] - roi[i] for i in range(3))
    if radius > side:
        raise InvalidInput(f"finger radius {radius} m is larger than the region of interest "
                           f"(longest side {side:.4g} m)")
    return float(radius)


def dilate_volume_bounds(bounds: Bounds, radius: float,
                         surface: SurfaceElements | None = None, *,
                         fill_voids: bool = True) -> Bounds:
    """C⁻ and C⁺ for a ball finger of ``radius`` metres (module docstring), as new Bounds.

    ``inner``/``outer`` are C⁻/C⁺ on the grown grid, ``roi`` the ROI grown by
    the radius; ``stats`` keeps the input's, with the C-space volumes in place
    of P⁻'s and P⁺'s and the details under ``"cspace"``. ``surface`` gives the
    barriers (None: none); elements with w ≥ radius are skipped and counted,
    and so are elements that would put C⁻ outside C⁺ (a point farther than w
    from P⁺: the data contradict ``surface_continuity`` there, e.g. a depth
    step smaller than the neighbour gap; a report should say so).

    >>> from scan2cage.perception.assumptions import SensorAssumptions
    >>> g = Grid.covering((0, 0, 0, 0.1, 0.1, 0.1), 0.01)
    >>> inner = np.zeros(g.shape, bool); inner[5, 5, 5] = True
    >>> b = Bounds(3, (0, 0, 0, 0.1, 0.1, 0.1), GridSet(g, inner), GridSet(g, inner.copy()),
    ...            SensorAssumptions(voxel_size=0.01), np.zeros((0, 3)))
    >>> c = dilate_volume_bounds(b, 0.015)  # C⁻: the voxel, its 6 face and 12 edge neighbours
    >>> int(c.inner.mask.sum()), int(c.outer.mask.sum())  # C⁺: cubes within 1.5 cm of it
    (19, 117)
    """
    t0 = time.perf_counter()
    if bounds.dimension != 3:
        raise InvalidInput(f"dilate_volume_bounds needs 3D bounds, found dimension "
                           f"{bounds.dimension}")
    r = _check_radius(radius, bounds.roi)
    g = bounds.outer.grid
    v = g.cell
    pad = math.ceil(r / v) + 1
    grid = Grid(origin=g.origin - pad * v, cell=v, shape=tuple(n + 2 * pad for n in g.shape))
    inner = np.pad(np.asarray(bounds.inner.mask, dtype=bool), pad)
    outer = np.pad(np.asarray(bounds.outer.mask, dtype=bool), pad)
    # C⁺: voxels within r of P⁺ (cube to cube)
    if outer.any():
        reach = ndimage.binary_dilation(outer, structure=np.ones((3, 3, 3), dtype=bool))
        c_plus = ndimage.distance_transform_edt(~reach) * v <= r + NUMERIC_MARGIN
    else:
        c_plus = outer.copy()
    # C⁻: voxels inside one P⁻ cube grown by r
    if inner.any():
        c_minus = ndimage.distance_transform_edt(~inner) * v <= r - NUMERIC_MARGIN
    else:
        c_minus = inner.copy()
    from_inner = int(c_minus.sum())
    t1 = time.perf_counter()
    z_cut = bounds.stats.get("z_cut_m")
    lo = np.asarray(bounds.roi[:3], dtype=float)
    hi = np.asarray(bounds.roi[3:], dtype=float)
    if z_cut is not None:
        lo[2] = max(lo[2], float(z_cut))
    outcome = np.zeros(0, dtype=np.int8)
    if surface is not None and len(surface):
        verts = np.ascontiguousarray(surface.vertices, dtype=float)
        if verts.ndim != 3 or verts.shape[1:] != (3, 3):
            raise InvalidInput(f"3D surface elements must be triangles (k, 3, 3), found shape "
                               f"{verts.shape}")
        tol = np.asarray(surface.tolerance, dtype=float)
        order = np.argsort(tol, kind="stable")  # widest reach first: later ones find their
        # voxels marked already (the outcome counts do not depend on the order)
        outcome = _mark_elements(c_minus, c_plus, grid.origin, v, verts[order],
                                 np.ascontiguousarray(tol[order]), r, lo, hi)
    t2 = time.perf_counter()
    c_minus |= inner
    with_surface = int(c_minus.sum())
    if fill_voids:
        # a void of C⁻ reached through an edge or a corner is open at a pinch (a finger
        # passes there): only voids closed to 26-connected free space are filled
        c_minus = ndimage.binary_fill_holes(c_minus, structure=np.ones((3, 3, 3), bool))
        c_plus = ndimage.binary_fill_holes(c_plus)
    c_plus, grown = well_composed(c_plus, grow=True)
    c_minus, removed = well_composed(c_minus, grow=False)
    stray = c_minus & ~c_plus
    if stray.any():  # P⁻ ⊄ P⁺ (elements outside C⁺ were dropped above)
        raise InvalidGeometry(f"{int(stray.sum())} voxels of C⁻ lie outside C⁺: the inner "
                              f"bound P⁻ is not inside the outer bound P⁺")
    t3 = time.perf_counter()
    roi = tuple(float(x) for x in (*(lo_ - r for lo_ in bounds.roi[:3]),
                                   *(hi_ + r for hi_ in bounds.roi[3:])))
    cell = v ** 3
    counts = np.bincount(outcome, minlength=5) if len(outcome) else np.zeros(5, dtype=int)
    cspace: dict[str, Any] = {
        "finger_radius_m": r,
        "meaning": ("C⁻ ⊆ fill((P ∩ ROI ∩ {z ≥ z_cut}) ⊕ B(r)) ⊆ C⁺ (ball finger centres; "
                    "fill: enclosed voids added)" if fill_voids else
                    "C⁻ ⊆ (P ∩ ROI ∩ {z ≥ z_cut}) ⊕ B(r) ⊆ C⁺ (ball finger centres)"),
        "z_cut_m": z_cut,
        "pad_voxels": pad,
        "before": {"inner_volume_m3": bounds.inner.measure,
                   "outer_volume_m3": bounds.outer.measure,
                   "inner_voxels": int(bounds.inner.mask.sum()),
                   "outer_voxels": int(bounds.outer.mask.sum()),
                   "roi": list(bounds.roi)},
        "inner_voxels": int(c_minus.sum()), "outer_voxels": int(c_plus.sum()),
        "inner_volume_m3": float(c_minus.sum()) * cell,
        "outer_volume_m3": float(c_plus.sum()) * cell,
        "inner_voxels_from_inner_bound": from_inner,
        "inner_voxels_added_by_surface": with_surface - from_inner,
        "surface_elements": {
            "given": len(outcome),
            "used": int(counts[_USED]),
            "skipped_tolerance_not_below_radius": int(counts[_WIDE]),
            "skipped_too_thin_for_a_voxel": int(counts[_SMALL]),
            "skipped_outside_region": int(counts[_OUTSIDE]),
            "skipped_contradicting_outer_bound": int(counts[_CONTRADICTED]),
        },
        "mesh_repair": {"outer_voxels_added": grown, "inner_voxels_removed": removed},
        "voids_filled": fill_voids,
        "timings_s": {"distance_transforms_s": t1 - t0, "surface_s": t2 - t1,
                      "finish_s": t3 - t2, "total_s": time.perf_counter() - t0},
    }
    stats = {**bounds.stats,
             "grid_shape": list(grid.shape), "grid_origin_m": grid.origin.tolist(),
             "roi_volume_m3": float(np.prod(np.subtract(roi[3:], roi[:3]))),
             "inner_volume_m3": cspace["inner_volume_m3"],
             "outer_volume_m3": cspace["outer_volume_m3"],
             "unknown_fraction": unknown_fraction(c_plus, c_minus, grid, roi),
             "cspace": cspace}
    # the barriers are in C⁻ now; C-space bounds carry none (write_bounds writes no surface)
    return replace(bounds, roi=roi, inner=GridSet(grid, c_minus), outer=GridSet(grid, c_plus),
                   stats=stats, surface=None)


#: CoACD's input for the 3D C⁻ may be simplified by this many voxels: a voxel mesh's
#: staircase is an artefact of the grid that one voxel of tolerance does not remove (the
#: torus's C⁻: 6,488 faces at 1 voxel, 3,660 at 1.7), and the parts only steer.
STEER_VOXELS = 2.0


def volume_cspace_family(bounds: Bounds, radius: float, surface: SurfaceElements | None,
                         opts: Any, *, sources: tuple[str, str] = ("C⁻ mesh", "P⁺ mesh")
                         ) -> tuple[Bounds, Any]:
    """The voxel C-space bounds and their family of convex pieces for ball fingers of
    ``radius``: :func:`dilate_volume_bounds`, then
    :func:`~scan2cage.geometry.cspace_mesh.cspace_family_from_meshes` on C⁻'s mesh and
    P⁺'s (C⁺'s mesh the fallback), as ``run`` does. ``opts``: ``SimplifyOptions``.

    Returns (C-space bounds, family); the family's ``notes["cspace"]`` are the C-space
    stats (volumes, surface elements used and skipped). InvalidGeometry when C⁻ is empty.
    """
    cb = dilate_volume_bounds(bounds, radius, surface)
    if not cb.inner.mask.any():
        raise InvalidGeometry(f"C⁻ is empty in 3D for finger radius {radius} m: nothing is "
                              f"certainly within reach of the object")
    family = cspace_pieces(bounds, cb.inner.mesh(), cb.outer.mesh(), radius, opts, sources)
    family.notes["cspace"] = cb.stats["cspace"]
    return cb, family


def cspace_pieces(bounds: Bounds, c_minus: Any, c_plus: Any, radius: float, opts: Any,
                  sources: tuple[str, str]) -> Any:
    """The convex pieces of the C-space meshes (``cspace_family_from_meshes`` on C⁻ and P⁺,
    C⁺ the fallback), CoACD steered on C⁻ simplified by STEER_VOXELS voxels."""
    from scan2cage.geometry.cspace_mesh import cspace_family_from_meshes

    steer = STEER_VOXELS * bounds.outer.grid.cell / float(np.max(c_minus.extents))
    return cspace_family_from_meshes(c_minus, bounds.outer.mesh(), radius, opts, c_plus=c_plus,
                                     steer_tolerance=steer, sources=sources)
