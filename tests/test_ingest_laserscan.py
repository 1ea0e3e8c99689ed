"""LaserScan → PlanarScan: invalid ranges, neighbours, poses, planarity; the CDR fast path."""

from __future__ import annotations

import struct
from types import SimpleNamespace as NS

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from scipy.spatial.transform import Rotation

from scan2cage.errors import UnsupportedMessage
from scan2cage.ingest.laserscan import check_angle_span, read_laserscan
from scan2cage.ingest.laserscan_cdr import decode_laserscan, is_standard_laserscan
from scan2cage.ingest.schemas import MSG_DEFINITIONS, full_text


def scan_msg(ranges, angle_min=0.0, increment=np.pi / 2, range_min=0.1, range_max=10.0,
             angle_max=None):
    """A LaserScan whose angle_max is its last beam's angle unless given."""
    if angle_max is None:
        angle_max = angle_min + increment * (max(len(ranges), 1) - 1)
    return NS(header=NS(stamp=NS(sec=3, nanosec=7), frame_id="laser"), angle_min=angle_min,
              angle_max=angle_max, angle_increment=increment, range_min=range_min,
              range_max=range_max, ranges=np.asarray(ranges, dtype=np.float32).tolist())


def pose(translation, rotation):
    m = np.eye(4)
    m[:3, :3] = rotation.as_matrix()
    m[:3, 3] = translation
    return m


def test_non_returns_are_inf_or_nan_and_break_neighbours():
    """REP 117: +inf (nothing within range_max) stays +inf; NaN, -inf, negative, < range_min,
    = range_max and > range_max are invalid readings, NaN."""
    ranges = [1.0, np.nan, 2.0, np.inf, -1.0, 0.05, 10.0, 10.5, 3.0, -np.inf]
    scan = read_laserscan(scan_msg(ranges, increment=0.1), np.eye(4), "/scan#4")
    got = scan.ranges
    assert np.isposinf(got[3]) and np.isnan(got[[1, 4, 5, 6, 7, 9]]).all()
    assert got[[0, 2, 8]] == pytest.approx([1.0, 2.0, 3.0])
    assert scan.neighbours.tolist() == [False] * 9
    assert scan.stamp_ns == 3_000_000_007 and scan.source == "/scan#4"
    assert scan.max_range == 10.0


def test_pose_rotates_and_moves_the_beams():
    yaw = 0.7
    scan = read_laserscan(scan_msg([1.0, 2.0], angle_min=0.2, increment=0.5),
                          pose((3.0, -1.0, 0.4), Rotation.from_euler("z", yaw)), "/scan#0")
    assert scan.origin.tolist() == [3.0, -1.0]
    assert scan.height == 0.4  # the plane the scan lies in: where planar answers are put
    angles = 0.2 + yaw + np.array([0.0, 0.5])
    assert np.allclose(scan.directions, np.c_[np.cos(angles), np.sin(angles)])
    assert np.allclose(scan.ranges, [1.0, 2.0])


def test_upside_down_laser_mirrors_the_angles():
    scan = read_laserscan(scan_msg([1.0, 1.0], angle_min=0.3, increment=0.4),
                          pose((0, 0, 0), Rotation.from_euler("x", np.pi)), "/scan#0")
    angles = -np.array([0.3, 0.7])
    assert np.allclose(scan.directions, np.c_[np.cos(angles), np.sin(angles)])


def test_small_tilt_projects_ranges_onto_the_plane():
    """Pitched by 0.005 rad: a beam along x at range r lands r·cos(0.005) away in the plane."""
    tilt = 0.005
    scan = read_laserscan(scan_msg([2.0, 2.0], angle_min=0.0, increment=np.pi / 2),
                          pose((0, 0, 0), Rotation.from_euler("y", tilt)), "/scan#0")
    assert scan.ranges[0] == pytest.approx(2.0 * np.cos(tilt), rel=1e-12)
    assert scan.ranges[1] == pytest.approx(2.0, rel=1e-12)  # the beam along the pitch axis
    assert np.allclose(np.linalg.norm(scan.directions, axis=1), 1.0)


def test_tilted_scan_plane_is_unsupported():
    with pytest.raises(UnsupportedMessage, match="tilted"):
        read_laserscan(scan_msg([1.0]), pose((0, 0, 0), Rotation.from_euler("x", 0.2)),
                       "/scan#0")


def test_empty_scan_and_zero_increment_are_unsupported():
    with pytest.raises(UnsupportedMessage, match="no beams"):
        read_laserscan(scan_msg([]), np.eye(4), "/scan#0")
    with pytest.raises(UnsupportedMessage, match="increment"):
        read_laserscan(scan_msg([1.0, 2.0], increment=0.0), np.eye(4), "/scan#0")


