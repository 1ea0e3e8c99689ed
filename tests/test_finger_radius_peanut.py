"""The finger-radius target: a peanut seen by 8 noisy LaserScans is caged at its neck.

Two heads 24 cm and 28 cm across joined by a 7 cm neck, 8 scans of 720 beams from
0.9–1.4 m, range noise ≤ 1 cm. With point fingers P⁻ certifies almost nothing; with
fingers of 15 mm the surface barriers close C⁻, and two fingers cage the neck with a
maximal dispersion of at least 80 % of the true one. The true value is analytic: to
leave the neck the fingers must pass the smaller head, so they must open to its
diameter in C-space, 2·(R + r). Every claim is audited against truth ⊕ B(r).

ρ = 5 cm is the issue's setting: the surface curves nowhere tighter (heads of 12 and
14 cm, concave joints of 5 cm, a straight neck), which is what the carving's sagitta
and the barriers' tolerance use; as a *union of discs* the 7 cm neck only holds discs of
3.5 cm (``Object2D.min_feature_radius_m``), and with that ρ the barriers are too thin
for a cage. The audit checks the bounds against the truth on every seed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scan2cage.api import cage, family_from_polygons
from scan2cage.app.audit import audit_planar
from scan2cage.geometry.simplify_planar import simplify_bounds
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.cspace_planar import planar_cspace
from scan2cage.perception.grid import grid_polygons
from scan2cage.perception.pipeline import compute_bounds
from scan2cage.synthetic import objects2d
from scan2cage.synthetic.logs import write_planar_log
from scan2cage.synthetic.sensors import PlanarLidar, RangeNoise
from scan2cage.synthetic.viewpoints import ring_poses

RADIUS = 0.015
LIDAR = PlanarLidar(angle_min=-math.pi, angle_max=math.pi - math.radians(0.5),
                    angle_increment=math.radians(0.5))  # 720 beams
NOISE = RangeNoise(sigma_m=0.003, bound_m=0.01, dropout_rate=0.0)


def peanut_log(path, seed: int):
    """8 scans around the peanut, one per 45° (± 10°), 1.05–1.35 m from its centre."""
    obj = objects2d.peanut()
    rng = np.random.default_rng(seed)
    poses = [ring_poses([0, 0, 0.2], rng.uniform(1.05, 1.35), 1, 0.0,
                        45.0 * k + rng.uniform(-10, 10))[0] for k in range(8)]
    write_planar_log(path, obj, poses, lidar=LIDAR, noise=NOISE, seed=seed)
    return obj


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_two_fingers_of_15_mm_cage_the_peanut_neck(tmp_path, seed):
    obj = peanut_log(tmp_path / "peanut.mcap", seed)
    a = SensorAssumptions(range_noise=NOISE.bound_m + obj.surface_tolerance_m + 1e-5,
                          min_thickness=0.05, min_feature_radius=0.05)
    b = compute_bounds(tmp_path / "peanut.mcap", assumptions=a)
    p_minus, p_plus = grid_polygons(b.inner, b.roi), grid_polygons(b.outer, b.roi)
    assert p_minus.area < 0.02 * obj.polygon.area  # point fingers get (almost) nothing

    cs = planar_cspace(p_minus, p_plus, RADIUS, b.surface)
    simple = simplify_bounds(cs.inner, cs.outer, RADIUS / 15)
    family_map = cage(family_from_polygons(simple.inner, simple.outer), 2)

    true_dstar = (2 * (obj.params["left_radius"] + RADIUS)) ** 2
    neck = [s for s in family_map.caging_sets
            if np.all(np.abs(s.representative[:, 0]) < obj.params["gap"])
            and s.representative[0, 1] * s.representative[1, 1] < 0]
    assert neck, f"no caging set at the neck: {family_map.caging_sets}"
    best = max(s.max_dispersion for s in neck)
    assert best >= 0.8 * true_dstar, f"d* {best:.5f} is {best / true_dstar:.1%} of the truth's"

    truth = obj.placed()
    audit, _ = audit_planar(
        family_map, truth, lambda shape: cage(family_from_polygons(shape), 2),
        bounds={"carved": (p_minus, p_plus), "cspace": (cs.inner, cs.outer),
                "simplified": (simple.inner, simple.outer)},
        filled=("cspace", "simplified"), finger_radius=RADIUS,
        cspace_pairs=("cspace", "simplified"), surface_tolerance=obj.surface_tolerance_m,
        truth_tolerance=3e-4, samples=4)
    assert audit.formations_checked >= 1
    assert audit.passed, audit.failures or audit.containment
