"""Dense depth on the textured mug (24 views of 640×480 on a ring): bounds that carve and cage.

The bundled sample (texture seed 11, exact poses) is run as ``run`` does (the log's
declared assumptions, the support plane as the height cut) with the default options, in
which dense depth is on, and checked against the true mesh and table: P⁻ ⊆ truth ⊆ P⁺,
and for 10 mm ball fingers C⁻ ⊆ truth ⊕ B(r) ⊆ C⁺; C⁻ is not empty (the sparse points
alone give less than half of it) and the unknown fraction is at most 0.5 (issue 15's
target; measured 0.423 at the default Δ = 3 px). The same pictures with TF poses off by
up to 1 mm / 0.1° (two seeds) give a median ε of 11.5 mm, above t/2: those rays carve
but certify nothing, and the bounds still contain the truth.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from multiview_helpers import Truth, soundness_samples, voxel_of, write_views

from scan2cage.ingest.loader import open_view_log
from scan2cage.multiview.dense import DenseOptions, dense_depth
from scan2cage.multiview.pipeline import (
    MultiviewOptions,
    _carver_reach,
    _noise_cap,
    carve,
    multiview_rays,
)
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.cspace_volume import dilate_volume_bounds
from scan2cage.synthetic.sensors import PinholeCamera
from scan2cage.synthetic.viewpoints import PoseNoise, perturb_pose

SAMPLE = (Path(__file__).resolve().parents[1] / "datasets" / "sample"
          / "mug_colour_ring24_table.mcap")
NOISE = PoseNoise(0.001, math.radians(0.1))
R = 0.01  # finger radius
VOXEL = 0.004  # run's default


def reposed_log(source: Path, path: Path, noise: PoseNoise, seed: int) -> Path:
    """``source``'s 640×480 pictures with TF poses perturbed within ``noise`` (seeded)."""
    with open_view_log(source) as src:
        views = list(src.views())
        roi = src.report.scene.roi
        attachments = dict(src.report.ground_truth)
    rng = np.random.default_rng([seed, 7])
    return write_views(path, [v.image for v in views],
                       [perturb_pose(v.pose, noise, rng) for v in views],
                       camera=PinholeCamera(), roi=roi, attachments=attachments)


def _assumptions(truth: Truth, noise: PoseNoise) -> SensorAssumptions:
    g = truth.generation
    return SensorAssumptions(range_noise=0.0,
                             min_thickness=g["assumptions"]["min_wall_thickness_m"],
                             min_feature_radius=g["assumptions"]["min_feature_radius_m"],
                             voxel_size=VOXEL, pose_error_translation=noise.translation_m,
                             pose_error_rotation=noise.rotation_rad)


_RUNS: dict[str, tuple] = {}


def _run(name: str, folder: Path) -> tuple:
    """(name, truth, rays, bounds, C-space bounds) of the sample or of a reposed copy
    (``noisy_<seed>``), computed once per module."""
    if name not in _RUNS:
        with open_view_log(SAMPLE) as src:
            truth = Truth(src.report.ground_truth)
        noise, log = PoseNoise(), SAMPLE
        if name.startswith("noisy_"):
            noise = NOISE
            log = reposed_log(SAMPLE, folder / f"{name}.mcap", NOISE, int(name.split("_")[1]))
        rays = multiview_rays(log, assumptions=_assumptions(truth, noise),
                              options=MultiviewOptions())
        bounds = carve(rays, z_cut=truth.generation["support_plane_z_m"])
        _RUNS[name] = (name, truth, rays, bounds,
                       dilate_volume_bounds(bounds, R, bounds.surface))
    return _RUNS[name]


@pytest.fixture(scope="module", params=["sample", "noisy_4", "noisy_5"])
def run(request, tmp_path_factory):
    return _run(request.param, tmp_path_factory.mktemp("mug"))


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return _run("sample", tmp_path_factory.mktemp("mug"))


