"""Logs → bounds → files end to end: synthetic logs with ground truth, real data, bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
from ingest_helpers import REALDATA
from shapely.geometry import shape

from scan2cage.api import read_surface
from scan2cage.bounds_any import bounds_from_log
from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.mesh import read_mesh
from scan2cage.geometry.planar import read_polygon
from scan2cage.ingest.loader import open_range_log
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.pipeline import bound_shapes, compute_bounds
from scan2cage.report import bounds_files
from scan2cage.report.bounds_files import write_bounds
from scan2cage.synthetic.logs import write_planar_log
from scan2cage.synthetic.objects2d import u_shape
from scan2cage.synthetic.viewpoints import ring_poses

REPO = Path(__file__).resolve().parents[1]


def assumptions_of(generation, **extra):
    g = generation["assumptions"]
    return SensorAssumptions(range_noise=g["range_noise_bound_m"],
                             min_thickness=g["min_wall_thickness_m"],
                             min_feature_radius=g["min_feature_radius_m"],
                             pose_error_translation=g["pose_error_translation_m"],
                             pose_error_rotation=g["pose_error_rotation_rad"], **extra)


@pytest.fixture(scope="module")
def planar_log(tmp_path_factory):
    # walls 30 mm thick with convex fillets of 12.5 mm: every surface point has an
    # inward tangent disc of diameter t = 25 mm (the thickness assumption; the
    # generator's min_wall_thickness_m is the wall's chord, 30 mm)
    obj = u_shape(thickness=0.03, fillet_radius=0.0125)
    path = tmp_path_factory.mktemp("logs") / "u.mcap"
    summary = write_planar_log(path, obj, ring_poses([0, 0, 0.2], 0.5, 8), seed=2)
    return summary, obj


def test_planar_log_end_to_end(planar_log, tmp_path):
    summary, obj = planar_log
    a = dataclasses.replace(assumptions_of(summary.generation, voxel_size=0.001),
                            min_thickness=0.025)
    bounds = bounds_from_log(summary.path, assumptions=a)  # the command's path: memory measured
    truth = shape(obj.geojson())
    tol = summary.generation["assumptions"]["surface_tolerance_m"]
    inner, outer = bound_shapes(bounds)
    assert inner.area > 0.05 * truth.area
    assert inner.difference(truth.buffer(tol)).area < 1e-9 * truth.area
    assert truth.buffer(-tol).difference(outer).area < 1e-9 * truth.area
    out = write_bounds(bounds, tmp_path / "b")
    assert sorted(p.name for p in out.iterdir()) == [".scan2cage", "bounds.json", "bounds.png",
                                                      "inner.geojson", "outer.geojson",
                                                      "surface.geojson"]
    surface = read_surface(out / "surface.geojson")  # the barriers, with their tolerances
    assert len(surface) == len(bounds.surface) > 0
    assert np.array_equal(surface.tolerance, bounds.surface.tolerance)
    assert np.array_equal(surface.vertices, bounds.surface.vertices)
    back_in, back_out = read_polygon(out / "inner.geojson"), read_polygon(out / "outer.geojson")
    assert back_in.symmetric_difference(inner).area < 1e-12
    assert back_out.symmetric_difference(outer).area < 1e-12
    doc = json.loads((out / "bounds.json").read_text())
    assert doc["assumptions"]["range_noise"] == a.range_noise
    assert doc["ingest"]["messages_used_total"] == 8
    assert 0 < doc["unknown_fraction"] < 1
    assert doc["fixed_frame"] == "world"
    assert doc["peak_memory_bytes"]["traced_python"] > 0
    assert set(doc["timings_s"]) >= {"free_s", "occupied_s", "total_s"}


def test_failed_write_leaves_nothing(planar_log, tmp_path, monkeypatch):
    summary, _ = planar_log
    bounds = compute_bounds(summary.path, assumptions=SensorAssumptions(voxel_size=0.004))
    write_bounds(bounds, tmp_path / "keep")
    before = (tmp_path / "keep" / "bounds.json").read_text()

    def boom(*_args, **_kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(bounds_files, "plot_bounds", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        write_bounds(bounds, tmp_path / "new")
    with pytest.raises(RuntimeError, match="disk full"):
        write_bounds(bounds, tmp_path / "keep")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep"]  # no temp dirs, no "new"
    assert (tmp_path / "keep" / "bounds.json").read_text() == before


def test_compute_bounds_starts_no_process_wide_tracing(planar_log, monkeypatch):
    """Profiling is the command's (bounds_from_log), not the library's: tracemalloc slows
    every allocation of the process while it traces."""
    import tracemalloc

    def refuse():
        raise AssertionError("compute_bounds started tracemalloc")

    monkeypatch.setattr(tracemalloc, "start", refuse)
    summary, _ = planar_log
    bounds = compute_bounds(summary.path, assumptions=SensorAssumptions(voxel_size=0.004))
    assert "peak_memory_bytes" not in bounds.stats and len(bounds.points) > 0


def test_roi_that_holds_nothing(planar_log):
    summary, _ = planar_log
    with pytest.raises(InvalidInput, match="holds no return"):
        compute_bounds(summary.path, roi=(5.0, 5.0, 5.2, 5.2),
                       assumptions=SensorAssumptions(voxel_size=0.01))
    with pytest.raises(InvalidInput, match="needs 3D"):
        compute_bounds(summary.path, z_cut=0.1)


def test_depth_log_end_to_end(tmp_path):
    """The bundled mug sample (6 depth frames on a table): truth ⊆ P⁺, P⁻ ⊆ truth, PLY export."""
    path = REPO / "datasets" / "sample" / "mug_depth16_ring6_table.mcap"
    with open_range_log(path) as src:
        generation = json.loads(src.report.ground_truth["generation.json"])
        truth = trimesh.load(trimesh.util.wrap_as_stream(
            src.report.ground_truth["ground_truth.ply"]), file_type="ply")
        top = generation["support_plane_z_m"]
    a = assumptions_of(generation, voxel_size=0.002)
    bounds = compute_bounds(path, assumptions=a, z_cut=top + 0.002)
    out = write_bounds(bounds, tmp_path / "mug")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(truth.vertices.astype(np.float32)),
                        o3d.core.Tensor(truth.faces.astype(np.uint32)))
    rng = np.random.default_rng(0)
    lo, hi = truth.bounds
    pts = rng.uniform(lo, hi, (200000, 3)).astype(np.float32)
    sd = scene.compute_signed_distance(o3d.core.Tensor(pts)).numpy()
    tol = generation["assumptions"]["surface_tolerance_m"]
    g = bounds.outer.grid
    idx = np.floor((pts - g.origin) / g.cell).astype(int)
    ok = np.all((idx >= 0) & (idx < np.asarray(g.shape)), axis=1) & (pts[:, 2] > top + 0.004)
    deep = ok & (sd < -tol)
    assert deep.sum() > 1000
    assert bounds.outer.mask[tuple(idx[deep].T)].all(), "object points outside P⁺"
    in_inner = ok & bounds.inner.mask[tuple(np.clip(idx, 0, np.asarray(g.shape) - 1).T)]
    assert (sd[in_inner] < tol).all(), "P⁻ points outside the object"
    outer_mesh = read_mesh(out / "outer.ply")
    assert outer_mesh.is_watertight
    assert outer_mesh.volume == pytest.approx(bounds.outer.measure, rel=1e-6)
    # the files hold the bounds exactly (float64), not rounded to float32 in any direction
    for name, grid_set in (("inner", bounds.inner), ("outer", bounds.outer)):
        if name == "inner" and not grid_set.mask.any():  # an empty P⁻ writes no file
            assert not (out / "inner.ply").exists()
            continue
        written = trimesh.load(out / f"{name}.ply", process=False)
        assert np.array_equal(written.vertices, grid_set.mesh().vertices), name


@pytest.fixture(scope="module")
def pcl_mug(tmp_path_factory):
    import sys

    sys.path.insert(0, str(REPO / "datasets"))
    from convert_pcl_mug import convert

    path = tmp_path_factory.mktemp("pcl") / "mug.mcap"
    convert(REALDATA / "pcl" / "table_scene_mug_stereo_textured.pcd", path)
    return path


#: Values that work on the PCL stereo mug: ε = 6 mm covers 99.9 % of the table plane's
#: range residuals (max ≈ 11 mm); t = 4 cm is the largest tried that the data do not refute
#: (t = 6 and 8 cm are: rays into the cup's opening cross the claimed P⁻). The real wall
#: (~5 mm) is below 2ε, so P⁻ here rests on the mug being at least t thick where it lies.
PCL_MUG = SensorAssumptions(range_noise=0.006, min_thickness=0.04, min_feature_radius=0.01,
                            voxel_size=0.003)


def test_real_stereo_mug(pcl_mug):
    with pytest.raises(InvalidGeometry, match="contradict"):  # the cup is hollow
        compute_bounds(pcl_mug, assumptions=dataclasses.replace(PCL_MUG, min_thickness=0.08),
                       z_cut=0.005)
    bounds = compute_bounds(pcl_mug, assumptions=PCL_MUG, z_cut=0.005)
    assert bounds.stats["inner_volume_m3"] > 0
    g = bounds.outer.grid
    with open_range_log(pcl_mug) as src:
        frame = next(iter(src.records()))
    ok = np.isfinite(frame.ranges)
    o, u, r = frame.origin, frame.directions[ok], frame.ranges[ok]
    hits = o + r[:, None] * u
    lo, hi = np.asarray(bounds.roi[:3]), np.asarray(bounds.roi[3:])
    inside = np.all((hits >= lo) & (hits <= hi), axis=1) & (hits[:, 2] > 0.005 + g.cell)
    idx = np.floor((hits[inside] - g.origin) / g.cell).astype(int)
    assert bounds.outer.mask[tuple(idx.T)].all(), "an observed point lies outside P⁺"
    # nothing of P⁻ where the camera saw through: no free segment meets a P⁻ voxel (slab test)
    vox = np.argwhere(bounds.inner.mask)
    free = r - PCL_MUG.range_noise
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo_v in g.origin + vox * g.cell - o:
            ta, tb = lo_v / u, (lo_v + g.cell) / u
            t_in = np.maximum(np.nanmax(np.minimum(ta, tb), axis=1), 0.0)
            t_out = np.minimum(np.nanmin(np.maximum(ta, tb), axis=1), free)
            assert not (t_in < t_out).any(), "P⁻ in space the camera saw through"
    # around the mug: P⁻ lies within the mug's footprint, above the table
    centres = g.origin + (vox + 0.5) * g.cell
    assert np.all(np.hypot(centres[:, 0], centres[:, 1]) < 0.07)


def test_real_stereo_mug_fingers_of_10_mm(pcl_mug):
    """The finger-radius target on the real scan: with 10 mm fingers C⁻ is not empty, and at
    least 90 % of the mug's returns lie on a surface element the barriers use."""
    from scipy.spatial import cKDTree

    from scan2cage.perception.cspace_volume import dilate_volume_bounds

    r = 0.01
    bounds = compute_bounds(pcl_mug, assumptions=PCL_MUG, z_cut=0.005)
    cb = dilate_volume_bounds(bounds, r, bounds.surface)
    assert cb.inner.mask.any() and cb.stats["inner_volume_m3"] > bounds.stats["inner_volume_m3"]
    with open_range_log(pcl_mug) as src:
        frame = next(iter(src.records()))
    ok = np.isfinite(frame.ranges)
    hits = frame.origin + frame.ranges[ok, None] * frame.directions[ok]
    lo, hi = np.asarray(bounds.roi[:3]), np.asarray(bounds.roi[3:])
    mug = hits[np.all((hits >= lo) & (hits <= hi), axis=1) & (hits[:, 2] > 0.005 + 0.01)]
    el = bounds.surface
    usable = (el.tolerance < r) & np.all(el.vertices[:, :, 2] >= 0.005 + el.tolerance[:, None],
                                         axis=1)
    corners = el.vertices[usable].reshape(-1, 3)
    near, _ = cKDTree(corners).query(mug, distance_upper_bound=1e-9)
    on_element = np.isfinite(near).mean()
    assert len(mug) > 10_000 and on_element >= 0.9, f"{on_element:.1%} of {len(mug)} returns"


