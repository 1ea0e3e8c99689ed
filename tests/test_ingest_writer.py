"""The rosbag2-style writer: round trips of every message type and rosbag2's file layout."""

from __future__ import annotations

import re

import numpy as np
import pytest
from ingest_helpers import (
    REALDATA,
    camera_info,
    header,
    laserscan,
    tf_message,
    transform,
    xyz_cloud,
)
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from scan2cage.errors import InvalidInput
from scan2cage.ingest.schemas import MSG_DEFINITIONS, full_text
from scan2cage.ingest.writer import Ros2LogWriter

SEPARATOR = "\n" + "=" * 80 + "\n"


def read_all(path):
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        messages = [(c.topic, s.name, d) for s, c, _, d in reader.iter_decoded_messages()]
        return reader.get_header(), summary, messages, list(reader.iter_metadata()), \
            list(reader.iter_attachments())


def test_every_message_type_round_trips(tmp_path):
    path = tmp_path / "all.mcap"
    k = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    points = np.array([[1.0, 2.0, 3.0], [-1.5, 0.25, 8.0]])
    with Ros2LogWriter(path) as log:
        log.write("/scan", "sensor_msgs/msg/LaserScan",
                  laserscan(5, "laser", [1.0, np.inf, 2.5]), 5)
        log.write("/points", "sensor_msgs/msg/PointCloud2", xyz_cloud(6, "lidar", points), 6)
        log.write("/depth", "sensor_msgs/msg/Image", {
            "header": header(7, "cam"), "height": 1, "width": 2, "encoding": "16UC1",
            "step": 4, "data": np.array([1000, 2000], "<u2").view(np.uint8)}, 7)
        log.write("/jpeg", "sensor_msgs/msg/CompressedImage",
                  {"header": header(8, "cam"), "format": "jpeg", "data": b"\xff\xd8"}, 8)
        log.write("/info", "sensor_msgs/msg/CameraInfo",
                  camera_info(9, "cam", 640, 480, k, d=(0.1, -0.2, 0.0, 0.0, 0.01)), 9)
        log.write("/tf", "tf2_msgs/msg/TFMessage",
                  tf_message(transform("map", "base", 10, (1, 2, 3))), 10)
        log.add_attachment("ground_truth.ply", "application/octet-stream", b"ply\n")
        log.add_metadata("scan2cage.scene", {"fixed_frame": "map", "dimension": 3})
    head, summary, messages, metadata, attachments = read_all(path)
    assert head.profile == "ros2"
    decoded = {topic: (name, msg) for topic, name, msg in messages}
    name, scan = decoded["/scan"]
    assert name == "sensor_msgs/msg/LaserScan"
    assert scan.ranges[0] == 1.0 and np.isinf(scan.ranges[1]) and scan.header.frame_id == "laser"
    cloud = decoded["/points"][1]
    assert np.array_equal(np.frombuffer(cloud.data, "<f4").reshape(-1, 3), points)
    assert [f.name for f in cloud.fields] == ["x", "y", "z"]
    depth = decoded["/depth"][1]
    assert np.frombuffer(depth.data, "<u2").tolist() == [1000, 2000]
    assert decoded["/jpeg"][1].data == b"\xff\xd8"
    info = decoded["/info"][1]
    assert np.allclose(np.reshape(info.k, (3, 3)), k) and info.d[-1] == 0.01
    tf = decoded["/tf"][1].transforms[0]
    assert (tf.child_frame_id, tf.transform.translation.z, tf.transform.rotation.w) == \
        ("base", 3.0, 1.0)
    assert tf.header.stamp.nanosec == 10
    assert metadata[0].name == "scan2cage.scene"
    assert metadata[0].metadata == {"fixed_frame": "map", "dimension": "3"}
    assert (attachments[0].name, attachments[0].data) == ("ground_truth.ply", b"ply\n")
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)


def test_full_text_reproduces_rosbag2_layout():
    """rosbag2's own composed schema, cut at its delimiters and recomposed, comes out equal."""
    with open(REALDATA / "rosbag2" / "cdr_test_0.mcap", "rb") as stream:
        schemas = make_reader(stream).get_summary().schemas.values()
    arrays = next(s for s in schemas if s.name == "test_msgs/msg/Arrays").data.decode()
    parts = arrays.split(SEPARATOR)
    definitions = {"test_msgs/Arrays": parts[0]}
    for part in parts[1:]:
        name, text = part.split("\n", 1)
        definitions[name.removeprefix("MSG: ")] = text
    assert len(definitions) == 4
    assert full_text("test_msgs/msg/Arrays", definitions) == arrays


def test_written_schema_text_and_qos_follow_rosbag2(tmp_path):
    path = tmp_path / "tf.mcap"
    with Ros2LogWriter(path) as log:
        log.write("/tf_static", "tf2_msgs/msg/TFMessage",
                  tf_message(transform("a", "b", 0, (0, 0, 0))), 0)
        log.write("/scan", "sensor_msgs/msg/LaserScan", laserscan(0, "laser", [1.0]), 0)
    _, summary, *_ = read_all(path)
    schema = next(s for s in summary.schemas.values() if s.name == "tf2_msgs/msg/TFMessage")
    text = schema.data.decode()
    # Depth first, dependencies sorted, each one once.
    assert re.findall(r"MSG: (\S+)", text) == [
        "geometry_msgs/TransformStamped", "geometry_msgs/Transform", "geometry_msgs/Quaternion",
        "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]
    assert text.startswith(MSG_DEFINITIONS["tf2_msgs/TFMessage"] + SEPARATOR + "MSG: ")
    with open(REALDATA / "rosbag2" / "talker.mcap", "rb") as stream:
        reference = next(iter(make_reader(stream).get_summary().channels.values()))
    ref_qos = reference.metadata["offered_qos_profiles"]
    by_topic = {c.topic: c.metadata for c in summary.channels.values()}
    for topic, durability in (("/tf_static", "1"), ("/scan", "2")):
        qos = by_topic[topic]["offered_qos_profiles"]
        assert re.sub(r"\d+", "N", qos) == re.sub(r"\d+", "N", ref_qos)
        assert f"  durability: {durability}\n" in qos


def test_failed_writing_leaves_no_file(tmp_path):
    path = tmp_path / "broken.mcap"
    with pytest.raises(InvalidInput, match="no message definition"), Ros2LogWriter(path) as log:
        log.write("/scan", "sensor_msgs/msg/LaserScan", laserscan(0, "laser", [1.0]), 0)
        log.write("/odom", "nav_msgs/msg/Odometry", {}, 1)
    assert not path.exists() and not list(tmp_path.iterdir())


def test_topic_keeps_its_type(tmp_path):
    with pytest.raises(InvalidInput, match="already carries"), \
            Ros2LogWriter(tmp_path / "x.mcap") as log:
        log.write("/a", "sensor_msgs/msg/LaserScan", laserscan(0, "laser", [1.0]), 0)
        log.write("/a", "tf2_msgs/msg/TFMessage", tf_message(), 1)