def _dense_points(dense):
    points, eps = [], []
    for b in dense.bundles:
        kept = np.isfinite(b.ranges)
        points.append(b.origin + b.ranges[kept, None] * b.directions[kept])
        eps.append(b.range_noise[kept])
    return np.concatenate(points), np.concatenate(eps)


def test_dense_depth_is_on_by_default_and_covers_every_view(sample):
    report = sample[3].stats["multiview"]["dense"]
    assert report is not None and report["pairs_matched"] == report["pairs"] >= 24
    assert len(report["views"]) == 24 and min(v["coverage"] for v in report["views"]) > 0.05


def test_dense_pixels_lie_within_their_eps(run):
    _, truth, rays, bounds, _ = run
    report = bounds.stats["multiview"]["dense"]
    points, eps = _dense_points(rays.dense)
    assert len(points) == report["pixels_kept"] > 100_000
    assert np.all(truth.distance(points) <= eps + truth.tolerance)


def test_unknown_fraction_at_most_half(sample):
    # measured: 0.423 (Δ = 1 px: 0.393; sparse points alone: 0.83; before the midpoint
    # disparity, the at-most-one-pair-wrong fusion and 8 partners per view: 0.551; with the
    # carving cap at 0.45·t instead of 2·t: 0.412)
    assert sample[3].stats["unknown_fraction"] <= 0.5


def test_the_bounds_contain_the_truth(run):
    _, truth, _, bounds, _ = run
    z_cut = bounds.stats["z_cut_m"]
    samples, inside = soundness_samples(truth, bounds.roi, 0.002, seed=5)
    cells, in_grid = voxel_of(bounds.outer.grid, samples)
    assert in_grid.all()
    above = samples[:, 2] >= z_cut  # P⁺ describes the truth above the cut
    assert np.all(bounds.outer.mask[cells][inside & above])
    assert not np.any(bounds.inner.mask[cells][~inside])


def test_ten_millimetre_fingers_have_a_nonempty_c_minus(sample):
    assert sample[4].inner.mask.sum() > 1000  # measured: 2,045 voxels (Δ = 1 px: 5,959)


def test_ten_millimetre_fingers_have_a_sound_c_space(run):
    name, truth, _, bounds, c = run
    z_cut, roi = bounds.stats["z_cut_m"], bounds.roi
    rng = np.random.default_rng(6)
    grid = c.inner.grid
    idx = np.argwhere(c.inner.mask)
    pts = grid.origin + grid.cell * (idx[:, None, :] + rng.random((len(idx), 3, 3)))
    pts = pts.reshape(-1, 3)
    near = truth.inside(pts) | (truth.distance(pts) <= R + truth.tolerance)
    assert near.all(), f"{name}: {(~near).sum()} C⁻ points farther than r from the truth"
    # points within r of the mug's surface above the cut and inside the ROI are in C⁺
    surface = trimesh.sample.sample_surface(truth.object, 20000, seed=7)[0]
    surface = surface[np.all((surface >= roi[:3]) & (surface <= roi[3:]), axis=1)
                      & (surface[:, 2] >= z_cut)]
    d = rng.normal(size=surface.shape)
    d *= (R * rng.random(len(d)) ** (1 / 3) / np.linalg.norm(d, axis=1))[:, None]
    cells, in_grid = voxel_of(c.outer.grid, surface + d)
    assert in_grid.all() and np.all(c.outer.mask[cells])


def test_sparse_points_alone_leave_more_unknown_and_less_c_minus(sample):
    _, _, rays, bounds, c = sample
    sparse = carve(dataclasses.replace(rays, dense=None), z_cut=bounds.stats["z_cut_m"])
    c_sparse = dilate_volume_bounds(sparse, R, sparse.surface)
    assert c_sparse.inner.mask.sum() < 0.5 * c.inner.mask.sum()
    assert sparse.stats["unknown_fraction"] > bounds.stats["unknown_fraction"] + 0.1


