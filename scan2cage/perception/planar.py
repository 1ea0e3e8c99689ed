"""2D bounds from planar scans: P⁻ ⊆ P_true ⊆ P⁺ as unions of grid cells, rounded on the safe side.

Each beam's ε is the larger of the declared range noise and the beam's own
bound when the scan carries one (:func:`~scan2cage.perception.assumptions.ray_noise`).

Free space. With q_i = o + (r_i − ε)u_i every segment [o, q_i) is free.
Between neighbouring beams let T = (o, q_i, q_{i+1}), L = |q_i − q_{i+1}| < 2ρ.
A disc D ⊂ P of radius ρ (P is a union of such discs) misses both free sides
of T, so D ∩ T is a cap of D cut by the line q_i q_{i+1} with base ≤ L (a
major cap would put a diameter 2ρ > L inside T, wider than T ever is), of
height ≤ s = ρ − √(ρ² − L²/4). So the part of T farther than s from that
line — the triangle similar to T with ratio (h − s)/h, h the distance from o
to the line — is free. The shrink is perpendicular to the chord, so it stays
sound at grazing incidence (shrinking the ranges by s would not). The
neighbour gap only filters pairs further. Where L ≥ 2ρ (far returns within G
of each other), the two segments cut back to a common length ℓ ≤ ρ·cot(θ/2)
span a triangle that passes (:func:`_truncated_depth`). A grid cell is free when it lies
inside one scan's fan of such triangles (with a pose error δ: when the cell
grown by δ does); P⁺ is every ROI cell never proven free.

Occupied space. Each return's certain set is the intersection of four discs
(:mod:`~scan2cage.perception.tangent_balls`), tilts bounded by the free
points of up to ``window`` beams on each side; a cell is in P⁻ when its four
corners lie in all four discs of one return.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from typing import Any

import numba
import numpy as np

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.ingest.records import PlanarScan
from scan2cage.perception.assumptions import NUMERIC_MARGIN, SensorAssumptions, ray_noise
from scan2cage.perception.bounds import Bounds, PointReservoir, validate_roi
from scan2cage.perception.grid import Grid, GridSet, cell_span, unknown_fraction
from scan2cage.perception.surface import SurfaceElements, planar_surface
from scan2cage.perception.tangent_balls import lens_centres, tilt_limits_2d

__all__ = ["PlanarCarver", "fan_wedges", "planar_bounds", "scan_lenses", "scan_plane_height"]

_SAME_HEIGHT = 1e-6  # m: scan origins' z closer than this are one height (float noise)
_MAX_STEP = math.pi / 2  # beams further apart never span a triangle
_ANGLE_PAD = 1e-12  # radians added to each side of a cell's angular span
_BLOCK = 16  # cells per block side in the coarse-to-fine free test


def _check_scan(scan: PlanarScan) -> None:
    n = len(scan.ranges)
    o = np.asarray(scan.origin, dtype=float)
    d = np.asarray(scan.directions, dtype=float)
    if o.shape != (2,) or not np.all(np.isfinite(o)):
        raise InvalidInput(f"{scan.source}: scan origin must be 2 finite numbers, found {o!r}")
    if d.shape != (n, 2) or np.asarray(scan.neighbours).shape != (max(n - 1, 0),):
        raise InvalidInput(f"{scan.source}: {n} ranges need ({n}, 2) directions and {n - 1} "
                           f"neighbour flags, found {d.shape} and "
                           f"{np.asarray(scan.neighbours).shape}")
    if not np.all(np.isfinite(d)) or np.abs(np.linalg.norm(d, axis=1) - 1).max(initial=0) > 1e-6:
        raise InvalidInput(f"{scan.source}: beam directions must be finite unit vectors")
    if not math.isfinite(scan.max_range) or scan.max_range <= 0:
        raise InvalidInput(f"{scan.source}: max_range must be finite and > 0, found "
                           f"{scan.max_range!r}")


def _returns(scan: PlanarScan) -> np.ndarray:
    """Beams with a usable return: finite, 0 < r ≤ max_range (others carve nothing)."""
    r = np.asarray(scan.ranges, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r > 0) & (r <= scan.max_range)


def _noise(scan: PlanarScan, a: SensorAssumptions) -> np.ndarray:
    """Each beam's range-noise bound ε_i (inf: the beam carves and certifies nothing)."""
    return ray_noise(a, scan.range_noise, len(scan.ranges), scan.source)


