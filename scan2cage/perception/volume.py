"""3D bounds from range frames on a voxel grid: P⁻ rounded inwards, P⁺ outwards.

Outer bound (rolling ball). P is a union of closed balls of radius ρ, and no
such ball meets a free segment [o, o + (r − ε)u). So every ball of P has its
centre in A = {c : dist(c, free segments) ≥ ρ}, and P ⊆ A ⊕ B(ρ). A voxel is
ruled out of A when its centre is within ρ' = ρ − (half its diagonal) of a
free segment: found per frame by (a) the window test — some ray within angle
asin(ρ'/d) of the centre's direction (d its distance) has a free segment at
least d long (:mod:`direction_maps` holds the longest free segment per cell,
queried over a square window whose directions are all within that angle) —
or (b) the end test — a segment end q within ρ'. P⁺ = ROI voxels within box
distance ρ of a voxel never ruled out (an exact Euclidean distance transform
on the grid). Unlike carving pyramids between rays, this needs no triangles
and no claim about the surface between rays: the bulge of a convex surface
between ray ends, at depth-discontinuities and at silhouettes, is bounded
by the rolling ball itself.

Inner bound. Each return's certain set (:mod:`tangent_balls`): along
directions within α of the ray, the depth interval of
:func:`~scan2cage.perception.tangent_balls.depth_band`. A cell of the
frame's direction map keeps the longest interval valid for all its
directions; a voxel is in P⁻ when every cell its footprint (bounding box of
its projected corners, a superset of its directions) touches holds an
interval covering the voxel's distance range from the sensor.

Range noise: each ray's ε is the larger of the declared range noise and the
ray's own bound when its frame carries one (``RayBundle.range_noise``, e.g.
the per-point ε of multi-view points; :func:`~scan2cage.perception.assumptions.ray_noise`):
its free segment, its hit interval [r − ε, r + ε] and the tilt limits of its
balls all use that ε, so a loose ray carves and certifies less than the others.

Height cut: voxels entirely below ``z_cut`` leave P⁺, voxels reaching below
it leave P⁻. The bounds then describe P_true ∩ {z ≥ z_cut}: a declared split
of the scene (object above the table top), sound for caging with fingers
that move above the cut — the same as raising the ROI floor to ``z_cut``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterable

import numba
import numpy as np
from scipy import ndimage

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.ingest.records import RayBundle
from scan2cage.perception.assumptions import NUMERIC_MARGIN, SensorAssumptions, ray_noise
from scan2cage.perception.bounds import Bounds, PointReservoir, validate_roi
from scan2cage.perception.direction_maps import (
    FaceMap,
    build_table,
    face_maps,
    round_f32,
    square_query,
)
from scan2cage.perception.grid import (
    Grid,
    GridSet,
    cell_span,
    unknown_fraction,
    well_composed,
)
from scan2cage.perception.surface import SurfaceElements
from scan2cage.perception.surface_volume import volume_surface
from scan2cage.perception.tangent_balls import depth_band, tilt_limits_3d
from scan2cage.tolerances import ROUNDING_SLACK

__all__ = ["VolumeCarver", "volume_bounds"]

_SECTORS = 12
_NEAR_STEPS = (1,)  # cell offsets of the free points used for tilt limits, plus offsets
_FAR_STEPS = (0.2, 0.5)  # reaching these fractions of the ball radius R (measured: the best
#                          trade of tightness for time among 3–5 offsets)
_PIECES = 3  # pieces of the range-noise interval, each with its own tilt limit
_MAX_SIDE = 255  # largest square window the direction-map tables answer


def _check_bundle(b: RayBundle) -> None:
    k = len(b.ranges)
    o = np.asarray(b.origin, dtype=float)
    d = np.asarray(b.directions, dtype=float)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise InvalidInput(f"{b.source}: frame origin must be 3 finite numbers, found {o!r}")
    if d.shape != (k, 3):
        raise InvalidInput(f"{b.source}: {k} ranges need ({k}, 3) directions, found {d.shape}")
    fin = np.all(np.isfinite(d), axis=1)
    if fin.any() and np.abs(np.linalg.norm(d[fin], axis=1) - 1).max() > 1e-6:
        raise InvalidInput(f"{b.source}: ray directions must be unit vectors")
    if b.image_shape is not None and b.image_shape[0] * b.image_shape[1] != k:
        raise InvalidInput(f"{b.source}: image shape {b.image_shape} does not match {k} rays")
    if not b.max_range > 0:
        raise InvalidInput(f"{b.source}: max_range must be > 0, found {b.max_range!r}")


@numba.njit(cache=True)
def _scalars(face):
    """A :class:`FaceGrid` as scalars for the passes' inner loops: axis, e1 and e2 by
    component, then x0, y0, dx, dy, width, height."""
    return (face.axis[0], face.axis[1], face.axis[2], face.e1[0], face.e1[1], face.e1[2],
            face.e2[0], face.e2[1], face.e2[2], face.x0, face.y0, face.dx, face.dy, face.width,
            face.height)


@numba.njit(cache=True)
def _free_pass(covered, g0, v, o, rho_p, face, seg, rep, dirs, free_len):
    """Rule out voxel centres within rho_p of a free segment.

    Window test: a cell fully inside the square window (all its directions
    within asin(rho_p/d) of the centre's) holds a segment at least d long.
    Local test: the exact distance to the segments kept in the 3×3 cells
    around the centre's projection.
    """
    nx, ny, nz = covered.shape
    ax0, ax1, ax2, a0, a1, a2, b0, b1, b2, x0, y0, dx, dy, width, height = _scalars(face)
    for i in range(nx):
        px = g0[0] + (i + 0.5) * v - o[0]
        for j in range(ny):
            py = g0[1] + (j + 0.5) * v - o[1]
            for k in range(nz):
                if covered[i, j, k]:
                    continue
                pz = g0[2] + (k + 0.5) * v - o[2]
                d = math.sqrt(px * px + py * py + pz * pz)
                if d < rho_p:
                    covered[i, j, k] = True
                    continue
                z = px * ax0 + py * ax1 + pz * ax2
                if z <= 1e-9 * d:
                    continue
                gx = (px * a0 + py * a1 + pz * a2) / z
                gy = (px * b0 + py * b1 + pz * b2) / z
                half = math.asin(rho_p / d) / math.sqrt(2.0)
                i0 = max(math.ceil((gx - half - x0) / dx), 0)
                i1 = min(math.floor((gx + half - x0) / dx) - 1, width - 1)
                j0 = max(math.ceil((gy - half - y0) / dy), 0)
                j1 = min(math.floor((gy + half - y0) / dy) - 1, height - 1)
                wi, wj = i1 - i0 + 1, j1 - j0 + 1
                if wi >= 1 and wj >= 1:
                    side = min(wi, wj, _MAX_SIDE)
                    si = i0 + (wi - side) // 2
                    sj = j0 + (wj - side) // 2
                    if square_query(seg, sj, si, side, True) >= d:
                        covered[i, j, k] = True
                        continue
                ci = math.floor((gx - x0) / dx)
                cj = math.floor((gy - y0) / dy)
                near = False
                for jj in range(max(cj - 1, 0), min(cj + 2, height)):
                    for ii in range(max(ci - 1, 0), min(ci + 2, width)):
                        n = rep[jj, ii]
                        if n < 0:
                            continue
                        t = px * dirs[n, 0] + py * dirs[n, 1] + pz * dirs[n, 2]
                        t = min(max(t, 0.0), free_len[n])
                        ex = px - t * dirs[n, 0]
                        ey = py - t * dirs[n, 1]
                        ez = pz - t * dirs[n, 2]
                        if ex * ex + ey * ey + ez * ez < rho_p * rho_p:
                            near = True
                covered[i, j, k] = near


@numba.njit(cache=True)
def _end_pass(covered, g0, v, o, dirs, free_len, rho_p):
    """Rule out voxel centres within rho_p of a free segment's end."""
    nx, ny, nz = covered.shape
    r2 = rho_p * rho_p
    for n in range(dirs.shape[0]):
        fl = free_len[n]
        if not fl > 0.0:
            continue
        q0 = o[0] + fl * dirs[n, 0]
        q1 = o[1] + fl * dirs[n, 1]
        q2 = o[2] + fl * dirs[n, 2]
        i0 = max(math.ceil((q0 - rho_p - g0[0]) / v - 0.5), 0)
        i1 = min(math.floor((q0 + rho_p - g0[0]) / v - 0.5), nx - 1)
        j0 = max(math.ceil((q1 - rho_p - g0[1]) / v - 0.5), 0)
        j1 = min(math.floor((q1 + rho_p - g0[1]) / v - 0.5), ny - 1)
        k0 = max(math.ceil((q2 - rho_p - g0[2]) / v - 0.5), 0)
        k1 = min(math.floor((q2 + rho_p - g0[2]) / v - 0.5), nz - 1)
        for i in range(i0, i1 + 1):
            cx = g0[0] + (i + 0.5) * v - q0
            for j in range(j0, j1 + 1):
                cy = g0[1] + (j + 0.5) * v - q1
                for k in range(k0, k1 + 1):
                    cz = g0[2] + (k + 0.5) * v - q2
                    if cx * cx + cy * cy + cz * cz < r2:
                        covered[i, j, k] = True


@numba.njit(cache=True)
def _occupied_pass(occupied, g0, v, o, face, near, far):
    """Mark voxels whose footprint cells all certify their distance range as inside P."""
    nx, ny, nz = occupied.shape
    ax0, ax1, ax2, a0, a1, a2, b0, b1, b2, x0, y0, dx, dy, width, height = _scalars(face)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if occupied[i, j, k]:
                    continue
                cx = g0[0] + (i + 0.5) * v - o[0]
                cy = g0[1] + (j + 0.5) * v - o[1]
                cz = g0[2] + (k + 0.5) * v - o[2]
                z = cx * ax0 + cy * ax1 + cz * ax2
                dc = math.sqrt(cx * cx + cy * cy + cz * cz)
                if z <= 1e-9 * dc:
                    continue
                ci = math.floor(((cx * a0 + cy * a1 + cz * a2) / z - x0) / dx)
                cj = math.floor(((cx * b0 + cy * b1 + cz * b2) / z - y0) / dy)
                if ci < 0 or cj < 0 or ci >= width or cj >= height:
                    continue
                if not (near[0, cj, ci] <= dc <= far[0, cj, ci]):
                    continue  # necessary condition, from the centre's own cell
                gxlo, gxhi, gylo, gyhi = 1e300, -1e300, 1e300, -1e300
                dmax = 0.0
                ok = True
                for c in range(8):
                    px = cx + (((c & 1) * 2 - 1) * 0.5) * v
                    py = cy + ((((c >> 1) & 1) * 2 - 1) * 0.5) * v
                    pz = cz + ((((c >> 2) & 1) * 2 - 1) * 0.5) * v
                    zz = px * ax0 + py * ax1 + pz * ax2
                    dd = math.sqrt(px * px + py * py + pz * pz)
                    if zz <= 1e-9 * dd:
                        ok = False
                        break
                    gx = (px * a0 + py * a1 + pz * a2) / zz
                    gy = (px * b0 + py * b1 + pz * b2) / zz
                    gxlo = min(gxlo, gx)
                    gxhi = max(gxhi, gx)
                    gylo = min(gylo, gy)
                    gyhi = max(gyhi, gy)
                    dmax = max(dmax, dd)
                if not ok:
                    continue
                i0 = math.floor((gxlo - x0) / dx)
                i1 = math.floor((gxhi - x0) / dx)
                j0 = math.floor((gylo - y0) / dy)
                j1 = math.floor((gyhi - y0) / dy)
                if i0 < 0 or j0 < 0 or i1 >= width or j1 >= height:
                    continue
                side = max(i1 - i0 + 1, j1 - j0 + 1)
                if side > min(width, height, _MAX_SIDE):
                    continue
                si = min(i0, width - side)
                sj = min(j0, height - side)
                lx = max(abs(cx) - 0.5 * v, 0.0)
                ly = max(abs(cy) - 0.5 * v, 0.0)
                lz = max(abs(cz) - 0.5 * v, 0.0)
                dmin = math.sqrt(lx * lx + ly * ly + lz * lz)
                if (square_query(near, sj, si, side, True) <= dmin
                        and square_query(far, sj, si, side, False) >= dmax):
                    occupied[i, j, k] = True


@numba.njit(cache=True)
def _segment_maps(width, height, col, row, rays, free_len):
    """Per cell: the longest free segment of its rays and that ray's index (-1: none)."""
    seg = np.full((height, width), -1.0)
    rep = np.full((height, width), -1, dtype=np.int64)
    for n in range(rays.shape[0]):
        c, r, ray = col[n], row[n], rays[n]
        if free_len[ray] > seg[r, c]:
            seg[r, c] = free_len[ray]
            rep[r, c] = ray
    return seg, rep


@numba.njit(cache=True)
def _band_maps(face, g, slot, lams, cos_g, sin_g, radius, shrink):
    """Per cell, the longest depth band valid for every direction through it.

    Candidates are the rays (with tilt limits) of the cell, then, if none of
    them gives a band, those of its 8 neighbours; a ray's band for a cell uses
    α = the largest projected distance from the ray to the cell's corners (an
    upper bound of the angle).
    ``slot`` (H, W, k) lists up to k candidate ray positions per cell (-1: none).
    """
    x0, y0, dx, dy = face.x0, face.y0, face.dx, face.dy
    width, height = face.width, face.height
    near = np.full((height, width), np.inf)
    far = np.full((height, width), -np.inf)
    for j in range(height):
        for i in range(width):
            for ring in range(2):  # the cell's own rays first; neighbours only if they fail
                if ring == 1 and far[j, i] > near[j, i]:
                    break
                for dj in range(-ring, ring + 1):
                    for di in range(-ring, ring + 1):
                        if ring == 1 and di == 0 and dj == 0:
                            continue
                        jj, ii = j + dj, i + di
                        if jj < 0 or ii < 0 or jj >= height or ii >= width:
                            continue
                        for q in range(slot.shape[2]):
                            n = slot[jj, ii, q]
                            if n < 0:
                                break
                            alpha = 0.0
                            for c in range(4):
                                cx = x0 + (i + (c & 1)) * dx
                                cy = y0 + (j + (c >> 1)) * dy
                                alpha = max(alpha, math.hypot(g[n, 0] - cx, g[n, 1] - cy))
                            lo, hi = depth_band(lams[n], cos_g[n], sin_g[n],
                                                alpha * (1.0 + ROUNDING_SLACK), radius, shrink)
                            if hi > lo and hi - lo > far[j, i] - near[j, i]:
                                near[j, i] = lo
                                far[j, i] = hi
    return near, far


@numba.njit(cache=True)
def _seen_through_pass(occupied, flagged, g0, v, o, face, slot, rays, dirs, free_len):
    """Flag occupied voxels that a free segment of this frame passes through (a contradiction).

    Candidate rays are those kept in the cells of the voxel's footprint
    (``slot`` holds positions into ``rays``); the segment is clipped to the
    voxel box (slab test). Best effort: it only checks the voxels occupied so far.
    """
    ax0, ax1, ax2, a0, a1, a2, b0, b1, b2, x0, y0, dx, dy, width, height = _scalars(face)
    idx = np.argwhere(occupied)
    for m in range(idx.shape[0]):
        i, j, k = idx[m, 0], idx[m, 1], idx[m, 2]
        if flagged[i, j, k]:
            continue
        lo0 = g0[0] + i * v - o[0]
        lo1 = g0[1] + j * v - o[1]
        lo2 = g0[2] + k * v - o[2]
        gxlo, gxhi, gylo, gyhi = 1e300, -1e300, 1e300, -1e300
        ok = True
        for c in range(8):
            px = lo0 + (c & 1) * v
            py = lo1 + ((c >> 1) & 1) * v
            pz = lo2 + ((c >> 2) & 1) * v
            zz = px * ax0 + py * ax1 + pz * ax2
            if zz <= 0.0:
                ok = False
                break
            gx = (px * a0 + py * a1 + pz * a2) / zz
            gy = (px * b0 + py * b1 + pz * b2) / zz
            gxlo, gxhi = min(gxlo, gx), max(gxhi, gx)
            gylo, gyhi = min(gylo, gy), max(gyhi, gy)
        if not ok:
            continue
        i0, i1 = cell_span(gxlo, gxhi, x0, dx, width)
        j0, j1 = cell_span(gylo, gyhi, y0, dy, height)
        for cj in range(j0, j1 + 1):
            for ci in range(i0, i1 + 1):
                for q in range(slot.shape[2]):
                    n = slot[cj, ci, q]
                    if n < 0:
                        break
                    ray = rays[n]
                    t_in, t_out = 0.0, free_len[ray]
                    for axis in range(3):
                        lo = lo0 if axis == 0 else (lo1 if axis == 1 else lo2)
                        d = dirs[ray, axis]
                        if abs(d) < 1e-15:
                            if not (lo < 0.0 < lo + v):
                                t_in = 1.0
                                t_out = 0.0
                            continue
                        ta, tb = lo / d, (lo + v) / d
                        t_in = max(t_in, min(ta, tb))
                        t_out = min(t_out, max(ta, tb))
                    if t_in < t_out:
                        flagged[i, j, k] = True


@numba.njit(cache=True)
def _slots(width, height, col, row, depth):
    """Up to ``depth`` positions (into the given ray list) of the rays in each cell."""
    slot = np.full((height, width, depth), -1, dtype=np.int64)
    for n in range(col.shape[0]):
        for q in range(depth):
            if slot[row[n], col[n], q] < 0:
                slot[row[n], col[n], q] = n
                break
    return slot


class VolumeCarver:
    """Accumulates range frames into the free and occupied voxels of a 3D ROI.

    Memory is two voxel masks plus one frame's direction maps, flat in the
    number of frames. With ``surface_reach`` (a bound on the finger radius,
    metres) it also keeps each frame's surface elements
    (:func:`~scan2cage.perception.surface_volume.volume_surface`) that meet
    the ROI grown by that reach and reach above ``z_cut`` + w: 80 bytes per
    element, growing with the frames (the sample mug, 640×480 depth, 1 cm
    reach: ~11,000 elements, 0.9 MB, per frame; a 20-frame log ~18 MB).
    """

    def __init__(self, roi: tuple[float, ...], a: SensorAssumptions, *,
                 z_cut: float | None = None, max_points: int = 20000,
                 surface_reach: float | None = None) -> None:
        self.roi = validate_roi(roi, 3)
        self.a = a
        if surface_reach is not None and not (isinstance(surface_reach, int | float)
                                              and math.isfinite(surface_reach)
                                              and surface_reach >= 0):
            raise InvalidInput(f"surface_reach must be a finite number >= 0 (metres), found "
                               f"{surface_reach!r}")
        self.surface_reach = surface_reach
        self._surface: list[SurfaceElements] = []
        v = a.voxel_size
        self.rho_p = a.min_feature_radius - v * math.sqrt(3) / 2 - NUMERIC_MARGIN
        if self.rho_p <= 0:
            raise InvalidInput(
                f"min_feature_radius ρ = {a.min_feature_radius} m must exceed half the voxel "
                f"diagonal ({v * math.sqrt(3) / 2:.4g} m) for voxel size {v} m: nothing could "
                f"be carved; use smaller voxels or a larger ρ")
        self.grid = Grid.covering(self.roi, v)
        self.pad = math.ceil(a.min_feature_radius / v) + 2
        self.ext = Grid.covering(self.roi, v, pad=self.pad)
        if np.prod(self.ext.shape) > 200_000_000:
            raise InvalidInput(f"ROI {self.roi} at voxel size {v} m needs {self.ext.shape} "
                               f"voxels; increase the voxel size")
        self.z_cut = z_cut
        self.covered = np.zeros(self.ext.shape, dtype=bool)
        self.occupied = np.zeros(self.grid.shape, dtype=bool)
        self.returned = np.zeros(self.grid.shape, dtype=bool)  # voxels holding a return
        self.seen_through = np.zeros(self.grid.shape, dtype=bool)  # occupied yet crossed
        self._sample = PointReservoir(max_points, dimension=3)
        self.counts = {"frames": 0, "rays": 0, "returns": 0, "bands": 0, "faces": 0}
        self.timings = {"maps_s": 0.0, "free_s": 0.0, "occupied_s": 0.0}
        if surface_reach is not None:
            self.timings["surface_s"] = 0.0

    def _free_lengths(self, b: RayBundle, ret: np.ndarray, fin: np.ndarray,
                      eps: np.ndarray) -> np.ndarray:
        r = np.asarray(b.ranges, dtype=float)
        with np.errstate(invalid="ignore"):
            free = np.where(ret, r - eps - NUMERIC_MARGIN, np.nan)
            if self.a.no_return_is_free:
                if not math.isfinite(b.max_range):
                    raise InvalidInput(f"{b.source}: no_return_is_free needs the sensor's "
                                       f"finite max range; this frame has none (give "
                                       f"max_range)")
                # only +inf (REP 117/118: nothing within range); NaN is an invalid reading
                free = np.where((r == np.inf) & fin, b.max_range - eps - NUMERIC_MARGIN, free)
            return np.where(free > 0, free, np.nan)

    def add(self, b: RayBundle, pose_error: tuple[float, float] | None = None) -> None:
        """Carve one frame and mark its returns' certainly-occupied voxels.

        ``pose_error`` (e_t metres, e_r radians) replaces the assumptions' pose error for
        this frame (e.g. dense multi-view depth, whose rays carry no lateral snapping error).
        """
        _check_bundle(b)
        t0 = time.perf_counter()
        a = self.a if pose_error is None else dataclasses.replace(
            self.a, pose_error_translation=pose_error[0], pose_error_rotation=pose_error[1])
        o = np.asarray(b.origin, dtype=float)
        dirs = np.asarray(b.directions, dtype=float)
        r = np.asarray(b.ranges, dtype=float)
        fin = np.all(np.isfinite(dirs), axis=1)
        with np.errstate(invalid="ignore"):
            ret = fin & np.isfinite(r) & (r > 0) & (r <= b.max_range)
        dirs = np.where(fin[:, None], dirs, 0.0)
        eps = ray_noise(a, b.range_noise, len(r), b.source)
        free = self._free_lengths(b, ret, fin, eps)
        hit = o + np.where(ret, r, 0.0)[:, None] * dirs
        big_r = a.min_thickness / 2
        certifies = ret & (eps < big_r)  # a ray with ε ≥ t/2 certifies nothing
        reach = 2 * big_r + np.where(certifies, eps, 0.0) + a.voxel_size
        lo = np.asarray(self.roi[:3]) - reach[:, None]
        hi = np.asarray(self.roi[3:]) + reach[:, None]
        if self.z_cut is not None:  # certain sets lie within 2R + ε of the hit
            lo[:, 2] = np.maximum(lo[:, 2], self.z_cut - reach)
        near_roi = certifies & np.all((hit >= lo) & (hit <= hi), axis=1)
        shrink = a.pose_margin(float(np.max((r + reach)[near_roi], initial=0.0))) + NUMERIC_MARGIN
        delta_free = a.pose_margin(float(np.nanmax(free, initial=0.0)))
        rho_p = self.rho_p - delta_free
        faces = face_maps(dirs, np.isfinite(free), b.image_shape)
        t1 = time.perf_counter()
        self.timings["maps_s"] += t1 - t0
        for face in faces:
            self._add_face(face, o, dirs, r, eps, free, near_roi, rho_p, shrink)
        tf = time.perf_counter()
        if rho_p > 0:
            _end_pass(self.covered, self.ext.origin, a.voxel_size, o, dirs, free, rho_p)
        self.timings["free_s"] += time.perf_counter() - tf
        inside = ret & np.all((hit >= np.asarray(self.roi[:3])) & (hit <= np.asarray(self.roi[3:])),
                              axis=1)
        self._sample.add(hit[inside])
        cell = np.floor((hit[inside] - self.grid.origin) / a.voxel_size).astype(np.int64)
        cell = np.minimum(cell, np.asarray(self.grid.shape) - 1)
        self.returned[tuple(cell.T)] = True
        if self.surface_reach is not None:
            ts = time.perf_counter()
            self._surface.append(volume_surface(b, a, self.roi, self.surface_reach,
                                                z_cut=self.z_cut))
            self.timings["surface_s"] += time.perf_counter() - ts
        self.counts["frames"] += 1
        self.counts["rays"] += len(r)
        self.counts["returns"] += int(ret.sum())
        self.counts["faces"] += len(faces)

    def _add_face(self, face: FaceMap, o, dirs, r, eps, free, near_roi, rho_p, shrink) -> None:
        a = self.a
        t0 = time.perf_counter()
        width, height = face.grid.width, face.grid.height
        big_r = a.min_thickness / 2
        todo = near_roi[face.rays]
        seg, rep = _segment_maps(width, height, face.col, face.row, face.rays, free)
        near = far = None
        sel = np.flatnonzero(todo)
        if len(sel) and big_r - shrink > 0:
            rays = face.rays[sel]
            footprint = float(np.median(r[rays])) * max(face.grid.dx, face.grid.dy)
            steps = np.array(sorted({*_NEAR_STEPS, *(max(1, round(f * big_r / footprint))
                                                    for f in _FAR_STEPS)}))
            gamma = tilt_limits_3d(dirs, r, free, rays, face.col[sel], face.row[sel], rep,
                                   eps[rays], big_r, steps, _SECTORS, _PIECES)
            lams = r[rays][:, None] + eps[rays][:, None] * np.linspace(-1.0, 1.0, _PIECES + 1)
            slot = _slots(width, height, face.col[sel], face.row[sel], 2)
            near, far = _band_maps(face.grid, face.g[sel], slot, lams, np.cos(gamma),
                                   np.sin(gamma), big_r, shrink)
            self.counts["bands"] += int(np.isfinite(far).sum())
        seg_t = build_table(round_f32(seg, down=True), True)
        t1 = time.perf_counter()
        if rho_p > 0:
            _free_pass(self.covered, self.ext.origin, a.voxel_size, o, rho_p, face.grid, seg_t,
                       rep, dirs, free)
        t2 = time.perf_counter()
        if far is not None and np.isfinite(far).any():
            near_t = build_table(round_f32(near, down=False), True)
            far_t = build_table(round_f32(far, down=True), False)
            _occupied_pass(self.occupied, self.grid.origin, a.voxel_size, o, face.grid,
                           near_t, far_t)
        if self.occupied.any():
            slot = _slots(width, height, face.col, face.row, 2)
            _seen_through_pass(self.occupied, self.seen_through, self.grid.origin, a.voxel_size,
                               o, face.grid, slot, face.rays, dirs, free)
        t3 = time.perf_counter()
        self.timings["maps_s"] += t1 - t0
        self.timings["free_s"] += t2 - t1
        self.timings["occupied_s"] += t3 - t2

    def bounds(self) -> Bounds:
        """The bounds so far; :class:`InvalidGeometry` if the data contradict the assumptions."""
        t0 = time.perf_counter()
        v = self.a.voxel_size
        p = self.pad
        core = tuple(slice(p, p + n) for n in self.grid.shape)
        centres = ~self.covered  # voxels that may hold the centre of a ball of P
        centres = ndimage.binary_dilation(centres, structure=np.ones((3, 3, 3), dtype=bool))
        if not centres.any():
            outer = np.zeros(self.grid.shape, dtype=bool)
        elif centres.all():
            outer = np.ones(self.grid.shape, dtype=bool)
        else:
            dist = ndimage.distance_transform_edt(~centres)
            outer = (dist <= self.a.min_feature_radius / v + 1e-9)[core]
        # P⁺ holds every observed point: a measured point may lie up to ε in front of the
        # surface, in space other beams carved, so its voxel is kept (counted in the report)
        stray = int((self.returned & ~outer).sum())
        outer = outer | self.returned
        conflict = (self.occupied & ~outer) | self.seen_through
        if conflict.any():
            raise InvalidGeometry(
                f"the frames contradict the assumptions: {int(conflict.sum())} voxels are both "
                f"certainly occupied and free (carved, or crossed by a free segment); check "
                f"range_noise, min_thickness (walls thinner than t?), min_feature_radius and "
                f"the pose errors")
        inner = self.occupied & self.grid.inside(self.roi)
        z = self.grid.origin[2] + v * np.arange(self.grid.shape[2])
        if self.z_cut is not None:
            outer[:, :, z + v <= self.z_cut] = False
            inner[:, :, z < self.z_cut] = False
        outer, grown = well_composed(outer, grow=True)
        inner, removed = well_composed(inner, grow=False)
        vol = float(np.prod(np.subtract(self.roi[3:], self.roi[:3])))
        cell = v ** 3
        surface = (None if self.surface_reach is None
                   else SurfaceElements.concatenate(self._surface, 3))
        stats = {
            **self.counts,
            "grid_shape": list(self.grid.shape),
            "grid_origin_m": self.grid.origin.tolist(),
            "z_cut_m": self.z_cut,
            "roi_volume_m3": vol,
            "inner_volume_m3": float(inner.sum()) * cell,
            "outer_volume_m3": float(outer.sum()) * cell,
            "unknown_fraction": unknown_fraction(outer, inner, self.grid, self.roi),
            "mesh_repair": {"outer_voxels_added": grown, "inner_voxels_removed": removed},
            "cells_kept_for_returns": stray,
            "timings_s": {**self.timings, "finish_s": time.perf_counter() - t0},
        }
        if surface is not None:
            stats["surface"] = {**surface.to_stats(), "reach_m": self.surface_reach,
                                "bytes": int(surface.vertices.nbytes + surface.tolerance.nbytes)}
        return Bounds(dimension=3, roi=self.roi, inner=GridSet(self.grid, inner),
                      outer=GridSet(self.grid, outer), assumptions=self.a,
                      points=self._sample.points(), stats=stats, surface=surface)


def volume_bounds(frames: Iterable[RayBundle], roi: tuple[float, ...], a: SensorAssumptions, *,
                  z_cut: float | None = None) -> Bounds:
    """P⁻ and P⁺ inside ``roi`` = (xmin, ymin, zmin, xmax, ymax, zmax) from a stream of frames."""
    carver = VolumeCarver(roi, a, z_cut=z_cut)
    for b in frames:
        carver.add(b)
    return carver.bounds()
