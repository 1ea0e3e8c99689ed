"""Exact ground truth for the bounds tests: scenes made of capsules (segment ⊕ ball).

A union of capsules of radius ≥ R is exactly a union of balls of radius R, so
it satisfies the thickness and feature-radius assumptions with no polygonal
approximation. Rays are intersected with it in closed form; polygons that are
certainly inside / outside the exact shape come from shapely buffers with
inscribed / circumscribed arcs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from scan2cage.ingest.records import PlanarScan, RayBundle

QUAD = 64


def capsules_2d(spec):
    """Normalise [(ax, ay, bx, by, r), ...] into arrays a (n,2), b (n,2), r (n,)."""
    s = np.asarray(spec, dtype=float).reshape(-1, 5)
    return s[:, 0:2], s[:, 2:4], s[:, 4]


def capsules_3d(spec):
    s = np.asarray(spec, dtype=float).reshape(-1, 7)
    return s[:, 0:3], s[:, 3:6], s[:, 6]


def cast(origin, dirs, caps):
    """Distance along each unit ray to the first capsule surface (inf if none). Any dimension."""
    a, b, r = caps
    o = np.asarray(origin, dtype=float)
    best = np.full(len(dirs), np.inf)
    for ak, bk, rk in zip(a, b, r, strict=True):
        for c in (ak, bk):  # end balls
            oc = o - c
            bq = dirs @ oc
            cq = oc @ oc - rk * rk
            disc = bq * bq - cq
            with np.errstate(invalid="ignore"):
                s = -bq - np.sqrt(disc)
            s = np.where((disc >= 0) & (s >= 0), s, np.inf)
            best = np.minimum(best, s)
        axis = bk - ak
        length = np.linalg.norm(axis)
        if length == 0:
            continue
        w = axis / length
        # infinite cylinder |(x - a) - ((x - a)·w) w| = r, x = o + s d
        oa = o - ak
        dp = dirs - np.outer(dirs @ w, w)
        op = oa - (oa @ w) * w
        qa = np.einsum("ij,ij->i", dp, dp)
        qb = dp @ op
        qc = op @ op - rk * rk
        disc = qb * qb - qa * qc
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (-qb - np.sqrt(disc)) / qa
        t = (oa @ w) + s * (dirs @ w)
        s = np.where((disc >= 0) & (qa > 0) & (s >= 0) & (t >= 0) & (t <= length), s, np.inf)
        best = np.minimum(best, s)
    return best


def inside(points, caps):
    """True where a point lies in the union of capsules (closed)."""
    a, b, r = caps
    pts = np.asarray(points, dtype=float)
    out = np.zeros(len(pts), dtype=bool)
    for ak, bk, rk in zip(a, b, r, strict=True):
        axis = bk - ak
        ll = axis @ axis
        t = np.clip(((pts - ak) @ axis) / ll, 0, 1) if ll > 0 else np.zeros(len(pts))
        d = np.linalg.norm(pts - (ak + t[:, None] * axis), axis=1)
        out |= d <= rk
    return out


def distance(points, caps):
    """Exact distance from points to the union of capsules (0 inside). Any dimension."""
    a, b, r = caps
    pts = np.asarray(points, dtype=float).reshape(-1, a.shape[1])
    best = np.full(len(pts), np.inf)
    for ak, bk, rk in zip(a, b, r, strict=True):
        axis = bk - ak
        ll = axis @ axis
        t = np.clip(((pts - ak) @ axis) / ll, 0, 1) if ll > 0 else np.zeros(len(pts))
        best = np.minimum(best, np.linalg.norm(pts - (ak + t[:, None] * axis), axis=1) - rk)
    return np.maximum(best, 0.0)


def with_noise(bundle, eps, pattern, rng=None):
    """An image-organised noiseless frame with range errors of exactly ±eps ("near", "far",
    "checkerboard", "random extremes") or uniform within ±eps ("uniform")."""
    n = len(bundle.ranges)
    if pattern == "near":
        noise = np.full(n, -eps)
    elif pattern == "far":
        noise = np.full(n, eps)
    elif pattern == "checkerboard":
        rows, cols = np.divmod(np.arange(n), bundle.image_shape[1])
        noise = np.where((rows + cols) % 2 == 0, eps, -eps)
    elif pattern == "random extremes":
        noise = rng.choice([-eps, eps], n)
    else:
        noise = rng.uniform(-eps, eps, n)
    return dataclasses.replace(bundle, ranges=bundle.ranges + noise)


def truth_polygons(caps):
    """(inner, outer) shapely polygons with inner ⊆ exact union of capsules ⊆ outer."""
    a, b, r = caps
    grow = 1 / math.cos(math.pi / (4 * QUAD))
    ins, outs = [], []
    for ak, bk, rk in zip(a, b, r, strict=True):
        g = Point(ak) if np.allclose(ak, bk) else LineString([ak, bk])
        ins.append(g.buffer(rk, quad_segs=QUAD))
        outs.append(g.buffer(rk * grow + 1e-12, quad_segs=QUAD))
    return shapely.union_all(ins), shapely.union_all(outs)


def noisy(true_range, eps, rng, max_range):
    """Ranges with noise clipped to ±eps (half of them at the extremes), +inf where nothing
    lies within max_range (REP 117)."""
    n = len(true_range)
    noise = np.clip(rng.normal(0, eps / 2, n), -eps, eps)
    extreme = rng.random(n) < 0.3
    noise[extreme] = eps * rng.choice([-1.0, 1.0], extreme.sum())
    r = true_range + noise
    r[~np.isfinite(true_range) | (true_range > max_range)] = np.inf
    return r


def planar_scan(origin, caps, *, n_beams=720, fov=2 * math.pi, heading=0.0, eps=0.0,
                rng=None, max_range=30.0, source="test#0"):
    """A PlanarScan of the capsule scene from ``origin`` with noise clipped to ``eps``."""
    rng = rng or np.random.default_rng(0)
    ang = heading - fov / 2 + fov * (np.arange(n_beams) + 0.5) / n_beams
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    true = cast(origin, dirs, caps)
    return PlanarScan(stamp_ns=0, source=source, origin=np.asarray(origin, dtype=float),
                      directions=dirs, ranges=noisy(true, eps, rng, max_range),
                      neighbours=np.ones(n_beams - 1, dtype=bool), max_range=max_range)


def camera_bundle(origin, target, caps, *, width=64, height=48, fov_deg=50.0, eps=0.0,
                  rng=None, max_range=10.0, up=(0.0, 0.0, 1.0), source="cam#0"):
    """A pinhole depth frame (RayBundle, image-organised) of a 3D capsule scene."""
    rng = rng or np.random.default_rng(0)
    o = np.asarray(origin, dtype=float)
    fwd = np.asarray(target, dtype=float) - o
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("camera looks along its up vector")
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    jj, ii = np.meshgrid(np.arange(width), np.arange(height))
    x = (jj + 0.5 - width / 2) / f
    y = (ii + 0.5 - height / 2) / f
    d = fwd + x[..., None] * right + y[..., None] * down
    d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)
    true = cast(o, d, caps)
    idx = np.arange(width * height).reshape(height, width)
    a, b, c, e = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                           np.stack([b, e, c], -1).reshape(-1, 3)])
    return RayBundle(stamp_ns=0, source=source, origin=o, directions=d,
                     ranges=noisy(true, eps, rng, max_range), triangles=tris,
                     max_range=max_range, image_shape=(height, width))


def spherical_bundle(origin, caps, *, n_az=360, n_el=32, el_deg=(-30.0, 30.0), eps=0.0,
                     rng=None, max_range=10.0, source="lidar#0"):
    """A 360° multi-beam lidar frame (RayBundle, image-organised rows × azimuths)."""
    rng = rng or np.random.default_rng(0)
    o = np.asarray(origin, dtype=float)
    az = 2 * math.pi * (np.arange(n_az) + 0.5) / n_az
    el = np.radians(np.linspace(el_deg[0], el_deg[1], n_el))
    ee, aa = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], -1)
    d = d.reshape(-1, 3)
    true = cast(o, d, caps)
    return RayBundle(stamp_ns=0, source=source, origin=o, directions=d,
                     ranges=noisy(true, eps, rng, max_range), triangles=np.zeros((0, 3), int),
                     max_range=max_range, image_shape=(n_el, n_az))


def check_volume(bounds, caps, rng, n=200000):
    """Dense sample checks: points of the object lie in P⁻'s complement-free P⁺, P⁻ in the object.

    Returns (P⁻ points tested, object points tested). Raises AssertionError on a violation.
    """
    g = bounds.outer.grid
    lo = g.origin
    hi = lo + g.cell * np.asarray(g.shape)
    roi_lo, roi_hi = np.asarray(bounds.roi[:3]), np.asarray(bounds.roi[3:])
    pts = rng.uniform(roi_lo, roi_hi, (n, 3))
    # concentrate half of the samples near the true surface
    a, b, r = caps
    k = rng.integers(0, len(r), n // 2)
    t = rng.random(n // 2)
    axis = a[k] + t[:, None] * (b[k] - a[k])
    dirs = rng.normal(size=(n // 2, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    near = axis + dirs * (r[k] + rng.normal(0, 0.003, n // 2))[:, None]
    near = near[np.all((near >= roi_lo) & (near <= roi_hi), axis=1)]
    pts = np.concatenate([pts, near])
    idx = np.floor((pts - lo) / g.cell).astype(int)
    ok = np.all((idx >= 0) & (idx < np.asarray(g.shape)) & (pts < hi), axis=1)
    pts, idx = pts[ok], idx[ok]
    truth = inside(pts, caps)
    in_outer = bounds.outer.mask[idx[:, 0], idx[:, 1], idx[:, 2]]
    in_inner = bounds.inner.mask[idx[:, 0], idx[:, 1], idx[:, 2]]
    missed, wrong = int((truth & ~in_outer).sum()), int((in_inner & ~truth).sum())
    assert missed == 0, f"{missed} object points outside P⁺"
    assert wrong == 0, f"{wrong} P⁻ points outside the object"
    # every corner of every P⁻ voxel is in the object
    vox = np.argwhere(bounds.inner.mask)
    if len(vox):
        corners = (lo + g.cell * (vox[:, None, :] + np.array(
            [[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])[None])).reshape(-1, 3)
        assert inside(corners, caps).all(), "a P⁻ voxel corner lies outside the object"
    return int(in_inner.sum()), int(truth.sum())
