"""The certain sets behind returns, checked against brute force over admissible balls."""

from __future__ import annotations

import math

import numpy as np
from bounds_oracle import camera_bundle, capsules_2d, capsules_3d, planar_scan
from scipy.spatial import cKDTree

from scan2cage.perception import volume
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.direction_maps import face_maps
from scan2cage.perception.planar import _free_lengths, scan_lenses
from scan2cage.perception.tangent_balls import depth_band, tilt_limits_3d


def free_points(origin, dirs, free, step):
    """Dense samples of every free segment [o, o + free·u] (all of them are free)."""
    pts = []
    for d, f in zip(dirs, free, strict=True):
        if np.isfinite(f) and f > 0:
            s = np.linspace(0, f, max(2, int(f / step) + 1))
            pts.append(origin + s[:, None] * d)
    return np.concatenate(pts)


def test_planar_lens_lies_in_every_admissible_disc():
    # a curved wall and a step, seen with noise; a disc is admissible if it touches the
    # range interval of the hit and holds no free point inside
    caps = capsules_2d([(-0.2, 0.6, 0.2, 0.62, 0.05), (0.05, 0.58, 0.05, 0.58, 0.08)])
    a = SensorAssumptions(range_noise=0.002, min_thickness=0.06, min_feature_radius=0.03)
    rng = np.random.default_rng(0)
    scan = planar_scan(np.zeros(2), caps, n_beams=2000, eps=a.range_noise, rng=rng)
    centres, radius = scan_lenses(scan, a, (-0.3, 0.3, 0.3, 0.9))
    hit_rays = np.flatnonzero(np.isfinite(scan.ranges))
    r_big = a.min_thickness / 2
    free = _free_lengths(scan, a)
    tree = cKDTree(free_points(scan.origin, scan.directions, free, 2e-4))
    checked = 0
    for k in rng.choice(len(centres), 25, replace=False):
        i = hit_rays[k]
        c = centres[k]
        # sample points of the lens (intersection of the four discs)
        box_lo, box_hi = (c - radius).max(axis=0), (c + radius).min(axis=0)
        pts = rng.uniform(box_lo, box_hi, (4000, 2))
        lens = pts[(np.linalg.norm(pts[:, None] - c[None], axis=2) < radius).all(axis=1)]
        if len(lens) == 0:
            continue
        u = scan.directions[i]
        v = np.array([-u[1], u[0]])
        for _ in range(300):
            lam = scan.ranges[i] + rng.uniform(-a.range_noise, a.range_noise)
            beta = rng.uniform(-math.pi / 2, math.pi / 2)
            centre = lam * u + r_big * (math.cos(beta) * u + math.sin(beta) * v)
            if tree.query_ball_point(centre, r_big * (1 - 1e-9), return_length=True) > 0:
                continue  # holds a free point: not admissible
            checked += 1
            assert (np.linalg.norm(lens - centre, axis=1) <= r_big).all()
    assert checked > 500


def test_tilt_limits_3d_exclude_only_impossible_balls():
    caps = capsules_3d([(-0.2, 0.0, 0.0, 0.2, 0.0, 0.0, 0.06)])
    eps, big_r = 0.001, 0.02
    rng = np.random.default_rng(1)
    b = camera_bundle((0.0, -0.5, 0.15), (0.0, 0.0, 0.0), caps, width=96, height=72,
                      fov_deg=40, eps=eps, rng=rng)
    r = b.ranges
    free = np.where(np.isfinite(r), r - eps, np.nan)
    face = face_maps(b.directions, np.isfinite(free), b.image_shape)[0]
    w, h = face.grid.width, face.grid.height
    _, rep = volume._segment_maps(w, h, face.col, face.row, face.rays, free)
    steps = np.array([1, 2, 4, 8])
    gamma = tilt_limits_3d(b.directions, r, free, face.rays, face.col, face.row, rep, eps,
                           big_r, steps, 12, 3)
    assert np.median(gamma[:, 0]) < math.radians(80)  # the limits do bite
    tree = cKDTree(free_points(b.origin, b.directions, free, 2e-4))
    pieces = np.linspace(-eps, eps, 4)
    tested = 0
    for k in rng.choice(len(face.rays), 40, replace=False):
        i = face.rays[k]
        u = b.directions[i]
        e1 = np.cross(u, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        for p in range(3):
            if gamma[k, p] >= math.pi / 2 - 1e-6:
                continue
            for _ in range(60):
                tilt = rng.uniform(gamma[k, p] + 1e-6, math.pi / 2)
                az = rng.uniform(0, 2 * math.pi)
                n = math.cos(tilt) * u + math.sin(tilt) * (math.cos(az) * e1 + math.sin(az) * e2)
                lam = r[i] + rng.uniform(pieces[p], pieces[p + 1])
                centre = b.origin + lam * u + big_r * n
                # a ball tilted beyond the limit must hold a free point
                assert tree.query_ball_point(centre, big_r, return_length=True) > 0
                tested += 1
    assert tested > 1000


def test_depth_band_inside_every_ball_of_the_cone():
    rng = np.random.default_rng(2)
    for _ in range(50):
        big_r = rng.uniform(0.005, 0.05)
        shrink = rng.uniform(0, 0.2) * big_r
        lam0 = rng.uniform(0.3, 3.0)
        eps = rng.uniform(0, 0.2) * big_r
        lams = lam0 + np.linspace(-eps, eps, 3)
        gam = rng.uniform(0, 1.2, 2)
        alpha = rng.uniform(0, 0.3) * big_r / lam0
        near, far = depth_band(lams, np.cos(gam), np.sin(gam), alpha, big_r, shrink)
        if not far > near:
            continue
        u = np.array([0.0, 0.0, 1.0])
        for _ in range(200):
            # a direction within alpha of u, a depth in the band, a ball of a piece's cone
            ang, az = rng.uniform(0, alpha), rng.uniform(0, 2 * math.pi)
            m = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az),
                          math.cos(ang)])
            x = rng.uniform(near, far) * m
            p = rng.integers(0, 2)
            lam = rng.uniform(lams[p], lams[p + 1])
            tilt, taz = rng.uniform(0, gam[p]), rng.uniform(0, 2 * math.pi)
            n = np.array([math.sin(tilt) * math.cos(taz), math.sin(tilt) * math.sin(taz),
                          math.cos(tilt)])
            centre = lam * u + big_r * n
            assert np.linalg.norm(x - centre) <= (big_r - shrink) * (1 + 1e-12)
