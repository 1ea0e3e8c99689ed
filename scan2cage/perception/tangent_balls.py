"""Certainly-occupied sets behind a return, from the balls of diameter t the object is made of.

Assumption (``min_thickness`` t, R = t/2): the object is a union of closed
balls of radius R. A return at range r along u from o puts the first surface
point h = o + λu at λ ∈ [r − ε, r + ε]; some ball B(h + R·n, R) ⊂ P holds h
with u·n ≥ 0 (the ray reaches h from outside). That ball contains no free point
in its interior, so each free point p near h forbids the normals n with
(p − h)·n > |p − h|²/(2R): tilting the ball towards a neighbouring free ray is
bounded (:func:`tilt_limits_2d`, :func:`tilt_limits_3d`). Every point inside
*all* balls left possible — over both ends of the range interval and both
extreme tilts — is certainly in P. The intersection over a tilt interval
equals the intersection of its two extreme balls, and over the range interval
that of its two end balls (|x − c|² is convex along the centre path), so the
certain set is:

* 2D: the intersection of four discs (:func:`lens_centres`);
* 3D: for a cone of normals of half-angle γ about u, along each direction m
  at angle ≤ α from u, the depth interval of :func:`depth_band`.

Shallow ends of the range interval admit less tilt than deep ones, so the
interval is cut into pieces with one tilt limit each; the certain set is the
intersection over the pieces (each piece's balls contain it).

Unlike a "segment of length t behind the hit", this needs no estimate of the
surface normal from neighbouring returns, so it stays sound at grazing
incidence, on curved walls and at concave corners between rays.
A pose error δ shrinks every ball to radius R − δ (erosion of an
intersection of balls is the intersection of the shrunk balls).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["depth_band", "lens_centres", "tilt_limits_2d", "tilt_limits_3d"]

_HALF_PI = math.pi / 2


def lens_centres(origin: np.ndarray, directions: np.ndarray, ranges: np.ndarray,
                 tilt_lo: np.ndarray, tilt_hi: np.ndarray, *, noise: float | np.ndarray,
                 radius: float
                 ) -> np.ndarray:
    """Centres (n, 4, 2) of the four discs whose intersection is each ray's 2D certain set.

    Tilts are signed angles of the disc normal from u towards u rotated by
    +90°, in [``tilt_lo``, ``tilt_hi``]; centres lie ``radius`` from the hit
    ends o + (r ∓ ε)u; ``noise`` is ε for every ray or (n,) one per ray. (Discs of
    radius ``radius`` − pose margin.)

    >>> c = lens_centres(np.zeros(2), np.array([[1.0, 0.0]]), np.array([2.0]),
    ...                  np.array([0.0]), np.array([0.0]), noise=0.1, radius=0.5)
    >>> c[0, :, 0].tolist()
    [2.4, 2.4, 2.6, 2.6]
    """
    u = directions
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    centres = []
    noise = np.asarray(noise, dtype=float)
    for lam in (ranges - noise, ranges + noise):
        for beta in (tilt_lo, tilt_hi):
            n = np.cos(beta)[:, None] * u + np.sin(beta)[:, None] * v
            centres.append(origin + lam[:, None] * u + radius * n)
    return np.stack(centres, axis=1)


@numba.njit(cache=True)
def depth_band(lams, cos_g, sin_g, alpha, radius, shrink):
    """Depth interval (near, far) certainly inside P along every direction within α of a ray (3D).

    The hit depth interval is cut into pieces [lams[p], lams[p + 1]]; on piece
    p the admissible ball normals are within γ_p of the ray (given as
    ``cos_g``, ``sin_g``). A point at distance s along a direction at angle α
    from the ray lies in every such ball (radius R − shrink, centre R from the
    hit at depth λ) iff s² − 2s(λ cos α + R cos(α+γ)) + λ² + 2Rλ cos γ + κ ≤ 0,
    κ = R² − (R − shrink)², for both ends λ of every piece; the interval
    shrinks as α grows, so it holds for all smaller angles too. Empty: (inf, -inf).

    >>> near, far = depth_band(np.array([1.0, 1.0]), np.array([1.0]), np.array([0.0]),
    ...                        0.0, 0.01, 0.0)
    >>> round(near, 6), round(far, 6)
    (1.0, 1.02)
    """
    r_eff = radius - shrink
    kappa = radius * radius - r_eff * r_eff
    ca, sa = math.cos(alpha), math.sin(alpha)
    lo, hi = -np.inf, np.inf
    for p in range(cos_g.shape[0]):
        cag = ca * cos_g[p] - sa * sin_g[p]  # cos(α + γ)
        if cag <= 0.0 or alpha >= _HALF_PI:
            return np.inf, -np.inf
        for e in range(2):
            lam = lams[p + e]
            b = lam * ca + radius * cag
            disc = b * b - (lam * lam + 2 * radius * lam * cos_g[p] + kappa)
            if disc < 0:
                return np.inf, -np.inf
            root = math.sqrt(disc)
            lo = max(lo, b - root)
            hi = min(hi, b + root)
    if hi < lo:
        return np.inf, -np.inf
    return lo, hi


@numba.njit(cache=True)
def _cos_theta_star(z, lateral, c):
    """cos θ*, θ* the tilt above which a free point rules out every ball through the hit.

    The point is at depth offset z = (p − h)·u from the hit h, with lateral
    offset at least ``lateral`` = B towards the tilt and c = C = |p − h|²/(2R).
    A ball with normal n tilted by θ holds p iff (p − h)·n > C, and
    (p − h)·n ≥ z cos θ + B sin θ = M cos(θ − θ₀) (M = |(z, B)|). On [0, π/2]
    that is monotone or concave, so it exceeds C on all of (θ*, π/2] iff it
    does at π/2 (B > C) and θ* = θ₀ − acos(C/M); then
    cos θ* = (zC + B·√(M² − C²)) / M², and θ* = 0 when θ₀ < acos(C/M), i.e.
    z > C. Returns 0 (θ* = π/2) when nothing is ruled out.
    """
    if lateral <= c:
        return 0.0
    if z > c:
        return 1.0
    m2 = z * z + lateral * lateral
    return min((z * c + lateral * math.sqrt(max(m2 - c * c, 0.0))) / m2, 1.0)


def _per_ray(noise, m: int) -> np.ndarray:
    """The range-noise bound of each of ``m`` rays: a scalar for all, or one per ray."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(noise, dtype=np.float64), (m,)))


