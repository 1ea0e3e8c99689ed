"""The observed surface of one 3D frame as barriers: triangles of grid-neighbouring returns.

The 3D counterpart of :func:`~scan2cage.perception.surface.planar_surface`
(read its module docstring first): each element E comes with a tolerance w
such that every point of E lies within w of the object P, so that
E ⊕ B(r − w) ⊆ P ⊕ B(r) for a finger of radius r > w.

Point elements (no assumption). A return p_i lies within ε_i + δ of P: its
true point s_i is on P's surface, within ε_i of the measured one along the
ray (in the true pose), and the pose error moves it by at most δ. Every
return is a point element (a triangle with three equal corners) with
w = ε_i + δ.

Triangle elements (under ``surface_continuity``). Let p_1, p_2, p_3 be the
returns of three rays that are corners of one 2×2 block of the sensor's
pixel grid (so no other ray of the frame points between them), each edge at
most the neighbour gap G, and s_1, s_2, s_3 their true points. The 2D
argument used that an arc from s_i to s_{i+1} must cross the perpendicular
through each chord point; a surface between three points need not cross the
normal line through each triangle point (it may pass beside it), so the 3D
assumption says so: *the surface of P contains a patch through s_1, s_2, s_3
whose orthogonal projection onto their plane covers the triangle
S = s_1 s_2 s_3, and which stays within h of that plane* — e.g. P's surface
over S is a height field over S's plane whose second derivative along every
direction lies in [−1/ρ, 1/ρ]. h is the sagitta of a sphere of radius ρ
over the smallest circle enclosing S: h = ρ − √(ρ² − R_S²), R_S that circle's
radius. Why that h holds for such a height field f (f = 0 at the corners):
with c the centre and R_S the radius of the smallest enclosing circle,
g(x) = f(x) + (|x − c|² − R_S²)/(2ρ) is convex and ≤ 0 at the corners, hence
on S, so f ≤ R_S²/(2ρ) ≤ h on S; the same for −f. R_S is not known, but
each s_i is within ε_i (along its ray, in the true pose, where the measured
triangle is congruent to the logged one) of the measured corner, so the
ball of radius R + max ε_i around the measured triangle's enclosing centre
holds all s_i: R_S ≤ R + max ε_i, R the measured triangle's radius. (The
triangle's circumradius would do for acute triangles; for obtuse ones the
smallest enclosing circle — half the longest edge — is the right, smaller,
radius.)

Then every point of the measured triangle is within w of P: for m' = Σλ_i p_i
take m = Σλ_i s_i ∈ S; the patch has a point q projecting onto m, and
|q − m| = dist(q, plane) ≤ h, so dist(m, P) ≤ h; and
|m' − m| ≤ Σλ_i |p_i − s_i| ≤ max ε_i + δ. So w = max ε_i + h + δ. A triangle
qualifies when h is finite (R + max ε < ρ).

What the assumption excludes: concave bends and creases sharper than ρ
(where two faces meet at an inside corner a triangle across the crease
stands off the surface by up to about half its size), silhouettes and depth
steps (the edge test with G removes most; the C-space step drops elements
that P⁺ proves wrong), and holes narrower than the pixel pitch. The 2D
``surface_continuity`` assumption ("within the sagitta of the chord") rests
on the same kind of statement, concave corners included.

Which triangles are kept. A triangle's every point is within its
min-enclosing radius R of one of its corners (Σλ_i|m − p_i|² =
Σλ_i|p_i − c|² − |m − c|² ≤ R² for m = Σλ_i p_i), and each corner's own
point element has w_i ≤ w − h; so when R ≤ h the triangle adds nothing to
its corners' point elements and is dropped (counted). On dense depth images
nearly every triangle is dropped this way; the triangles matter where the
returns are sparse (lidars, far surfaces).

Frames without an image grid (unorganised clouds, whose triangles come from
a triangulation of directions) give point elements only: a triangulation
spans a hole whose rays returned nothing as readily as a surface, and such a
cloud does not say which rays returned nothing.
"""

from __future__ import annotations

import math
from collections import Counter

import numba
import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.ingest.records import RayBundle
from scan2cage.perception.assumptions import NUMERIC_MARGIN, SensorAssumptions, ray_noise
from scan2cage.perception.surface import SurfaceElements

__all__ = ["enclosing_radius", "volume_surface"]

SKIP_NO_GRID = "frame without an image grid (unorganised cloud): no neighbour rule"
_REASONS = ("kept", "corners not in one 2×2 pixel block", "an edge longer than the neighbour gap",
            "too wide for the feature radius",
            "no wider than its sagitta: its corners' point elements cover it")


def enclosing_radius(tri: np.ndarray) -> np.ndarray:
    """Radius of the smallest circle around each triangle (t, 3, 3): the circumradius when
    acute, half the longest edge otherwise.

    >>> t = np.array([[[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 0, 0], [4, 0, 0], [2, 1, 0]]])
    >>> enclosing_radius(t.astype(float)).round(6).tolist()  # right: √2; obtuse: 2
    [1.414214, 2.0]
    """
    tri = np.ascontiguousarray(tri, dtype=float).reshape(-1, 3, 3)
    return _enclosing_radii(tri)


