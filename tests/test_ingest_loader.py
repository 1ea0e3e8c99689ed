"""The loader for the bounds: topic discovery, TF pairing, skips and the report, real logs."""

from __future__ import annotations

import gzip

import numpy as np
import pytest
from convert_carmen import convert as convert_carmen
from convert_pcl_mug import convert as convert_mug
from ingest_helpers import (
    REALDATA,
    camera_info,
    header,
    laserscan,
    tf_message,
    transform,
    xyz_cloud,
)
from scipy.spatial.transform import Rotation

from scan2cage.errors import InvalidInput
from scan2cage.ingest.loader import open_range_log
from scan2cage.ingest.writer import Ros2LogWriter

S = 1_000_000_000


def write_log(path, writes, metadata=None, attachments=()):
    with Ros2LogWriter(path) as log:
        for topic, msgtype, message, log_time in writes:
            log.write(topic, msgtype, message, log_time)
        for name, record in (metadata or {}).items():
            log.add_metadata(name, record)
        for name, data in attachments:
            log.add_attachment(name, "application/octet-stream", data)
    return path


def tf_at(t, x, parent="map", child="base", log_time=None):
    return ("/tf", "tf2_msgs/msg/TFMessage",
            tf_message(transform(parent, child, t, (x, 0, 0))), t if log_time is None else log_time)


def scan_at(t, ranges=(1.0, 2.0, 3.0), log_time=None, frame="base"):
    return ("/scan", "sensor_msgs/msg/LaserScan", laserscan(t, frame, list(ranges)),
            t if log_time is None else log_time)


