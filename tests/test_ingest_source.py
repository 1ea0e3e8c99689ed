"""Reading MCAP logs: real rosbag2 and ROS 1 files, damaged files, unknown schemas, memory."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from ingest_helpers import REALDATA, laserscan, tf_message, transform
from mcap.writer import Writer

from scan2cage.errors import InvalidInput
from scan2cage.ingest.loader import open_range_log
from scan2cage.ingest.source import open_log
from scan2cage.ingest.writer import Ros2LogWriter


def test_rosbag2_files():
    with open_log(REALDATA / "rosbag2" / "talker.mcap") as log:
        assert log.profile == "ros2"
        channel = log.channels["/topic"]
        assert (channel.schema_name, channel.message_encoding, channel.message_count) == \
            ("std_msgs/String", "cdr", 10)
        messages = list(log.messages(["/topic"]))
        assert [m.message.data for m in messages] == [f"Hello, world! {i}" for i in range(10)]
        assert [m.source for m in messages[:2]] == ["/topic#0", "/topic#1"]
        times = [m.log_time_ns for m in messages]
        assert times == sorted(times) and times[0] == 1585866235112609068
        assert log.topics_of_type("rcl_interfaces/msg/Log") == ["/rosout"]
    with open_log(REALDATA / "rosbag2" / "cdr_test_0.mcap") as log:
        assert {t: c.message_count for t, c in log.channels.items()} == \
            {"/test_topic": 3, "/array_topic": 4}
        messages = list(log.messages(["/test_topic", "/array_topic"]))
        assert len(messages) == 7 and log.skipped == {}
        assert {m.message.int32_value for m in messages if m.topic == "/test_topic"} == {123}
        assert log.metadata() == {} and log.attachments() == []


def test_ros1_pointcloudset_log_with_its_tf():
    with open_log(REALDATA / "pointcloudset" / "test.mcap") as log:
        assert log.profile == "ros1"
        assert log.channels["/os1_cloud_node/points"].schema_name == "sensor_msgs/PointCloud2"
        static = next(iter(log.messages(["/tf_static"]))).message
        lidar = next(t for t in static.transforms if t.child_frame_id == "os1_lidar")
        assert lidar.header.frame_id == "os1_sensor"
        assert (lidar.transform.translation.z, lidar.transform.rotation.z) == (0.03618, 1.0)
        raw = next(iter(log.messages(["/os1_cloud_node/points"]))).message
    xyz = np.frombuffer(raw.data, np.uint8).reshape(-1, 48)[:, :12].copy().view("<f4")
    returns = xyz[np.any(xyz != 0, axis=1)].astype(float)
    with open_range_log(REALDATA / "pointcloudset" / "test.mcap") as log:
        bundles = list(log.records())
        report = log.report
    assert report.fixed_frame == "os1_sensor" and report.dimension == 3
    assert dict(report.used) == {"/os1_cloud_node/points": 2}
    assert "/img_node/range_image" in report.ignored_topics
    first = bundles[0]
    assert np.allclose(first.origin, [0, 0, 0.03618])
    # os1_lidar is turned 180° about z in os1_sensor: x and y flip sign.
    points = first.origin + first.directions * first.ranges[:, None]
    assert np.allclose(points, returns * [-1, -1, 1] + [0, 0, 0.03618], atol=1e-9)


def long_log(path, scans, chunk_size=64 * 1024, beams=720):
    ranges = np.linspace(1.0, 5.0, beams)
    with Ros2LogWriter(path, chunk_size=chunk_size) as log:
        log.write("/tf_static", "tf2_msgs/msg/TFMessage",
                  tf_message(transform("base", "laser", 0, (0.1, 0, 0.2))), 0)
        for i in range(scans):
            t = i * 50_000_000
            log.write("/tf", "tf2_msgs/msg/TFMessage",
                      tf_message(transform("map", "base", t, (0.01 * i, 0, 0))), t)
            log.write("/scan", "sensor_msgs/msg/LaserScan",
                      laserscan(t, "laser", ranges, increment=np.pi / beams), t)


def test_truncated_log_yields_the_messages_before_the_damage(tmp_path):
    path = tmp_path / "long.mcap"
    long_log(path, 200, chunk_size=16 * 1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with open_log(cut) as log:
        assert "damaged at byte" in log.damage
        scans = list(log.messages(["/scan"]))
    assert 20 < len(scans) < 200
    assert [m.index for m in scans] == list(range(len(scans)))
    with open_range_log(cut) as log:
        used = sum(1 for _ in log.records())
        assert log.report.damage and "damaged" in log.report.damage
    assert used == len(scans)
    for size in (20, 3):
        cut.write_bytes(data[:size])
        with pytest.raises(InvalidInput, match=r"cut\.mcap"):
            open_log(cut)
    cut.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(InvalidInput, match=r"cut\.mcap.*not a readable MCAP"):
        open_log(cut)


def test_corrupt_chunk_is_an_invalid_input(tmp_path):
    path = tmp_path / "long.mcap"
    long_log(path, 50, chunk_size=16 * 1024)
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside a compressed chunk; the summary stays intact
    path.write_bytes(bytes(data))
    with open_log(path) as log, pytest.raises(InvalidInput, match=r"long\.mcap.*reading messages"):
        list(log.messages(["/scan"]))


def test_unknown_and_unparsable_schemas_are_counted_skips(tmp_path):
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        json_schema = writer.register_schema("foo/Bar", "jsonschema", b"{}")
        json_channel = writer.register_channel("/json", "json", json_schema)
        bad_schema = writer.register_schema("foo/msg/Baz", "ros2msg", b"not_a_type x[[\n")
        bad_channel = writer.register_channel("/bad", "cdr", bad_schema)
        for i in range(3):
            writer.add_message(json_channel, i, b"{}", i)
            writer.add_message(bad_channel, i, b"\x00\x01\x00\x00", i)
        writer.finish()
    with open_log(path) as log:
        assert log.channels["/json"].schema_name == "foo/Bar"
        assert list(log.messages(["/json", "/bad"])) == []
        assert log.skipped == {
            "/json: no decoder for schema foo/Bar (jsonschema / json)": 3,
            next(r for r in log.skipped if r.startswith("/bad: schema foo/msg/Baz cannot be")): 3,
        }
        with pytest.raises(InvalidInput, match="no topic"):
            list(log.messages(["/nope"]))


def _peak_while_streaming(path):
    tracemalloc.start()
    with open_range_log(path) as log:
        count = sum(1 for _ in log.records())
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return count, peak


def test_memory_stays_flat_in_the_log_length(tmp_path):
    short, long = tmp_path / "short.mcap", tmp_path / "long.mcap"
    long_log(short, 150, beams=360)
    long_log(long, 1500, beams=360)
    assert long.stat().st_size > 5 * short.stat().st_size
    n_short, peak_short = _peak_while_streaming(short)
    n_long, peak_long = _peak_while_streaming(long)
    assert (n_short, n_long) == (150, 1500)
    # Ten times the scans: the peak grows by far less than the log (chunk-sized buffers only).
    assert peak_long < 1.5 * peak_short + 2_000_000, (peak_short, peak_long)