@pytest.fixture(scope="module", params=["noisy_4", "noisy_5"])
def noisy(request, tmp_path_factory):
    return _run(request.param, tmp_path_factory.mktemp("mug"))


def test_noisy_poses_carve_with_rays_that_certify_nothing(noisy):
    """1 mm / 0.1° of declared pose error gives most rays an ε above t/2 (the 10 mm wall):
    they carve their free segment but certify nothing. The log is carved, not refused (the
    bounds' soundness: the tests above, on the same runs)."""
    _, truth, rays, bounds, _ = noisy
    t = truth.generation["assumptions"]["min_wall_thickness_m"]
    eps = rays.dense.eps
    assert len(eps) > 100_000 and np.median(eps) > t / 2  # measured: 269,937; 11.5 mm
    assert bounds.stats["unknown_fraction"] < 0.9  # measured: 0.825 (nothing carved: 1.0)


def test_larger_blocks_stay_within_eps_under_the_window_bound(sample):
    """SGBM blocks of 9 with min_texture 2 (the fox test's settings: they match far more of
    the fox's smooth texture) with ``window_bound`` (A1w: a match is within Δ of some
    disparity its window shows): no kept pixel beyond its ε on the mug (measured: 0 of
    663,140, largest 0.89 ε). Under A1 alone the same blocks left 21 of 659,019 up to 1.39 ε
    off (docs/design.md, 'Dense depth ε'; not rerun here: 40 s)."""
    _, truth, rays, bounds, _ = sample
    options = DenseOptions(block_size=9, min_texture=2.0, window_bound=True)
    dense = dense_depth(rays.model, rays.roi, options, 0.0, 0.0,
                        bounds.stats["multiview"]["dense"]["max_eps_m"],
                        reach_m=_carver_reach(rays.declared))
    points, eps = _dense_points(dense)
    assert len(points) > 500_000
    assert np.all(truth.distance(points) <= eps + truth.tolerance)


def test_a_twin_ring_of_views_stays_within_eps(tmp_path):
    """The sample's scene seen by another layout: 12 views 30° apart and a twin of each
    3.5° on (view selection off, so near-identical views pair too). The two pairs of a view
    with a view and its twin go wrong alike, so the fusion counts them as one
    (``_partner_groups``): without that, at Δ = 1 px 2 kept pixels were up to 3.30 ε off
    here (docs/design.md, 'Dense depth ε'). Δ = 1 px is checked on top of the default 3."""
    from generate_sample import STAND, _centre3d, _object3d

    from scan2cage.multiview.selection import ViewSelection
    from scan2cage.synthetic.logs import write_color_log
    from scan2cage.synthetic.viewpoints import ring_poses

    centre = _centre3d("mug")
    poses = ring_poses(centre, 0.35, 12, 30.0) + ring_poses(centre, 0.35, 12, 30.0,
                                                            start_deg=3.5)
    log = write_color_log(tmp_path / "twin.mcap", _object3d("mug"), poses, stand=STAND,
                          image_format="jpeg", seed=11, views="twin ring").path
    with open_view_log(log) as src:
        truth = Truth(src.report.ground_truth)
    a = _assumptions(truth, PoseNoise())
    options = MultiviewOptions(selection=ViewSelection(min_baseline_m=0.0, min_angle_deg=0.0))
    rays = multiview_rays(log, assumptions=a, options=options)
    points, eps = _dense_points(rays.dense)
    assert len(points) > 200_000  # measured: 476,623
    assert np.all(truth.distance(points) <= eps + truth.tolerance)
    fine = dense_depth(rays.model, rays.roi, DenseOptions(disparity_error_px=1.0),
                       rays.carving.pose_error_translation,
                       a.pose_error_rotation + rays.model.extra_pose_error_rad,
                       _noise_cap(options, a), options.see_through_fraction,
                       reach_m=_carver_reach(a))
    points, eps = _dense_points(fine)
    assert len(points) > 200_000  # measured: 270,907
    assert np.all(truth.distance(points) <= eps + truth.tolerance)