def tilt_limits_3d(directions, ranges, free_len, rays, col, row, rep, noise, radius,
                   steps, n_sectors, n_pieces):
    """Half-angle γ of the cone of ball normals left possible at each ray's hit (3D).

    ``noise`` is ε for every ray, or (len(rays),) one ε per ray of ``rays``.
    The hit depth interval [r − ε, r + ε] is cut into ``n_pieces`` equal
    pieces with one γ each (shallow hits admit less tilt), returned as
    (len(rays), n_pieces). Free points are the end and the foot (nearest
    point to the hit) of the free segment of the ray kept in each cell
    (``rep``, -1: none) at ``steps`` cells in the 8 compass directions from the
    ray's cell (``col``, ``row``), stopping in a direction once the foot is
    beyond any ball. Azimuths about the ray are split into ``n_sectors``; in
    a sector a point with lateral offset w rules out tilts above θ* of
    :func:`_cos_theta_star` with lateral = min of w·e over the sector's two edge
    directions (a lower bound of w·e for every azimuth e in it), for both
    ends of the piece. γ = max over sectors of min over points; π/2: no limit.
    """
    return _tilt_limits_3d(directions, ranges, free_len, rays, col, row, rep,
                           _per_ray(noise, len(rays)), radius, steps, n_sectors, n_pieces)


@numba.njit(cache=True, parallel=True)
def _tilt_limits_3d(directions, ranges, free_len, rays, col, row, rep, noise_of, radius,
                    steps, n_sectors, n_pieces):
    m = rays.shape[0]
    h, w = rep.shape
    gamma = np.full((m, n_pieces), _HALF_PI)
    ex = np.empty(n_sectors + 1)
    ey = np.empty(n_sectors + 1)
    for s in range(n_sectors + 1):
        ex[s] = math.cos(2 * math.pi * s / n_sectors)
        ey[s] = math.sin(2 * math.pi * s / n_sectors)
    for k in numba.prange(m):
        noise = noise_of[k]
        reach2 = 4.0 * (radius + noise) ** 2
        best = np.zeros((n_sectors, n_pieces))  # max over points of cos θ*
        zs = np.empty(n_pieces + 1)
        cs = np.empty(n_pieces + 1)
        ce = np.empty(n_pieces + 1)
        i = rays[k]
        u0, u1, u2 = directions[i, 0], directions[i, 1], directions[i, 2]
        if abs(u0) < 0.9:
            a0, a1, a2 = 1.0, 0.0, 0.0
        else:
            a0, a1, a2 = 0.0, 1.0, 0.0
        dot = a0 * u0 + a1 * u1 + a2 * u2
        e0, e1, e2 = a0 - dot * u0, a1 - dot * u1, a2 - dot * u2
        en = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        e0, e1, e2 = e0 / en, e1 / en, e2 / en
        f0, f1, f2 = u1 * e2 - u2 * e1, u2 * e0 - u0 * e2, u0 * e1 - u1 * e0
        r = ranges[i]
        any_point = False
        for dj in range(-1, 2):
            for di in range(-1, 2):
                if di == 0 and dj == 0:
                    continue
                for st in steps:
                    cc = col[k] + di * st
                    rr = row[k] + dj * st
                    if cc < 0 or rr < 0 or cc >= w or rr >= h:
                        break
                    j = rep[rr, cc]
                    if j < 0:
                        continue
                    fl = free_len[j]
                    v0, v1, v2 = directions[j, 0], directions[j, 1], directions[j, 2]
                    foot = min(max(r * (u0 * v0 + u1 * v1 + u2 * v2), 0.0), fl)
                    g0, g1, g2 = foot * v0 - r * u0, foot * v1 - r * u1, foot * v2 - r * u2
                    if g0 * g0 + g1 * g1 + g2 * g2 > reach2:
                        break  # fewer free points only loosen the limit
                    any_point = True
                    for which in range(2):
                        if which == 1 and foot == fl:
                            break  # the foot is the end: same point
                        t = fl if which == 0 else foot
                        d0, d1, d2 = t * v0, t * v1, t * v2
                        zc = d0 * u0 + d1 * u1 + d2 * u2
                        l0, l1, l2 = d0 - zc * u0, d1 - zc * u1, d2 - zc * u2
                        px = l0 * e0 + l1 * e1 + l2 * e2
                        py = l0 * f0 + l1 * f1 + l2 * f2
                        lat2 = px * px + py * py
                        cmin = 1e300
                        for e in range(n_pieces + 1):
                            za = zc - (r - noise + 2.0 * noise * e / n_pieces)
                            zs[e] = za
                            cs[e] = (za * za + lat2) / (2.0 * radius)
                            cmin = min(cmin, cs[e])
                        for s in range(n_sectors):
                            b = min(px * ex[s] + py * ey[s], px * ex[s + 1] + py * ey[s + 1])
                            if b <= cmin:
                                continue
                            for e in range(n_pieces + 1):
                                ce[e] = _cos_theta_star(zs[e], b, cs[e])
                            for piece in range(n_pieces):
                                c = min(ce[piece], ce[piece + 1])
                                if c > best[s, piece]:
                                    best[s, piece] = c
        if not any_point:
            continue
        for piece in range(n_pieces):
            worst = 1.0
            for s in range(n_sectors):
                worst = min(worst, best[s, piece])
            gamma[k, piece] = min(math.acos(worst) + 1e-9, _HALF_PI)
    return gamma


