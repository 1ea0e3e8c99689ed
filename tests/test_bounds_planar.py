"""2D bounds against exact ground truth: P⁻ ⊆ P_true ⊆ P⁺ on capsule scenes (bounds_oracle)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from bounds_oracle import capsules_2d, planar_scan, truth_polygons
from shapely.geometry import LineString, Point, Polygon, box

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.ingest.records import PlanarScan
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.pipeline import bound_shapes
from scan2cage.perception.planar import fan_wedges, planar_bounds

REL = 1e-9  # violations must stay below this fraction of the object's area


def gear_caps(teeth=8, core=0.1, tip=0.16, r=0.02):
    ang = np.linspace(0, 2 * math.pi, teeth, endpoint=False)
    return capsules_2d([(0, 0, 0, 0, core)] + [
        (core * math.cos(t), core * math.sin(t), tip * math.cos(t), tip * math.sin(t), r)
        for t in ang])


def u_caps(r=0.02):
    return capsules_2d([(-0.1, 0, 0.1, 0, r), (-0.1, 0, -0.1, 0.15, r), (0.1, 0, 0.1, 0.15, r)])


def dumbbell_caps():
    return capsules_2d([(-0.1, 0, 0.1, 0, 0.02), (-0.1, 0, -0.1, 0, 0.05), (0.1, 0, 0.1, 0, 0.05)])


SCENES = {"gear": gear_caps, "u": u_caps, "dumbbell": dumbbell_caps}
ROI = (-0.3, -0.3, 0.3, 0.3)


def check_sound(bounds, caps):
    inner, outer = bound_shapes(bounds)
    t_in, t_out = truth_polygons(caps)
    area = t_in.area
    clip = box(*bounds.roi)
    assert inner.difference(t_out).area < REL * area, "P⁻ leaves the object"
    assert t_in.intersection(clip).difference(outer).area < REL * area, "object leaves P⁺"
    return inner, outer, t_in


def ring(n, radius=1.0, phase=0.3):
    return [np.array([radius * math.cos(phase + 2 * math.pi * k / n),
                      radius * math.sin(phase + 2 * math.pi * k / n)]) for k in range(n)]


@pytest.mark.parametrize("name", sorted(SCENES))
def test_sound_on_many_seeds_and_viewpoints(name):
    caps = SCENES[name]()
    a = SensorAssumptions(range_noise=0.002, min_thickness=0.04, min_feature_radius=0.02,
                          voxel_size=0.003)
    for seed in range(6):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(1, 7))
        origins = [rng.uniform(0.5, 1.5) * np.array([math.cos(t), math.sin(t)])
                   for t in rng.uniform(0, 2 * math.pi, n)]
        scans = [planar_scan(o, caps, n_beams=int(rng.integers(180, 900)), eps=a.range_noise,
                             rng=rng) for o in origins]
        inner, _, _ = check_sound(planar_bounds(scans, ROI, a), caps)
        assert inner.area > 0


def test_tightness_improves_with_views():
    caps = gear_caps()
    a = SensorAssumptions(range_noise=0.002, min_thickness=0.04, min_feature_radius=0.02,
                          voxel_size=0.003)
    gaps = []
    for n in (1, 2, 4, 8):
        rng = np.random.default_rng(0)
        scans = [planar_scan(o, caps, eps=a.range_noise, rng=rng) for o in ring(n)]
        inner, outer, truth = check_sound(planar_bounds(scans, ROI, a), caps)
        gaps.append(outer.difference(inner).area / truth.area)
    assert all(g1 < g0 for g0, g1 in itertools.pairwise(gaps)), gaps


def test_grazing_rays_on_a_flat_wall():
    # a long wall seen almost edge-on: rays meet it at up to ~89°
    caps = capsules_2d([(-0.25, 0.0, 0.25, 0.0, 0.03)])
    a = SensorAssumptions(range_noise=0.001, min_thickness=0.06, min_feature_radius=0.03,
                          voxel_size=0.002)
    scans = [planar_scan(o, caps, n_beams=2000, eps=a.range_noise,
                         rng=np.random.default_rng(k))
             for k, o in enumerate([np.array([-1.5, 0.05]), np.array([1.2, 0.04]),
                                    np.array([0.0, 0.6])])]
    check_sound(planar_bounds(scans, ROI, a), caps)


def test_discs_of_radius_rho_between_rays():
    # small discs of radius exactly ρ in front of a wall, placed between beams
    rho = 0.01
    rng = np.random.default_rng(3)
    for trial in range(4):
        beam = 2 * math.pi / 360
        ang = (np.arange(6) + 0.5 + rng.uniform(-0.4, 0.4, 6)) * beam * 3
        discs = [(0.8 * math.cos(t), 0.8 * math.sin(t), 0.8 * math.cos(t), 0.8 * math.sin(t),
                  rho) for t in ang]
        wall = [(0.9, -0.5, 0.9, 0.5, 0.02)]
        caps = capsules_2d(discs + wall)
        a = SensorAssumptions(range_noise=0.0005, min_thickness=0.02, min_feature_radius=rho,
                              voxel_size=0.002)
        scan = planar_scan(np.zeros(2), caps, n_beams=360, eps=a.range_noise,
                           rng=np.random.default_rng(trial))
        check_sound(planar_bounds([scan], (0.6, -0.3, 1.0, 0.3), a), caps)


def test_thin_wall_exactly_t():
    t = 0.02
    caps = capsules_2d([(-0.15, 0.0, 0.15, 0.02, t / 2), (-0.15, 0.0, -0.1, 0.15, t / 2)])
    a = SensorAssumptions(range_noise=0.0005, min_thickness=t, min_feature_radius=t / 2,
                          voxel_size=0.001)
    scans = [planar_scan(o, caps, n_beams=1440, eps=a.range_noise, rng=np.random.default_rng(k))
             for k, o in enumerate(ring(5, 0.6))]
    inner, _, _ = check_sound(planar_bounds(scans, ROI, a), caps)
    assert inner.area > 0


def test_object_larger_than_field_of_view():
    caps = capsules_2d([(-0.5, 0.3, 0.5, 0.3, 0.05)])
    a = SensorAssumptions(range_noise=0.001, min_thickness=0.05, min_feature_radius=0.02,
                          voxel_size=0.004)
    scan = planar_scan(np.zeros(2), caps, n_beams=300, fov=math.radians(40), heading=math.pi / 2,
                       eps=a.range_noise)
    _, outer, _ = check_sound(planar_bounds([scan], (-0.6, 0.0, 0.6, 0.5), a), caps)
    # the unseen ends of the bar stay possible
    assert outer.contains(Point(-0.45, 0.3)) and outer.contains(Point(0.45, 0.3))


def test_ray_hitting_a_concave_corner_and_pose_error():
    caps = u_caps()
    a = SensorAssumptions(range_noise=0.001, min_thickness=0.04, min_feature_radius=0.02,
                          pose_error_translation=0.005, pose_error_rotation=0.002,
                          voxel_size=0.003)
    rng = np.random.default_rng(5)
    scans = []
    for o in [np.array([0.0, 0.8]), np.array([0.05, 0.9]), np.array([-0.6, 0.7])]:
        # the scan is taken from the true pose; the log says a perturbed one
        true_scan = planar_scan(o, caps, n_beams=1000, eps=a.range_noise, rng=rng)
        th = rng.uniform(-1, 1) * a.pose_error_rotation
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        shift = rng.normal(size=2)
        shift *= a.pose_error_translation / np.linalg.norm(shift)
        scans.append(PlanarScan(0, "t#0", o + shift, true_scan.directions @ rot.T,
                                true_scan.ranges, true_scan.neighbours, true_scan.max_range))
    check_sound(planar_bounds(scans, ROI, a), caps)


def test_pose_error_breaks_bounds_unless_declared():
    # the same perturbed scans with zero declared pose error do leave P⁺
    caps = capsules_2d([(0.0, 0.0, 0.0, 0.0, 0.08)])
    good = SensorAssumptions(range_noise=0.0005, min_thickness=0.04, min_feature_radius=0.02,
                             pose_error_translation=0.01, voxel_size=0.002)
    bad = SensorAssumptions(range_noise=0.0005, min_thickness=0.04, min_feature_radius=0.02,
                            voxel_size=0.002)
    o = np.array([0.0, 0.6])
    scan = planar_scan(o, caps, n_beams=1000, eps=0.0)
    moved = PlanarScan(0, "t#0", o - np.array([0.0, 0.01]), scan.directions, scan.ranges,
                       scan.neighbours, scan.max_range)
    check_sound(planar_bounds([moved], ROI, good), caps)
    _, outer = bound_shapes(planar_bounds([moved], ROI, bad))
    t_in, _ = truth_polygons(caps)
    assert t_in.difference(outer).area > 1e-6


def test_no_return_policy():
    caps = capsules_2d([(0.0, 0.5, 0.0, 0.5, 0.05)])
    roi = (-0.3, -0.3, 0.3, 0.3)
    scan = planar_scan(np.zeros(2), caps, n_beams=720, max_range=2.0)
    # free space behind the sensor (no returns) is carved only when declared
    off = planar_bounds([scan], roi, SensorAssumptions(voxel_size=0.004))
    on = planar_bounds([scan], roi, SensorAssumptions(voxel_size=0.004, no_return_is_free=True))
    assert on.outer.measure < off.outer.measure - 0.05
    check_sound(on, caps)


def test_invalid_readings_never_carve_even_when_no_return_is_free():
    """REP 117: NaN is an invalid reading (a dropout on a dark surface), only +inf says
    nothing lies within range_max. With every beam that sees the object a dropout and
    ``no_return_is_free`` on, P⁺ still holds the object (the old reading carved NaN beams
    to range_max, straight through it: all of the object was outside P⁺)."""
    caps = capsules_2d([(0.0, 0.5, 0.0, 0.5, 0.05)])
    roi = (-0.3, -0.3, 0.3, 0.7)
    scan = planar_scan(np.zeros(2), caps, n_beams=720, max_range=2.0)
    hits = np.isfinite(scan.ranges)
    assert hits.sum() > 20 and np.isinf(scan.ranges[~hits]).all()
    dropped = PlanarScan(0, "t#0", scan.origin, scan.directions,
                         np.where(hits, np.nan, scan.ranges), scan.neighbours, scan.max_range)
    a = SensorAssumptions(voxel_size=0.004, no_return_is_free=True)
    bounds = planar_bounds([dropped], roi, a)
    check_sound(bounds, caps)
    t_in, _ = truth_polygons(caps)
    _, outer = bound_shapes(bounds)
    assert outer.contains(t_in.buffer(-1e-4))


def test_the_bounds_record_the_height_of_the_scans_plane():
    """stats["scan_plane_z_m"]: the least and greatest scan origin z, which places planar
    answers in the fixed frame (scan_plane_height); none without a scan."""
    import dataclasses

    from scan2cage.perception.planar import scan_plane_height

    caps = capsules_2d([(0.0, 0.5, 0.0, 0.5, 0.05)])
    roi = (-0.3, -0.3, 0.3, 0.3)
    a = SensorAssumptions(voxel_size=0.01)
    scans = [dataclasses.replace(planar_scan(np.zeros(2), caps, n_beams=90), height=h)
             for h in (0.31, 0.29, 0.3)]
    stats = planar_bounds(scans, roi, a).stats
    assert stats["scan_plane_z_m"] == {"min": 0.29, "max": 0.31}
    assert scan_plane_height(stats)[0] == pytest.approx(0.3)
    assert "0.29 to 0.31 m" in scan_plane_height(stats)[1]
    assert planar_bounds([], roi, a).stats["scan_plane_z_m"] is None


def test_clockwise_scan_matches_anticlockwise():
    caps = dumbbell_caps()
    a = SensorAssumptions(range_noise=0.001, voxel_size=0.003)
    scan = planar_scan(np.array([0.0, -0.8]), caps, n_beams=720, eps=0.001)
    flipped = PlanarScan(0, "t#1", scan.origin, scan.directions[::-1].copy(),
                         scan.ranges[::-1].copy(), scan.neighbours[::-1].copy(), scan.max_range)
    b1, b2 = planar_bounds([scan], ROI, a), planar_bounds([flipped], ROI, a)
    assert np.array_equal(b1.outer.mask, b2.outer.mask)
    assert np.array_equal(b1.inner.mask, b2.inner.mask)


def test_fan_wedge_shrink_is_perpendicular_to_the_chord():
    # two beams on a wall at 80° incidence: the free depth of the wedge is the
    # chord's distance minus the sagitta, measured perpendicular to the chord
    a = SensorAssumptions(range_noise=0.0, min_feature_radius=0.05, neighbour_gap=1.0)
    ang = np.array([0.0, 0.01])
    u = np.stack([np.cos(ang), np.sin(ang)], 1)
    # wall through (1, 0) making 80° with beam 0
    n = np.array([math.cos(math.radians(80)), math.sin(math.radians(80))])
    r = (n @ np.array([1.0, 0.0])) / (u @ n)
    scan = PlanarScan(0, "t#0", np.zeros(2), u, r, np.array([True]), 10.0)
    _, depth = fan_wedges(scan, a)
    q0, q1 = r[0] * u[0], r[1] * u[1]
    chord = np.linalg.norm(q1 - q0)
    sag = 0.05 - math.sqrt(0.05 ** 2 - chord ** 2 / 4)
    h = abs(q0[0] * q1[1] - q0[1] * q1[0]) / chord
    ratio = (h - sag) / h
    # the full triangle's depth, or that of the triangle cut back to the shorter beam
    # (both sides min(r) long) when that one reaches further
    ell = min(r)
    sag_cut = 0.05 - math.sqrt(0.05 ** 2 - (ell * math.sin(0.005)) ** 2)
    cut = ell * math.cos(0.005) - sag_cut
    assert cut > ratio * min(r)
    assert depth[0] == pytest.approx(cut, rel=1e-6)
    # the naive radial shrink (ranges minus the sagitta) keeps points much closer than the
    # sagitta to the chord, where a disc of radius ρ may bulge
    naive_far = [(r[k] - sag) * u[k] for k in range(2)]
    line = LineString([q0 - 10 * (q1 - q0), q1 + 10 * (q1 - q0)])
    assert max(line.distance(Point(p)) for p in naive_far) < 0.5 * sag
    ours_far = [ratio * r[k] * u[k] for k in range(2)]
    assert min(line.distance(Point(p)) for p in ours_far) == pytest.approx(sag, rel=1e-6)


def test_chord_based_occupied_piece_fails_at_concave_corner():
    """The older 'prism behind the chord' is unsound here; the tangent-disc lens is not.

    docs/design.md, 'Certainly occupied: tangent balls', cites this counter-example.

    Beam i grazes a wall along the rays and ends near a concave corner; beam
    i+1 hits the face across. Behind the chord of the two hits, inside the
    wedge, lies free space.
    """
    r_cap = 0.02
    caps = capsules_2d([(-0.03, 1.0, -0.03, 1.6, r_cap), (-0.03, 1.6, 0.3, 1.6, r_cap)])
    _, t_out = truth_polygons(caps)
    hit_i = np.array([-0.01, 1.5])
    hit_j = np.array([0.0, 1.58])
    ui, uj = hit_i / np.linalg.norm(hit_i), hit_j / np.linalg.norm(hit_j)
    eps, t = 0.0005, 2 * r_cap
    # the prism behind the chord: chord normal tilt β (noise + curvature), depth t·cos β − (2ε + s)
    chord = hit_j - hit_i
    length = np.linalg.norm(chord)
    normal = np.array([chord[1], -chord[0]]) / length
    normal *= np.sign(normal @ (ui + uj))
    beta = math.acos(min(abs(normal @ ui), abs(normal @ uj))) + math.atan(2 * eps / length)
    depth = t * math.cos(beta) - 2 * eps
    assert depth > 0
    near_i, near_j = hit_i + eps * ui, hit_j + eps * uj
    piece = Polygon([near_i, near_j, near_j + depth * normal, near_i + depth * normal])
    piece = piece.intersection(Polygon([(0, 0), 3 * ui, 3 * uj]))
    assert piece.difference(t_out).area > 1e-7  # part of the piece is free space
    # the lens construction on a dense scan of the same scene stays inside
    a = SensorAssumptions(range_noise=eps, min_thickness=t, min_feature_radius=r_cap,
                          voxel_size=0.001)
    scan = planar_scan(np.zeros(2), caps, n_beams=8000, eps=eps)
    check_sound(planar_bounds([scan], (-0.1, 0.9, 0.35, 1.7), a), caps)


def _square_view(square, origin, n=4000):
    ang = -math.pi + 2 * math.pi * (np.arange(n) + 0.5) / n
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    lines = shapely.linestrings([[origin, origin + 5 * d] for d in dirs])
    hits = shapely.intersection(lines, square.boundary)
    r = np.array([shapely.distance(Point(origin), h) if not h.is_empty else np.nan
                  for h in hits])
    return PlanarScan(0, "t#0", origin, dirs, r, np.ones(n - 1, bool), 10.0)


def test_sharp_square_default_model_stays_sound_or_rejects():
    """A sharp convex corner has no feature radius (outside the model).

    With the default assumptions the square stays sound (P⁻ empty at that
    noise, P⁺ ⊇ square); with a tight model (ε = 0, ρ = t/2 = 1 cm) the
    corners' certain discs stick out into space other beams saw through, and
    the contradiction is reported instead of returning a bound.
    """
    square = box(-0.1, -0.1, 0.1, 0.1)
    views = [_square_view(square, np.array([math.cos(t), math.sin(t)]))
             for t in math.pi / 4 + np.arange(4) * math.pi / 2]
    inner, outer = bound_shapes(planar_bounds(views, ROI, SensorAssumptions()))
    assert inner.difference(square).area == 0
    assert square.difference(outer).area < REL * square.area
    tight = SensorAssumptions(range_noise=0.0, min_thickness=0.02, min_feature_radius=0.01,
                              voxel_size=0.001)
    with pytest.raises(InvalidGeometry, match="contradict"):
        planar_bounds(views[:1], ROI, tight)


def test_contradicting_data_is_reported():
    # a scan straight through a region claimed occupied by another
    caps = capsules_2d([(0.0, 0.0, 0.0, 0.0, 0.05)])
    a = SensorAssumptions(range_noise=0.001, min_thickness=0.04, voxel_size=0.004)
    scan = planar_scan(np.array([0.0, -0.5]), caps, n_beams=720)
    empty = planar_scan(np.array([0.5, 0.0]), capsules_2d([(9, 9, 9, 9, 0.1)]), n_beams=720,
                        max_range=3.0)
    bogus = PlanarScan(0, "t#9", empty.origin, empty.directions,
                       np.where(np.isfinite(empty.ranges), empty.ranges, 2.0),
                       empty.neighbours, 3.0)
    with pytest.raises(InvalidGeometry, match="contradict"):
        planar_bounds([scan, bogus], ROI, a)


def test_bad_scans_are_rejected_with_the_source():
    u = np.array([[1.0, 0.0], [0.0, 2.0]])
    scan = PlanarScan(0, "/scan#7", np.zeros(2), u, np.array([1.0, 1.0]), np.array([True]), 5.0)
    with pytest.raises(InvalidInput, match="/scan#7"):
        planar_bounds([scan], ROI, SensorAssumptions())
    short = PlanarScan(0, "/scan#8", np.zeros(2), np.eye(2), np.ones(2), np.ones(3, bool), 5.0)
    with pytest.raises(InvalidInput, match="neighbour flags"):
        planar_bounds([short], ROI, SensorAssumptions())
    with pytest.raises(InvalidInput, match="ROI"):
        planar_bounds([], (0, 0, -1, 1), SensorAssumptions())


def test_invalid_ranges_carve_nothing():
    caps = dumbbell_caps()
    scan = planar_scan(np.array([0.0, -0.8]), caps, n_beams=360)
    r = scan.ranges.copy()
    r[::3] = -1.0
    r[1::3] = np.inf
    odd = PlanarScan(0, "t#0", scan.origin, scan.directions, r, scan.neighbours, scan.max_range)
    a = SensorAssumptions(voxel_size=0.004)
    b = planar_bounds([odd], ROI, a)
    assert b.stats["wedges_carved"] == 0
    assert b.outer.mask.all()


def _sector_distance(c, radius, a0, a1):
    """Exact distance from point c to the sector {ρu(α): 0 ≤ ρ ≤ radius, a0 ≤ α ≤ a1}."""
    ang = math.atan2(c[1], c[0])
    if a0 <= ang <= a1:
        return max(math.hypot(*c) - radius, 0.0)
    return min(LineString([(0, 0), (radius * math.cos(a), radius * math.sin(a))]).distance(
        Point(c)) for a in (a0, a1))


@pytest.mark.parametrize(("step_deg", "f0", "f1"), [
    (0.5, 1.5, 1.6),     # far wall: the full triangle's chord is ≥ 2ρ
    (0.5, 0.4, 4.0),     # silhouette: one beam hits, its neighbour passes by
    (2.0, 3.9, 3.9),     # two beams without a return, free to their range
    (10.0, 0.05, 0.3),   # a coarse step
])
def test_wedges_cut_back_keep_every_disc_out(step_deg, f0, f1):
    # P is a union of discs of radius ρ, each missing both free segments: brute force
    # over disc centres (a grid, plus the discs through both ends of the cut-back
    # triangle, the deepest ones), none may meet the carved sector
    rho = 0.003
    a = SensorAssumptions(range_noise=0.0, min_thickness=0.006, min_feature_radius=rho,
                          neighbour_gap=10.0)
    th = math.radians(step_deg)
    u = np.array([[1.0, 0.0], [math.cos(th), math.sin(th)]])
    scan = PlanarScan(0, "t#0", np.zeros(2), u, np.array([f0, f1]), np.array([True]), 10.0)
    _, depth = fan_wedges(scan, a)
    assert np.isfinite(depth[0]) and depth[0] > 0
    segs = [LineString([(0, 0), tuple(f * u[k])]) for k, f in enumerate((f0, f1))]
    ell = min(f0, f1, rho / math.tan(th / 2))
    ends = ell * u
    mid, half = ends.mean(axis=0), np.linalg.norm(ends[1] - ends[0]) / 2
    out = mid / np.linalg.norm(mid)
    deepest = [mid + out * math.sqrt(max(rho ** 2 - half ** 2, 0.0)) * k for k in (1.0, 1.0001)]
    reach = depth[0] + 2 * rho
    xs = np.linspace(-rho, reach, 400)
    ys = np.linspace(-rho, reach * math.sin(th) + rho, 200)
    centres = [np.array([x, y]) for x in xs for y in ys] + deepest
    checked = 0
    for c in centres:
        if min(seg.distance(Point(c)) for seg in segs) < rho:
            continue  # this disc meets a free segment: not part of P
        checked += 1
        assert _sector_distance(c, depth[0], 0.0, th) >= rho - 1e-12
    assert checked > 1000


def test_wedges_are_not_cut_back_across_a_depth_jump():
    # a silhouette (one beam hits at 0.4 m, the next one 1.2 m behind) is where real objects
    # break the ρ assumption with sharp edges: no wedge there (docs/design.md)
    a = SensorAssumptions(range_noise=0.0, min_thickness=0.006, min_feature_radius=0.003)
    th = math.radians(0.5)
    u = np.array([[1.0, 0.0], [math.cos(th), math.sin(th)]])
    jump = PlanarScan(0, "t#0", np.zeros(2), u, np.array([0.4, 1.6]), np.array([True]), 10.0)
    wall = PlanarScan(0, "t#1", np.zeros(2), u, np.array([1.5, 1.51]), np.array([True]), 10.0)
    assert np.isnan(fan_wedges(jump, a)[1][0])
    assert fan_wedges(wall, a)[1][0] > 0.6  # far returns on one surface: cut back to 0.69 m