def test_a_real_table_scene_without_a_roi_finds_the_mug(tmp_path):
    """Without scene metadata the support plane and the objects on it are found in the
    returns: the largest is the mug (the converter's own fit), its P⁺ holds the mug's
    returns, and the others are listed with a warning."""
    import sys

    sys.path.insert(0, str(REPO / "datasets"))
    from convert_pcl_mug import convert

    path = tmp_path / "bare.mcap"
    recorded = convert(REALDATA / "pcl" / "table_scene_mug_stereo_textured.pcd", path,
                       scene_metadata=False)
    bounds = compute_bounds(path, assumptions=PCL_MUG)
    found = bounds.stats["scene_objects"]
    assert abs(found["plane_z_m"]) < 0.005  # the table top is z = 0 of the table frame
    assert found["objects"][0]["returns"] > 10 * sum(o["returns"] for o in found["objects"][1:])
    if len(found["objects"]) > 1:
        assert any("objects stand on" in w for w in bounds.stats["ingest"]["warnings"])
    roi = np.asarray(found["objects"][0]["roi"])
    hand = np.array([float(v) for v in recorded["roi"].split(",")])  # the converter's fit
    assert np.all(np.abs(roi - hand) < 0.02)
    assert bounds.stats["inner_volume_m3"] > 0
    with open_range_log(path) as src:
        frame = next(iter(src.records()))
    ok = np.isfinite(frame.ranges)
    hits = frame.origin + frame.ranges[ok, None] * frame.directions[ok]
    g = bounds.outer.grid
    lo, hi = roi[:3], roi[3:]
    mug = np.all((hits >= lo) & (hits <= hi), axis=1) & (hits[:, 2] > found["z_cut_m"] + g.cell)
    assert mug.sum() > 1000
    idx = np.floor((hits[mug] - g.origin) / g.cell).astype(int)
    assert bounds.outer.mask[tuple(idx.T)].all(), "a return of the mug lies outside P⁺"
    # every other object can be asked for by its number; one beyond the last is refused
    n = len(found["objects"])
    if n > 1:
        second = compute_bounds(path, assumptions=PCL_MUG, scene_object=2)
        assert list(second.roi) == pytest.approx(found["objects"][1]["roi"])
    with pytest.raises(InvalidInput, match=f"object {n + 1} asked for, but {n} stand"):
        compute_bounds(path, assumptions=PCL_MUG, scene_object=n + 1)