def _free_lengths(scan: PlanarScan, a: SensorAssumptions) -> np.ndarray:
    """Length of each beam's free segment from the origin (NaN where nothing is free)."""
    r = np.asarray(scan.ranges, dtype=float)
    ret = _returns(scan)
    eps = _noise(scan, a)
    with np.errstate(invalid="ignore"):
        free = np.where(ret, r - eps - NUMERIC_MARGIN, np.nan)
        if a.no_return_is_free:  # only REP 117's +inf: NaN is an invalid reading
            free = np.where(r == np.inf, scan.max_range - eps - NUMERIC_MARGIN, free)
        return np.where(free > 0, free, np.nan)


def fan_wedges(scan: PlanarScan, a: SensorAssumptions, *, checked: bool = False
               ) -> tuple[np.ndarray, np.ndarray]:
    """The scan's free triangles as wedges: boundary angles (n,) and safe depths (n − 1,).

    Wedge i spans angles [phi[i], phi[i+1]] (increasing, unwrapped) and is
    free from the origin out to distance ``depth[i]`` along every direction
    in it (NaN: not carved). ``depth`` is the distance from o to the shrunk
    triangle's far edge, minimised over the wedge. ``checked``: the scan was
    validated already.

    >>> from scan2cage.ingest.records import PlanarScan
    >>> ang = np.array([-0.01, 0.01])
    >>> s = PlanarScan(0, "t#0", np.zeros(2), np.stack([np.cos(ang), np.sin(ang)], 1),
    ...                np.array([1.0, 1.0]), np.array([True]), 10.0)
    >>> phi, depth = fan_wedges(s, SensorAssumptions(range_noise=0.01, min_thickness=0.03))
    >>> bool(0.98 < depth[0] < 0.99)
    True
    """
    if not checked:
        _check_scan(scan)
    u = np.asarray(scan.directions, dtype=float)
    free = _free_lengths(scan, a)
    r = np.asarray(scan.ranges, dtype=float)
    nbr = np.asarray(scan.neighbours, dtype=bool)
    ret = _returns(scan)
    phi = np.unwrap(np.arctan2(u[:, 1], u[:, 0]))
    if len(phi) >= 2 and phi[-1] < phi[0]:  # clockwise scan: reverse to increasing angles
        phi, u, free, r, ret, nbr = phi[::-1], u[::-1], free[::-1], r[::-1], ret[::-1], nbr[::-1]
    if len(u) < 2:
        return phi, np.full(0, np.nan)
    rho = a.min_feature_radius
    meas = np.where(ret, r, scan.max_range)
    p = meas[:, None] * u
    q = np.nan_to_num(free)[:, None] * u  # relative to the origin
    q0, q1 = q[:-1], q[1:]
    step = np.diff(phi)
    chord = np.linalg.norm(q1 - q0, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cross = q0[:, 0] * q1[:, 1] - q0[:, 1] * q1[:, 0]
        height = np.abs(cross) / chord
        sag = rho - np.sqrt(np.maximum(rho * rho - chord * chord / 4, 0.0))
        ratio = (height - sag - NUMERIC_MARGIN) / height
        # foot of the perpendicular from o on the chord, as a fraction along q0 -> q1
        t = -np.einsum("ij,ij->i", q0, q1 - q0) / (chord * chord)
    ok = (nbr & np.isfinite(free[:-1]) & np.isfinite(free[1:])
          & (np.linalg.norm(p[1:] - p[:-1], axis=1) <= a.neighbour_gap)
          & (chord < 2 * rho) & (step > 0) & (step < _MAX_STEP) & (ratio > 0))
    ends = np.minimum(np.linalg.norm(q0, axis=1), np.linalg.norm(q1, axis=1))
    with np.errstate(invalid="ignore"):
        depth = ratio * np.where((t > 0) & (t < 1), height, ends)
    depth = np.where(ok, depth, np.nan)
    # not across a depth jump (a silhouette): the ρ assumption is most often broken there,
    # by the sharp edges of real objects (the CARMEN log's door frames)
    one_surface = np.linalg.norm(p[1:] - p[:-1], axis=1) <= a.neighbour_gap
    depth = np.fmax(depth, _truncated_depth(free, step, nbr & one_surface, rho))
    if phi[-1] - phi[0] >= 2 * math.pi:  # overlapping sweep: keep the first full turn only
        keep = (phi[1:] - phi[0]) < 2 * math.pi - 1e-9
        depth = np.where(keep, depth, np.nan)
    return phi, depth


def _truncated_depth(free: np.ndarray, step: np.ndarray, pairs: np.ndarray, rho: float
                     ) -> np.ndarray:
    """Safe depth of each wedge whose two free segments are cut back to a common length ℓ.

    Any sub-segments [o, ℓu) of free segments are free, so the sagitta argument
    holds for the isosceles triangle they span. Its chord 2ℓ·sin(θ/2) stays
    below 2ρ for ℓ ≤ ρ·cot(θ/2), where the safe depth ℓ·cos(θ/2) − s peaks at
    ρ(1/sin(θ/2) − 1). This carves the near part of wedges whose full triangle
    has a chord ≥ 2ρ: far returns, and beams without a return under
    ``no_return_is_free``. ``pairs`` selects the wedges (NaN elsewhere).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        half = step / 2
        ell = np.fmin(np.fmin(free[:-1], free[1:]), rho / np.tan(half))
        chord = 2 * ell * np.sin(half)
        sag = rho - np.sqrt(np.maximum(rho * rho - chord * chord / 4, 0.0))
        depth = ell * np.cos(half) - sag - NUMERIC_MARGIN
        usable = (pairs & np.isfinite(free[:-1]) & np.isfinite(free[1:]) & (step > 0)
                  & (step < _MAX_STEP) & (chord < 2 * rho) & (depth > 0))
    return np.where(usable, depth, np.nan)


@numba.njit(cache=True)
def _sparse_tables(values):
    """Range-min and range-max sparse tables of ``values`` (NaN counts as -1: not free)."""
    n = values.shape[0]
    levels = 1
    while (1 << levels) <= n:
        levels += 1
    lo = np.full((levels, n), -1.0)
    hi = np.full((levels, n), -1.0)
    for i in range(n):
        v = values[i] if values[i] == values[i] else -1.0
        lo[0, i] = v
        hi[0, i] = v
    for k in range(1, levels):
        h = 1 << (k - 1)
        for i in range(n - (1 << k) + 1):
            lo[k, i] = min(lo[k - 1, i], lo[k - 1, i + h])
            hi[k, i] = max(hi[k - 1, i], hi[k - 1, i + h])
    return lo, hi


@numba.njit(cache=True)
def _query(table, lo, hi, use_max):
    k = 0
    while (1 << (k + 1)) <= hi - lo + 1:
        k += 1
    a, b = table[k, lo], table[k, hi - (1 << k) + 1]
    return max(a, b) if use_max else min(a, b)


@numba.njit(cache=True)
def _box_status(x0, y0, x1, y1, sx, sy, phi, tmin, tmax, delta):
    """1: the box (grown by delta) is free; -1: no part of it can be proven free; 0: neither."""
    x0 -= delta
    y0 -= delta
    x1 += delta
    y1 += delta
    if x0 <= sx <= x1 and y0 <= sy <= y1:
        return 0
    cx, cy = 0.5 * (x0 + x1) - sx, 0.5 * (y0 + y1) - sy
    ac = math.atan2(cy, cx)
    lo, hi, dmax = 1e9, -1e9, 0.0
    for k in range(4):
        px = (x0 if k % 2 == 0 else x1) - sx
        py = (y0 if k < 2 else y1) - sy
        dmax = max(dmax, math.hypot(px, py))
        rel = math.atan2(py, px) - ac
        if rel > math.pi:
            rel -= 2 * math.pi
        elif rel < -math.pi:
            rel += 2 * math.pi
        lo = min(lo, rel)
        hi = max(hi, rel)
    dx = max(x0 - sx, 0.0, sx - x1)
    dy = max(y0 - sy, 0.0, sy - y1)
    dmin = math.hypot(dx, dy) - 2 * delta
    lo += ac - _ANGLE_PAD
    hi += ac + _ANGLE_PAD
    turns = math.floor((lo - phi[0]) / (2 * math.pi))
    lo -= 2 * math.pi * turns
    hi -= 2 * math.pi * turns
    n = phi.shape[0]
    if lo >= phi[n - 1]:
        return -1
    i0 = max(np.searchsorted(phi, lo, side="right") - 1, 0)
    i1 = min(max(np.searchsorted(phi, hi, side="left") - 1, i0), n - 2)
    if _query(tmax, i0, i1, True) <= dmin:
        return -1
    if hi > phi[n - 1]:
        return 0
    return 1 if _query(tmin, i0, i1, False) > dmax else 0


@numba.njit(cache=True)
def _carve(free, block_free, ox, oy, cell, sx, sy, phi, tmin, tmax, delta):
    """Mark the cells lying inside the fan: blocks, then 4×4 sub-blocks, then cells."""
    nx, ny = free.shape
    bx, by = block_free.shape
    sub = 4
    for bi in range(bx):
        for bj in range(by):
            if block_free[bi, bj]:
                continue
            i0, j0 = bi * _BLOCK, bj * _BLOCK
            i1, j1 = min(i0 + _BLOCK, nx), min(j0 + _BLOCK, ny)
            st = _box_status(ox + i0 * cell, oy + j0 * cell, ox + i1 * cell, oy + j1 * cell,
                             sx, sy, phi, tmin, tmax, delta)
            if st == 1:
                block_free[bi, bj] = True
                free[i0:i1, j0:j1] = True
                continue
            if st == -1:
                continue
            for si in range(i0, i1, sub):
                for sj in range(j0, j1, sub):
                    si1, sj1 = min(si + sub, i1), min(sj + sub, j1)
                    st = _box_status(ox + si * cell, oy + sj * cell, ox + si1 * cell,
                                     oy + sj1 * cell, sx, sy, phi, tmin, tmax, delta)
                    if st == 1:
                        free[si:si1, sj:sj1] = True
                        continue
                    if st == -1:
                        continue
                    for i in range(si, si1):
                        for j in range(sj, sj1):
                            if not free[i, j] and _box_status(
                                    ox + i * cell, oy + j * cell, ox + (i + 1) * cell,
                                    oy + (j + 1) * cell, sx, sy, phi, tmin, tmax, delta) == 1:
                                free[i, j] = True


@numba.njit(cache=True)
def _mark_lenses(occ, ox, oy, cell, centres, radius):
    nx, ny = occ.shape
    r2 = radius * radius
    for m in range(centres.shape[0]):
        xlo, xhi, ylo, yhi = -1e300, 1e300, -1e300, 1e300
        for k in range(4):
            xlo = max(xlo, centres[m, k, 0] - radius)
            xhi = min(xhi, centres[m, k, 0] + radius)
            ylo = max(ylo, centres[m, k, 1] - radius)
            yhi = min(yhi, centres[m, k, 1] + radius)
        if xlo >= xhi or ylo >= yhi:
            continue
        i0, i1 = cell_span(xlo, xhi, ox, cell, nx)
        j0, j1 = cell_span(ylo, yhi, oy, cell, ny)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if occ[i, j]:
                    continue
                inside = True
                for c in range(4):
                    px = ox + (i + (c % 2)) * cell
                    py = oy + (j + (c // 2)) * cell
                    for k in range(4):
                        dx = px - centres[m, k, 0]
                        dy = py - centres[m, k, 1]
                        if dx * dx + dy * dy >= r2:
                            inside = False
                            break
                    if not inside:
                        break
                if inside:
                    occ[i, j] = True


def scan_lenses(scan: PlanarScan, a: SensorAssumptions, roi: tuple[float, ...], *,
                window: int = 24, checked: bool = False) -> tuple[np.ndarray, float]:
    """Disc centres (m, 4, 2) and disc radius of the certain sets of the returns near ``roi``.

    ``checked``: the scan was validated already.
    """
    if not checked:
        _check_scan(scan)
    o = np.asarray(scan.origin, dtype=float)
    u = np.asarray(scan.directions, dtype=float)
    r = np.asarray(scan.ranges, dtype=float)
    big_r = a.min_thickness / 2
    eps = _noise(scan, a)
    ret = _returns(scan) & (eps < big_r)  # a beam with ε ≥ t/2 certifies nothing
    hit = o + np.where(ret, r, 0.0)[:, None] * u
    reach = 2 * big_r + np.where(ret, eps, 0.0)
    near = (ret & (hit[:, 0] >= roi[0] - reach) & (hit[:, 0] <= roi[2] + reach)
            & (hit[:, 1] >= roi[1] - reach) & (hit[:, 1] <= roi[3] + reach))
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        return np.empty((0, 4, 2)), big_r
    free = _free_lengths(scan, a)
    lim_pos, lim_neg = tilt_limits_2d(u, r, free, idx, eps[idx], big_r, window)
    radius = big_r - a.pose_margin(float((r[idx] + reach[idx]).max())) - NUMERIC_MARGIN
    centres = lens_centres(o, u[idx], r[idx], -lim_neg, lim_pos, noise=eps[idx], radius=big_r)
    return centres, radius


class PlanarCarver:
    """Accumulates scans into the free and occupied cells of a 2D ROI grid.

    >>> c = PlanarCarver((0, 0, 1, 1), SensorAssumptions(voxel_size=0.1))
    >>> round(c.bounds().outer.measure, 9)  # nothing seen: all of the ROI may be object
    1.0
    """

    def __init__(self, roi: tuple[float, ...], a: SensorAssumptions, *,
                 max_points: int = 20000) -> None:
        self.roi = validate_roi(roi, 2)
        self.a = a
        self.grid = Grid.covering(self.roi, a.voxel_size)
        if np.prod(self.grid.shape) > 100_000_000:
            raise InvalidInput(f"ROI {self.roi} at cell size {a.voxel_size} m needs "
                               f"{self.grid.shape} cells; increase the voxel size")
        self.free = np.zeros(self.grid.shape, dtype=bool)
        self.occupied = np.zeros(self.grid.shape, dtype=bool)
        self.returned = np.zeros(self.grid.shape, dtype=bool)  # cells holding a return
        self._blocks = np.zeros(tuple(-(-n // _BLOCK) for n in self.grid.shape), dtype=bool)
        self._sample = PointReservoir(max_points, dimension=2)
        self._surface: list[SurfaceElements] = []
        self.counts = {"scans": 0, "beams": 0, "returns": 0, "wedges_carved": 0, "lenses": 0}
        self.timings = {"free_s": 0.0, "occupied_s": 0.0, "surface_s": 0.0}
        self._heights = [np.inf, -np.inf]  # least and greatest scan origin z seen

    def add(self, scan: PlanarScan) -> None:
        """Carve one scan's free wedges and mark its returns' certain cells."""
        t0 = time.perf_counter()
        _check_scan(scan)
        phi, depth = fan_wedges(scan, self.a, checked=True)
        ox, oy = self.grid.origin
        if np.isfinite(depth).any():
            delta = self.a.pose_margin(float(np.nanmax(depth)))
            tmin, tmax = _sparse_tables(depth)
            _carve(self.free, self._blocks, ox, oy, self.grid.cell, float(scan.origin[0]),
                   float(scan.origin[1]), phi, tmin, tmax, delta)
        t1 = time.perf_counter()
        centres, radius = scan_lenses(scan, self.a, self.roi, checked=True)
        if len(centres) and radius > 0:
            _mark_lenses(self.occupied, ox, oy, self.grid.cell, centres, radius)
        t2 = time.perf_counter()
        self._surface.append(planar_surface(scan, self.a, self.roi))
        self.timings["surface_s"] += time.perf_counter() - t2
        ret = _returns(scan)
        pts = np.asarray(scan.origin) + (np.asarray(scan.ranges)[ret, None]
                                         * np.asarray(scan.directions)[ret])
        x0, y0, x1, y1 = self.roi
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        self._sample.add(pts[inside])
        cell = np.floor((pts[inside] - self.grid.origin) / self.grid.cell).astype(np.int64)
        cell = np.minimum(cell, np.asarray(self.grid.shape) - 1)
        self.returned[tuple(cell.T)] = True
        self._heights = [min(self._heights[0], scan.height), max(self._heights[1], scan.height)]
        self.counts["scans"] += 1
        self.counts["beams"] += len(ret)
        self.counts["returns"] += int(ret.sum())
        self.counts["wedges_carved"] += int(np.isfinite(depth).sum())
        self.counts["lenses"] += len(centres)
        self.timings["free_s"] += t1 - t0
        self.timings["occupied_s"] += t2 - t1

    def bounds(self) -> Bounds:
        """The bounds so far; :class:`InvalidGeometry` if the data contradict the assumptions."""
        conflict = self.occupied & self.free
        if conflict.any():
            raise InvalidGeometry(
                f"the scans contradict the assumptions: {int(conflict.sum())} cells are both "
                f"certainly occupied and seen through (free); increase range_noise, "
                f"min_thickness or the pose errors")
        inner = GridSet(self.grid, self.occupied & self.grid.inside(self.roi))
        # P⁺ holds every observed point: a measured point may lie up to ε in front of the
        # surface, in space other beams carved, so its cell is kept (counted in the report)
        stray = int((self.returned & self.free).sum())
        outer = GridSet(self.grid, ~self.free | self.returned)
        x0, y0, x1, y1 = self.roi
        stats = {
            **self.counts,
            "grid_shape": list(self.grid.shape),
            "roi_area_m2": (x1 - x0) * (y1 - y0),
            "inner_area_m2": inner.measure,
            "outer_area_m2": outer.measure,
            "unknown_fraction": unknown_fraction(outer.mask, inner.mask, self.grid, self.roi),
            "cells_kept_for_returns": stray,
            # the plane the bounds lie in, in the fixed frame (the scans' origins' z)
            "scan_plane_z_m": ({"min": self._heights[0], "max": self._heights[1]}
                               if self.counts["scans"] else None),
            "timings_s": dict(self.timings),
        }
        surface = SurfaceElements.concatenate(self._surface, 2)
        stats["surface"] = surface.to_stats()
        return Bounds(dimension=2, roi=self.roi, inner=inner, outer=outer, assumptions=self.a,
                      points=self._sample.points(), stats=stats, surface=surface)


def scan_plane_height(stats: dict[str, Any]) -> tuple[float, str]:
    """The z in the fixed frame of the plane 2D bounds lie in, from their ``stats``
    (``scan_plane_z_m``: the scans' origins), and how it was chosen — so answers in the
    plane become full 3D positions that line up with the log.

    >>> scan_plane_height({"scan_plane_z_m": {"min": 0.2, "max": 0.2}})
    (0.2, "the scans' origins' z in the fixed frame")
    >>> scan_plane_height({"scan_plane_z_m": {"min": 0.1, "max": 0.3}})[1]
    "the middle of the scans' origins' z in the fixed frame (0.1 to 0.3 m)"
    """
    span = stats.get("scan_plane_z_m")
    if not span:
        return 0.0, "no scan height recorded: z = 0"
    lo, hi = float(span["min"]), float(span["max"])
    if hi - lo <= _SAME_HEIGHT:
        return (lo + hi) / 2, "the scans' origins' z in the fixed frame"
    return (lo + hi) / 2, (f"the middle of the scans' origins' z in the fixed frame "
                           f"({lo:.6g} to {hi:.6g} m)")


def planar_bounds(scans: Iterable[PlanarScan], roi: tuple[float, ...],
                  a: SensorAssumptions) -> Bounds:
    """P⁻ and P⁺ inside ``roi`` = (xmin, ymin, xmax, ymax) from a stream of scans.

    Memory is flat in the stream's length (two cell masks and a point sample).
    """
    carver = PlanarCarver(roi, a)
    for scan in scans:
        carver.add(scan)
    return carver.bounds()
