"""``bounds_from_log``: range logs go to the range carver, colour-only logs to multi-view.

Each path is checked against what the log's own generator says is true (the
ground-truth attachments), not against the other path.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from multiview_helpers import Truth, render_log, soundness_samples, voxel_of, write_views
from shapely.geometry import shape

from scan2cage import bounds_any
from scan2cage.bounds_any import bounds_from_log
from scan2cage.errors import InvalidInput
from scan2cage.ingest.loader import log_data_kind, open_view_log
from scan2cage.ingest.source import open_log
from scan2cage.ingest.writer import Ros2LogWriter
from scan2cage.multiview.pipeline import MultiviewOptions
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.pipeline import bound_shapes, compute_bounds

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"


def _generation(path):
    with open_log(path) as log:
        return json.loads(next(a.data for a in log.attachments() if a.name == "generation.json"))


def test_sample_logs_of_each_kind_are_recognised():
    assert log_data_kind(SAMPLE / "star_ring6.mcap") == "range"
    assert log_data_kind(SAMPLE / "mug_depth16_ring6_table.mcap") == "range"
    assert log_data_kind(SAMPLE / "mug_colour_ring24_table.mcap") == "colour"


def test_range_sample_log_goes_to_the_range_carver():
    path = SAMPLE / "star_ring6.mcap"
    g = _generation(path)["assumptions"]
    a = SensorAssumptions(range_noise=g["range_noise_bound_m"] + g["surface_tolerance_m"],
                          # (logs written before min(wall, 2ρ) was declared)
                          min_thickness=min(g["min_wall_thickness_m"],
                                            2 * g["min_feature_radius_m"]),
                          min_feature_radius=g["min_feature_radius_m"], voxel_size=0.002)
    bounds = bounds_from_log(path, assumptions=a)
    assert bounds.stats["data_kind"] == "range" and bounds.dimension == 2
    direct = compute_bounds(path, assumptions=a)
    assert np.array_equal(bounds.inner.mask, direct.inner.mask)
    assert np.array_equal(bounds.outer.mask, direct.outer.mask)
    with open_log(path) as log:
        truth = shape(json.loads(next(x.data for x in log.attachments()
                                      if x.name == "ground_truth.geojson")))
    inner, outer = bound_shapes(bounds)
    tol = g["surface_tolerance_m"]
    assert outer.area < 0.5 * (bounds.roi[2] - bounds.roi[0]) * (bounds.roi[3] - bounds.roi[1])
    assert inner.difference(truth.buffer(tol)).area < 1e-9 * truth.area
    assert truth.buffer(-tol).difference(outer).area < 1e-9 * truth.area


def test_colour_sample_log_is_routed_to_multiview_with_the_arguments(monkeypatch):
    seen = {}

    def fake(log_path, **kwargs):
        seen.update(kwargs, log_path=log_path)
        raise RuntimeError("stop here")

    import scan2cage.multiview.pipeline as mv

    monkeypatch.setattr(mv, "multiview_bounds", fake)
    path = SAMPLE / "mug_colour_ring24_table.mcap"
    a = SensorAssumptions(voxel_size=0.003)
    with pytest.raises(RuntimeError, match="stop here"):
        bounds_from_log(path, "world", (0, 0, 0, 1, 1, 1), a, z_cut=0.75)
    assert seen["log_path"] == path and seen["fixed_frame"] == "world"
    assert seen["roi"] == (0, 0, 0, 1, 1, 1) and seen["assumptions"] is a
    assert seen["z_cut"] == 0.75 and isinstance(seen["options"], MultiviewOptions)
    assert bounds_any.log_data_kind is log_data_kind


def test_colour_only_log_gives_sound_multiview_bounds(tmp_path):
    path = render_log(tmp_path / "dumbbell.mcap", "dumbbell", seed=2, views=12)
    with open_view_log(path) as src:
        truth = Truth(src.report.ground_truth)
    g = truth.generation["assumptions"]
    a = SensorAssumptions(range_noise=0.0, min_thickness=g["min_wall_thickness_m"],
                          min_feature_radius=g["min_feature_radius_m"], voxel_size=0.003)
    roi = tuple(truth.generation["roi"])
    roi = (roi[0] - 0.05, roi[1] - 0.05, roi[2], roi[3] + 0.05, roi[4] + 0.05, roi[5] + 0.04)
    bounds = bounds_from_log(path, roi=roi, assumptions=a)
    assert bounds.stats["data_kind"] == "colour" and bounds.dimension == 3
    assert bounds.stats["multiview"]["points_used"] > 0
    samples, inside = soundness_samples(truth, bounds.roi, 0.004, seed=5)
    cells, in_grid = voxel_of(bounds.outer.grid, samples)
    assert in_grid.all()
    assert np.all(bounds.outer.mask[cells][inside])
    assert not np.any(bounds.inner.mask[cells][~inside])
    assert bounds.stats["unknown_fraction"] < 1  # it carved


def test_logs_with_neither_kind_are_a_clear_error(tmp_path):
    tf_only = tmp_path / "tf.mcap"
    with Ros2LogWriter(tf_only) as log:
        log.write("/tf", "tf2_msgs/msg/TFMessage", {"transforms": []}, 0)
    with pytest.raises(InvalidInput, match=r"no range data .* no colour images .*/tf"):
        bounds_from_log(tf_only)
    rgb = np.zeros((4, 6, 3), np.uint8)
    yuv = write_views(tmp_path / "yuv.mcap", [rgb, rgb], [np.eye(4), np.eye(4)],
                      formats=["yuv422", "yuv422"])
    with pytest.raises(InvalidInput, match="'yuv422' is neither depth nor colour"):
        bounds_from_log(yuv)
    no_info = write_views(tmp_path / "noinfo.mcap", [rgb], [np.eye(4)], info=False)
    with pytest.raises(InvalidInput, match="without a CameraInfo"):
        bounds_from_log(no_info)
    with pytest.raises(InvalidInput, match="not in the log"):
        bounds_from_log(no_info, topics=["/nope"])