def test_scans_are_posed_by_interpolated_tf_even_when_tf_arrives_later(tmp_path):
    # The clock of the stamps is far from the log-time clock, and each TF sample is logged
    # after the scan that needs it.
    offset = 10**6 * S
    writes = [tf_at(0, 0.0, log_time=offset)]
    for i in range(1, 5):
        writes += [scan_at(i * S - S // 2, log_time=offset + i * S),
                   tf_at(i * S, i * 1.0, log_time=offset + i * S + 1)]
    path = write_log(tmp_path / "late.mcap", writes)
    with open_range_log(path) as log:
        scans = list(log.records())
        report = log.report
    assert [s.origin[0] for s in scans] == pytest.approx([0.5, 1.5, 2.5, 3.5])
    assert report.fixed_frame == "map" and dict(report.used) == {"/scan": 4}


def test_missing_transform_and_empty_scan_are_counted_skips(tmp_path):
    writes = [tf_at(0, 0.0), tf_at(S, 1.0), tf_at(2 * S, 2.0), scan_at(S // 2), scan_at(S + S // 2),
              scan_at(S + S // 2 + 1, ranges=()), scan_at(5 * S), scan_at(6 * S),
              tf_at(7 * S, 7.0, parent="elsewhere", child="nowhere")]
    path = write_log(tmp_path / "gaps.mcap", writes)
    with open_range_log(path) as log:
        scans = list(log.records())
        report = log.report
    assert [s.source for s in scans] == ["/scan#0", "/scan#1"]
    assert dict(report.skipped) == {"/scan: no transform base -> map": 2,
                                    "/scan: LaserScan in 'base' has no beams": 1}
    assert "5000000000 ns" in report.skip_examples["/scan: no transform base -> map"]
    summary = report.to_dict()
    assert summary["messages_used_total"] == 2 and summary["messages_skipped_total"] == 3


def test_no_usable_message_is_an_invalid_input(tmp_path):
    path = write_log(tmp_path / "none.mcap",
                     [scan_at(S, frame="laser"), tf_at(S, 0.0)])
    with open_range_log(path, fixed_frame="map") as log, \
            pytest.raises(InvalidInput, match=r"none\.mcap.*no usable message.*laser -> map"):
        list(log.records())


def test_scene_metadata_and_ground_truth_reach_the_report(tmp_path):
    scene = {"fixed_frame": "odom", "roi": "-1,-2,3,4", "dimension": "2"}
    path = write_log(tmp_path / "gt.mcap", [tf_at(0, 1.0, parent="odom"), scan_at(0)],
                     {"scan2cage.scene": scene},
                     [("ground_truth.geojson", b'{"type": "Polygon"}'),
                      ("generation.json", b"{}"), ("other.bin", b"x")])
    with open_range_log(path) as log:
        scans = list(log.records())
        report = log.report
    assert report.fixed_frame == "odom" and scans[0].origin.tolist() == [1.0, 0.0]
    assert report.scene.roi == (-1.0, -2.0, 3.0, 4.0) and report.scene.dimension == 2
    assert set(report.ground_truth) == {"ground_truth.geojson", "generation.json"}
    assert report.ground_truth["ground_truth.geojson"] == b'{"type": "Polygon"}'
    for roi in ("1,2,3", "0,0,0,1,1,1", "1,0,0,1", "a,b,c,d"):
        bad = write_log(tmp_path / "bad.mcap", [scan_at(0)],
                        {"scan2cage.scene": {**scene, "roi": roi}})
        with pytest.raises(InvalidInput, match="roi"):
            open_range_log(bad)


def test_dimension_comes_from_the_topics(tmp_path):
    cloud = ("/points", "sensor_msgs/msg/PointCloud2",
             xyz_cloud(0, "base", np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])), 0)
    path = write_log(tmp_path / "both.mcap", [tf_at(0, 0.0), scan_at(0), cloud])
    with pytest.raises(InvalidInput, match=r"2D sources.*3D sources"):
        open_range_log(path)
    with open_range_log(path, dimension=3) as log:
        (bundle,) = list(log.records())
        assert log.report.dimension == 3 and len(bundle.ranges) == 4
    with open_range_log(path, topics=["/scan"]) as log:
        assert log.report.dimension == 2 and len(list(log.records())) == 1
    with pytest.raises(InvalidInput, match="not LaserScan"):
        open_range_log(path, topics=["/tf"])
    only_tf = write_log(tmp_path / "tf.mcap", [tf_at(0, 0.0)])
    with pytest.raises(InvalidInput, match="no range data"):
        open_range_log(only_tf)


def test_depth_images_with_camera_info(tmp_path):
    k = np.array([[20.0, 0, 3.5], [0, 20.0, 2.5], [0, 0, 1]])
    depth = np.full((6, 8), 1500, "<u2")
    depth[0, 0] = 0

    def image(t, width):
        d = np.full((6, width), 1500, "<u2")
        return ("/cam/depth/image_raw", "sensor_msgs/msg/Image",
                {"header": header(t, "cam_optical"), "height": 6, "width": width,
                 "encoding": "16UC1", "step": 2 * width, "data": d.view(np.uint8)}, t)
    turn = Rotation.from_euler("xyz", [-np.pi / 2, 0, -np.pi / 2])  # optical → base axes
    writes = [("/tf_static", "tf2_msgs/msg/TFMessage",
               tf_message(transform("base", "cam_optical", 0, (0, 0, 1.0), turn)), 0),
              tf_at(0, 0.0), tf_at(2 * S, 0.0),
              ("/cam/depth/camera_info", "sensor_msgs/msg/CameraInfo",
               camera_info(0, "cam_optical", 8, 6, k), 0),
              image(S // 2, 8), image(S, 9)]
    path = write_log(tmp_path / "depth.mcap", writes)
    with open_range_log(path) as log:
        bundles = list(log.records())
        report = log.report
    assert report.dimension == 3 and len(bundles) == 1
    assert list(report.skipped) == ["/cam/depth/image_raw: Image in 'cam_optical' is #×# "
                                    "but its CameraInfo is #×#"]
    bundle = bundles[0]
    assert bundle.image_shape == (6, 8) and np.allclose(bundle.origin, [0, 0, 1.0])
    points = bundle.origin + bundle.directions * bundle.ranges[:, None]
    assert np.allclose(points[:, 0], 1.5)  # the optical z axis is the base x axis


def test_carmen_conversion_ingests_all_910_scans(tmp_path):
    src = REALDATA / "carmen" / "intel-corrected.log.gz"
    path = tmp_path / "intel.mcap"
    assert convert_carmen(src, path) == 910
    with gzip.open(src, "rt") as lines:
        flaser = [line.split() for line in lines if line.startswith("FLASER")]
    with open_range_log(path) as log:
        scans = list(log.records())
        report = log.report
    assert len(scans) == 910 and report.skipped == {} and report.fixed_frame == "map"
    for i in (0, 455, 909):
        words = flaser[i]
        x, y, theta = (float(w) for w in words[182:185])
        ranges = np.array([float(w) for w in words[2:182]])
        scan = scans[i]
        assert scan.origin == pytest.approx([x, y], abs=1e-9)
        # CARMEN's layout of 180 beams: -90° … +89° at 1°, counter-clockwise (float32 fields)
        beam = theta + np.radians(-90.0 + np.arange(180))
        assert np.allclose(scan.directions, np.stack([np.cos(beam), np.sin(beam)], 1), atol=1e-6)
        no_return = ranges >= 81.83
        assert np.array_equal(np.isposinf(scan.ranges), no_return)  # REP 117's no return
        assert np.allclose(scan.ranges[~no_return], ranges[~no_return], rtol=1e-6)
        assert scan.stamp_ns == round(float(words[188]) * 1e9)


def test_pcl_mug_conversion(tmp_path):
    path = tmp_path / "mug.mcap"
    scene = convert_mug(REALDATA / "pcl" / "table_scene_mug_stereo_textured.pcd", path)
    with open_range_log(path) as log:
        (bundle,) = list(log.records())
        report = log.report
    assert report.fixed_frame == "table" and report.scene.dimension == 3
    assert scene["support_plane_z"] == "0.0"
    roi = np.array(report.scene.roi)
    points = bundle.origin + bundle.directions * bundle.ranges[:, None]
    assert len(points) == 307200 - 97920  # the stereo cloud's points with depth
    assert bundle.origin[2] > 0.3  # the camera looks down on the table
    # The table top is z = 0 in the table frame: most points near the mug's foot lie on it.
    near = np.all(np.abs(points[:, :2] - (roi[:2] + roi[3:5]) / 2) < 0.3, axis=1)
    heights = points[near, 2]
    assert np.mean(np.abs(heights) < 0.01) > 0.5
    inside = np.all((points >= roi[:3]) & (points <= roi[3:]), axis=1)
    mug = points[inside & (points[:, 2] > 0.02)]
    assert len(mug) > 5000
    assert 0.08 < mug[:, 2].max() < 0.2  # a mug some 10 cm tall
    assert len(bundle.triangles) > 300_000


def test_fixed_frame_is_never_taken_from_a_frame_tf_has_not_seen(tmp_path):
    """A scan 3 s before the first TF must not make 'base' the fixed frame (identity poses)."""
    writes = [scan_at(0), tf_at(3 * S, 1.0), scan_at(3 * S), tf_at(4 * S, 2.0), scan_at(4 * S)]
    path = write_log(tmp_path / "late_tf.mcap", writes)
    with open_range_log(path) as log:
        scans = list(log.records())
        report = log.report
    assert report.fixed_frame == "map"
    assert [s.origin[0] for s in scans] == [1.0, 2.0]
    assert dict(report.skipped) == {"/scan: no transform base -> map": 1}
    # TF that never mentions the sensor frame: skipped, not posed at the origin.
    other = write_log(tmp_path / "other.mcap", [tf_at(0, 1.0, child="x"), scan_at(0),
                                                tf_at(2 * S, 1.0, child="x"), scan_at(2 * S)])
    with open_range_log(other) as log, pytest.raises(InvalidInput, match="not in the TF tree"):
        list(log.records())
    no_tf = write_log(tmp_path / "no_tf.mcap", [scan_at(0)])
    with open_range_log(no_tf) as log:
        assert len(list(log.records())) == 1 and log.report.fixed_frame == "base"