def tilt_limits_2d(directions, ranges, free_len, rays, noise, radius, window):
    """Tilt limits (towards +90° and towards −90° of u) of the disc normals at each ray's hit (2D).

    Free points are the end and the foot of the free segment of each beam up
    to ``window`` positions away (``free_len`` NaN: none), stopping on each
    side at the first beam whose foot is beyond any ball (using fewer free
    points only loosens the limits). A limit is the smallest θ* of
    :func:`_cos_theta_star` over the points on that side, for both range ends.
    Returns (limit_pos, limit_neg) for ``rays``, π/2 where nothing bounds the tilt.
    ``noise`` is ε for every ray, or (len(rays),) one ε per ray of ``rays``.
    """
    return _tilt_limits_2d(directions, ranges, free_len, rays, _per_ray(noise, len(rays)),
                           radius, window)


@numba.njit(cache=True)
def _tilt_limits_2d(directions, ranges, free_len, rays, noise_of, radius, window):
    n = directions.shape[0]
    m = rays.shape[0]
    lim_pos = np.full(m, _HALF_PI)
    lim_neg = np.full(m, _HALF_PI)
    for k in range(m):
        i = rays[k]
        noise = noise_of[k]
        u0, u1 = directions[i, 0], directions[i, 1]
        r = ranges[i]
        best_pos, best_neg = 0.0, 0.0  # largest cos θ* per side (0: no limit)
        for side in (-1, 1):
            for step in range(1, window + 1):
                j = i + side * step
                if j < 0 or j >= n:
                    break
                fl = free_len[j]
                if not fl > 0.0:
                    continue
                v0, v1 = directions[j, 0], directions[j, 1]
                foot = min(max(r * (u0 * v0 + u1 * v1), 0.0), fl)
                fx, fy = foot * v0 - r * u0, foot * v1 - r * u1
                if fx * fx + fy * fy > 4.0 * (radius + noise) ** 2:
                    break  # the nearest free point of this beam cannot lie in any ball
                for which in range(2):
                    if which == 1 and foot == fl:
                        break
                    t = fl if which == 0 else foot
                    d0, d1 = t * v0, t * v1
                    along = d0 * u0 + d1 * u1
                    lat = u0 * d1 - u1 * d0
                    alat = abs(lat)
                    if alat < 1e-15:
                        continue
                    z1 = along - (r - noise)
                    z2 = along - (r + noise)
                    c1 = _cos_theta_star(z1, alat, (z1 * z1 + alat * alat) / (2.0 * radius))
                    c2 = _cos_theta_star(z2, alat, (z2 * z2 + alat * alat) / (2.0 * radius))
                    c = min(c1, c2)
                    if lat > 0:
                        best_pos = max(best_pos, c)
                    else:
                        best_neg = max(best_neg, c)
        lim_pos[k] = min(math.acos(best_pos) + 1e-9, _HALF_PI)
        lim_neg[k] = min(math.acos(best_neg) + 1e-9, _HALF_PI)
    return lim_pos, lim_neg