def test_fast_cdr_decoder_matches_the_generic_one():
    name = "sensor_msgs/msg/LaserScan"
    text = full_text(name)
    encode, decode = serialize_dynamic(name, text)[name], generate_dynamic(name, text)[name]
    rng = np.random.default_rng(0)
    for frame in ("", "l", "la", "las", "laser_frame"):  # every string padding
        message = {"header": {"stamp": {"sec": -5, "nanosec": 999_999_999}, "frame_id": frame},
                   "angle_min": -1.5, "angle_max": 1.5, "angle_increment": 0.01,
                   "time_increment": 1e-5, "scan_time": 0.1, "range_min": 0.02,
                   "range_max": 25.0, "ranges": rng.normal(size=301).astype(np.float32).tolist(),
                   "intensities": rng.normal(size=frame.count("a")).tolist()}
        data = encode(message)
        fast, slow = decode_laserscan(data), decode(data)
        assert fast.header.frame_id == slow.header.frame_id == frame
        assert (fast.header.stamp.sec, fast.header.stamp.nanosec) == (-5, 999_999_999)
        for key in ("angle_min", "angle_max", "angle_increment", "time_increment",
                    "scan_time", "range_min", "range_max"):
            assert getattr(fast, key) == getattr(slow, key)
        assert fast.ranges.tolist() == slow.ranges
        assert fast.intensities.tolist() == slow.intensities


def test_fast_cdr_decoder_reads_big_endian_and_checks_the_schema():
    data = (b"\x00\x00\x00\x00" + struct.pack(">iII", 7, 8, 3) + b"ab\x00\x00"
            + struct.pack(">7f", *range(7)) + struct.pack(">I2f", 2, 1.5, 2.5)
            + struct.pack(">I", 0))
    scan = decode_laserscan(data)
    assert (scan.header.frame_id, scan.range_max, scan.ranges.tolist()) == ("ab", 6.0, [1.5, 2.5])
    assert is_standard_laserscan(full_text("sensor_msgs/msg/LaserScan"))
    plain = "\n".join(line.split("#")[0].strip() for line in
                      MSG_DEFINITIONS["sensor_msgs/LaserScan"].splitlines())
    assert is_standard_laserscan("# another comment\n" + plain)
    assert not is_standard_laserscan(plain + "\nfloat32 extra\n")


def test_angle_span_allows_float32_rounding_and_no_beam_more_or_less():
    """Fields rounded to float32 (as every LaserScan stores them) agree; ±1 beam never does."""
    for n, lo, inc in ((1081, -0.75 * np.pi, np.radians(0.25)), (36000, -np.pi, np.radians(0.01)),
                       (2, 0.0, 0.1), (541, 0.4, -np.radians(0.5))):
        a_min, a_inc = np.float32(lo), np.float32(inc)
        a_max = np.float32(lo + inc * (n - 1))
        assert check_angle_span(n, float(a_min), float(a_max), float(a_inc)) is None
        for wrong in (n - 1, n + 1):
            assert "make" in check_angle_span(wrong, float(a_min), float(a_max), float(a_inc))
        # the end-exclusive layout (angle_max one increment past the last beam) is refused:
        # it cannot be told from a scan cropped by one beam
        past = float(np.float32(lo + inc * n))
        assert check_angle_span(n, float(a_min), past, float(a_inc)) is not None
    assert check_angle_span(1, 0.3, 0.3, 0.1) is None
    assert check_angle_span(3, 0.0, float("nan"), 0.1) is not None


@pytest.mark.parametrize("cut", ["front", "back", "pad"])
def test_cropped_or_padded_scan_is_refused_by_both_decoders(cut):
    """A scan whose ranges were cropped or padded (angles unchanged) is not read, whichever
    decoder (the CDR fast path or mcap_ros2's) produced the message."""
    name = "sensor_msgs/msg/LaserScan"
    text = full_text(name)
    encode, decode = serialize_dynamic(name, text)[name], generate_dynamic(name, text)[name]
    ranges = np.linspace(1.0, 2.0, 181).astype(np.float32)
    ranges = {"front": ranges[5:], "back": ranges[:-5],
              "pad": np.r_[ranges, np.ones(3, np.float32)]}[cut]
    data = encode({"header": {"frame_id": "laser"}, "angle_min": -np.pi / 2,
                   "angle_max": np.pi / 2, "angle_increment": np.pi / 180, "range_min": 0.05,
                   "range_max": 30.0, "ranges": ranges.tolist()})
    for message in (decode_laserscan(data), decode(data)):
        with pytest.raises(UnsupportedMessage, match=rf"/scan#2: LaserScan in 'laser' has "
                           rf"{len(ranges)} ranges, but .* make 181 beams"):
            read_laserscan(message, np.eye(4), "/scan#2")