@numba.njit(cache=True)
def _radius(p: np.ndarray, a: int, b: int, c: int) -> float:
    """Smallest enclosing circle radius of the triangle p[a], p[b], p[c]."""
    ux, uy, uz = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
    vx, vy, vz = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
    wx, wy, wz = vx - ux, vy - uy, vz - uz
    s0 = ux * ux + uy * uy + uz * uz
    s1 = vx * vx + vy * vy + vz * vz
    s2 = wx * wx + wy * wy + wz * wz
    top = max(s0, s1, s2)
    longest = math.sqrt(top)
    if 2 * top >= s0 + s1 + s2:  # right or obtuse: the longest edge is a diameter
        return 0.5 * longest
    cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    area2 = math.sqrt(cx * cx + cy * cy + cz * cz)
    circum = math.sqrt(s0 * s1 * s2) / (2 * area2) if area2 > 0 else math.inf
    # an acute triangle's circumradius lies in [longest/2, longest/√3]: clamp rounding into it
    return min(max(circum, 0.5 * longest), longest / math.sqrt(3.0))


@numba.njit(cache=True)
def _enclosing_radii(tri):
    out = np.empty(tri.shape[0])
    for t in range(tri.shape[0]):
        out[t] = _radius(tri[t], 0, 1, 2)
    return out


@numba.njit(cache=True)
def _dist2(p, i, j):
    return (p[i, 0] - p[j, 0]) ** 2 + (p[i, 1] - p[j, 1]) ** 2 + (p[i, 2] - p[j, 2]) ** 2


@numba.njit(cache=True)
def _triangle_pass(tri, use, pix, width, p, eps, gap, rho):
    """Per triangle of three used returns: keep it (its max ε and sagitta) or say why not.

    Ray i is pixel divmod(i, width) when ``width`` > 0, else ``pix[i]`` (row, col).

    ``reason`` per triangle: -1 not three used returns, 0 kept, 1 not one 2×2 pixel block,
    2 an edge longer than ``gap``, 3 too wide for ``rho``, 4 covered by its corners.
    """
    n = tri.shape[0]
    reason = np.full(n, -1, dtype=np.int8)
    e_max = np.zeros(n)
    h = np.zeros(n)
    for t in range(n):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        if not (use[a] and use[b] and use[c]):
            continue
        if width > 0:
            ra, ca = a // width, a % width
            rb, cb = b // width, b % width
            rc, cc = c // width, c % width
        else:
            ra, ca, rb, cb = pix[a, 0], pix[a, 1], pix[b, 0], pix[b, 1]
            rc, cc = pix[c, 0], pix[c, 1]
        if max(ra, rb, rc) - min(ra, rb, rc) > 1 or max(ca, cb, cc) - min(ca, cb, cc) > 1:
            reason[t] = 1
            continue
        g2 = gap * gap
        if (_dist2(p, a, b) > g2 or _dist2(p, b, c) > g2 or _dist2(p, c, a) > g2):
            reason[t] = 2
            continue
        rad = _radius(p, a, b, c)
        em = max(eps[a], eps[b], eps[c])
        big = rad + em
        if big > rho:
            reason[t] = 3
            continue
        sag = rho - math.sqrt(max(rho * rho - big * big, 0.0))
        if rad <= sag:
            reason[t] = 4
            continue
        reason[t] = 0
        e_max[t] = em
        h[t] = sag
    return reason, e_max, h


@numba.njit(cache=True)
def _ray_pass(o, u, r, eps, max_range, lo, hi):
    """Each ray's return point (NaN: none), whether it returns inside the box [lo, hi], and
    the largest r + ε of any return (for the pose margin)."""
    k = r.shape[0]
    p = np.full((k, 3), np.nan)
    use = np.zeros(k, dtype=np.bool_)
    far = 0.0
    for i in range(k):
        ri = r[i]
        # +inf (no return within range, REP 117/118) fails isfinite even when max_range is inf
        if not (math.isfinite(ri) and ri > 0 and ri <= max_range and math.isfinite(eps[i])
                and math.isfinite(u[i, 0]) and math.isfinite(u[i, 1])
                and math.isfinite(u[i, 2])):
            continue
        far = max(far, ri + eps[i])
        inside = True
        for q in range(3):
            p[i, q] = o[q] + ri * u[i, q]
            inside = inside and lo[q] <= p[i, q] <= hi[q]
        use[i] = inside
    return p, use, far


def _near(low: np.ndarray, high: np.ndarray, tol: np.ndarray, roi: tuple[float, ...] | None,
          reach: float, z_cut: float | None) -> np.ndarray:
    """Elements (bounding boxes ``low``–``high``, (k, 3)) meeting the ROI grown by ``reach``
    and reaching z_cut + w."""
    keep = np.ones(len(low), dtype=bool)
    if roi is not None:
        for q in range(3):
            keep &= (high[:, q] >= roi[q] - reach) & (low[:, q] <= roi[3 + q] + reach)
    if z_cut is not None:  # points below z_cut + w need not be near P ∩ {z ≥ z_cut}
        keep &= high[:, 2] >= z_cut + tol
    return keep


