"""Multi-view bounds on textured synthetic logs with ground truth (pycolmap end to end).

One 24-view torus log is rendered per session; the noisy-pose logs reuse
its pictures with TF poses perturbed within the declared error. Every check
compares with the true scene (object mesh and table), never with our own
output.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from multiview_helpers import Truth, render_log, reposed_log, soundness_samples, voxel_of

from scan2cage.ingest.loader import open_view_log
from scan2cage.multiview.pipeline import MultiviewOptions, carve, multiview_rays
from scan2cage.multiview.selection import select_views
from scan2cage.multiview.sfm import SfmOptions, reconstruct
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.synthetic.viewpoints import PoseNoise

NOISE = PoseNoise(0.001, math.radians(0.1))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("multiview")
    torus = render_log(folder / "torus.mcap", "torus", seed=1, views=24)
    return {
        "torus": torus,
        "torus_noisy_1": reposed_log(torus, folder / "torus_noisy_1.mcap", NOISE, seed=1),
        "torus_noisy_2": reposed_log(torus, folder / "torus_noisy_2.mcap", NOISE, seed=2),
        "torus_very_noisy": reposed_log(torus, folder / "torus_very_noisy.mcap",
                                        PoseNoise(0.01, math.radians(1.5)), seed=3),
        "dumbbell": render_log(folder / "dumbbell.mcap", "dumbbell", seed=2, views=12),
    }


def _truth(path) -> Truth:
    with open_view_log(path) as src:
        return Truth(src.report.ground_truth)


def _assumptions(truth: Truth, noise: PoseNoise, voxel: float) -> SensorAssumptions:
    g = truth.generation["assumptions"]
    return SensorAssumptions(range_noise=0.0, min_thickness=g["min_wall_thickness_m"],
                             min_feature_radius=g["min_feature_radius_m"], voxel_size=voxel,
                             pose_error_translation=noise.translation_m,
                             pose_error_rotation=noise.rotation_rad)


CASES = [  # log, declared pose error, SfM options, reconstruction path, voxel (m)
    ("torus", PoseNoise(), SfmOptions(), "auto", 0.004),
    ("torus_noisy_1", NOISE, SfmOptions(), "auto", 0.004),
    ("torus_noisy_2", NOISE, SfmOptions(), "mapping", 0.004),
    ("dumbbell", PoseNoise(), SfmOptions(), "auto", 0.002),
]


@pytest.mark.parametrize(("name", "noise", "sfm", "path", "voxel"), CASES,
                         ids=[c[0] + "-" + c[3] for c in CASES])
def test_bounds_contain_the_truth_and_points_lie_within_their_error(logs, name, noise, sfm,
                                                                    path, voxel):
    truth = _truth(logs[name])
    roi = tuple(truth.generation["roi"])
    roi = (roi[0] - 0.05, roi[1] - 0.05, roi[2], roi[3] + 0.05, roi[4] + 0.05, roi[5] + 0.04)
    options = MultiviewOptions(sfm=dataclasses.replace(sfm, path=path))
    rays = multiview_rays(logs[name], roi=roi, assumptions=_assumptions(truth, noise, voxel),
                          options=options)
    report = rays.model.report
    assert report["path"] == ("known_poses" if path == "auto" else "mapping")
    assert report["views_registered"] == len(rays.model.views) >= 12
    assert report["reprojection_error_px"]["mean"] < (1.0 if noise.translation_m == 0 else 2.5)
    # metric scale, fixed frame: each point used is within its ε of the true surface
    used = rays.points.usable
    assert used.sum() > 50
    distance = truth.distance(rays.points.points[used])
    assert np.all(distance <= rays.points.eps[used] + truth.tolerance)
    if path == "mapping":
        alignment = report["alignment"]
        assert alignment["views_dropped_as_outliers"] == []
        assert alignment["max_residual_m"] < 2 * noise.translation_m + 0.002
        assert rays.carving.pose_error_translation == pytest.approx(
            noise.translation_m + alignment["max_residual_m"])
    # soundness: P⁻ ⊆ P_true ⊆ P⁺ on dense samples of the solid, its surface and its complement
    bounds = carve(rays)
    samples, inside = soundness_samples(truth, bounds.roi, 2 * voxel / 3, seed=len(name))
    cells, in_grid = voxel_of(bounds.outer.grid, samples)
    assert in_grid.all()
    assert np.all(bounds.outer.mask[cells][inside])
    assert not np.any(bounds.inner.mask[cells][~inside])
    stats = bounds.stats
    assert 0 < stats["unknown_fraction"] and stats["multiview"]["points_used"] == used.sum()
    if name == "torus":  # 24 exact views carve some of the free space around the torus
        assert bounds.outer.measure < 0.95 * np.prod(np.subtract(roi[3:], roi[:3]))
    for stage in ("extraction", "matching", "triangulation", "carving"):
        assert stats["timings_s"][stage] > 0


def test_too_noisy_poses_switch_to_mapping_and_alignment(logs):
    with open_view_log(logs["torus_very_noisy"]) as src:
        views, _ = select_views(src.views())
    model = reconstruct(views, SfmOptions())
    report = model.report
    assert report["pose_check"]["median_px"] > SfmOptions().max_pose_epipolar_px
    assert model.path == "mapping" and report["views_registered"] >= 20
    # the aligned cameras sit within the TF error (1 cm) of the logged centres
    alignment = report["alignment"]
    assert alignment["max_residual_m"] <= 0.02 and 0 < model.extra_pose_error_m <= 0.02
    truth = _truth(logs["torus_very_noisy"])
    # the SfM model is metric and in the fixed frame up to the alignment: points near the truth
    assert np.median(truth.distance(model.points)) < 0.005