def volume_surface(bundle: RayBundle, a: SensorAssumptions,
                   roi: tuple[float, ...] | None = None, reach: float = 0.0, *,
                   z_cut: float | None = None) -> SurfaceElements:
    """Point elements for the frame's returns and triangles of grid-neighbouring returns.

    Without ``a.surface_continuity`` only the point elements. ``roi`` and
    ``reach`` keep only elements meeting the box grown by ``reach``;
    ``z_cut`` drops elements wholly below z_cut + w (their points need not
    be within w of P ∩ {z ≥ z_cut}, which the bounds describe). ``skipped`` counts the
    triangles of three returns near the box (within ``reach`` + G) that gave
    no element, by reason.

    >>> from scan2cage.ingest.neighbours import grid_triangles
    >>> x, y = np.meshgrid(np.linspace(-0.02, 0.02, 3), np.linspace(-0.02, 0.02, 3))
    >>> d = np.stack([x.ravel(), y.ravel(), np.ones(9)], 1)
    >>> d /= np.linalg.norm(d, axis=1, keepdims=True)
    >>> b = RayBundle(0, "c", np.zeros(3), d, 1.0 / d[:, 2], grid_triangles(3, 3), 5.0,
    ...               image_shape=(3, 3))  # a plane 1 m ahead, returns 2 cm apart
    >>> el = volume_surface(b, SensorAssumptions(range_noise=0.001, min_feature_radius=0.05))
    >>> len(el), el.tolerance.round(5).tolist()[-1]  # 9 points, 8 triangles: ε + h(1.41 + 0.1 cm)
    (17, 0.00335)
    """
    o = np.asarray(bundle.origin, dtype=float)
    u = np.ascontiguousarray(bundle.directions, dtype=float)
    r = np.ascontiguousarray(bundle.ranges, dtype=float)
    eps = ray_noise(a, bundle.range_noise, len(r), bundle.source)
    # a kept triangle meeting the grown box has every corner within G of it: look no farther
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    if roi is not None:
        lo = np.asarray(roi[:3], dtype=float) - reach - a.neighbour_gap
        hi = np.asarray(roi[3:], dtype=float) + reach + a.neighbour_gap
    if z_cut is not None:
        lo[2] = max(lo[2], z_cut - a.neighbour_gap)
    p, use, far = _ray_pass(o, u, r, eps, float(bundle.max_range), lo, hi)
    delta = a.pose_margin(far)
    idx = np.flatnonzero(use)
    point_tol = eps[idx] + delta + NUMERIC_MARGIN
    keep = _near(p[idx], p[idx], point_tol, roi, reach, z_cut)
    verts = [np.repeat(p[idx[keep]][:, None, :], 3, axis=1)]
    tols = [point_tol[keep]]
    skipped: Counter[str] = Counter()
    tri = np.asarray(bundle.triangles, dtype=np.int64).reshape(-1, 3)
    if len(tri) and (tri.min() < 0 or tri.max() >= len(r)):
        raise InvalidInput(f"{bundle.source}: triangles must index the {len(r)} rays, found "
                           f"indices {int(tri.min())}..{int(tri.max())}")
    if bundle.pixels is not None and np.shape(bundle.pixels) != (len(r), 2):
        raise InvalidInput(f"{bundle.source}: {len(r)} rays need ({len(r)}, 2) pixels, found "
                           f"shape {np.shape(bundle.pixels)}")
    if a.surface_continuity and len(tri):
        if bundle.pixels is None and bundle.image_shape is None:
            skipped[SKIP_NO_GRID] = int(use[tri].all(axis=1).sum())
        else:
            width = 0 if bundle.pixels is not None else int(bundle.image_shape[1])
            pix = (np.zeros((0, 2), dtype=np.int64) if width else
                   np.ascontiguousarray(bundle.pixels, dtype=np.int64).reshape(-1, 2))
            reason, e_max, h = _triangle_pass(tri, use, pix, width, p, eps, a.neighbour_gap,
                                              a.min_feature_radius)
            for code, why in enumerate(_REASONS):
                if code:
                    skipped[why] = int((reason == code).sum())
            kept = reason == 0
            tv, tt = p[tri[kept]], e_max[kept] + h[kept] + delta + NUMERIC_MARGIN
            low = np.minimum(np.minimum(tv[:, 0], tv[:, 1]), tv[:, 2])
            high = np.maximum(np.maximum(tv[:, 0], tv[:, 1]), tv[:, 2])
            near = _near(low, high, tt, roi, reach, z_cut)
            verts.append(tv[near])
            tols.append(tt[near])
    vertices, tolerance = np.concatenate(verts), np.concatenate(tols)
    return SurfaceElements(vertices, tolerance, Counter({k: v for k, v in skipped.items() if v}))
