"""The ``info`` command: checked against the mcap reader's own decoding of the same logs."""

from __future__ import annotations

import io
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import trimesh
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory as Ros1Factory
from mcap_ros2.decoder import DecoderFactory as Ros2Factory
from shapely.geometry import box, shape

from scan2cage.cli import main
from scan2cage.geometry.planar import read_polygon
from scan2cage.ingest.source import open_log
from scan2cage.ingest.tf import quaternion_matrix

ROOT = Path(__file__).resolve().parents[1]
STAR = ROOT / "datasets" / "sample" / "star_ring6.mcap"
TORUS = ROOT / "datasets" / "sample" / "torus_lidar3d_ring4_table.mcap"
REAL = ROOT / "datasets" / "realdata" / "pointcloudset" / "test.mcap"


def _info(capsys, path: Path, *flags: str) -> dict:
    assert main(["info", "--json", str(path), *flags]) == 0
    return json.loads(capsys.readouterr().out)


def _decoded(path: Path, topics: list[str]):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[Ros2Factory(), Ros1Factory()])
        yield from reader.iter_decoded_messages(topics=topics)


def test_topics_counts_and_tf_tree_match_the_mcap_reader(capsys):
    doc = _info(capsys, STAR)
    counts: Counter[str] = Counter()
    edges: Counter[tuple[str, str, bool]] = Counter()
    for _, channel, _, msg in _decoded(STAR, None):
        counts[channel.topic] += 1
        for t in getattr(msg, "transforms", ()):
            edges[(t.header.frame_id, t.child_frame_id, channel.topic == "/tf_static")] += 1
    assert {t: v["count"] for t, v in doc["topics"].items()} == dict(counts)
    assert doc["topics"]["/scan"]["type"] == "sensor_msgs/LaserScan"
    assert {(e["parent"], e["child"], e["static"]): e["samples"]
            for e in doc["tf"]["edges"]} == dict(edges)
    assert doc["tf"]["roots"] == ["world"]
    scans = [m for _, _, _, m in _decoded(STAR, ["/scan"])]
    assert doc["sensors"]["/scan"]["range_max_m"] == sorted({s.range_max for s in scans})
    assert doc["sensors"]["/scan"]["frames"] == sorted({s.header.frame_id for s in scans})
    times = [m.log_time for _, _, m, _ in _decoded(STAR, None)]
    assert (doc["time_span"]["start_ns"], doc["time_span"]["end_ns"]) == (min(times), max(times))


def test_2d_extent_hugs_the_truth_and_the_suggested_roi_bounds_it(tmp_path, capsys):
    """A ring of six views sees the star all round: the returns' box is the truth's box up to
    the noise; the suggested ROI then works for ``bounds`` and holds P⁺."""
    doc = _info(capsys, STAR)
    with open_log(STAR) as log:
        att = {a.name: a.data for a in log.attachments()}
    truth = json.loads(att["ground_truth.geojson"])
    gen = json.loads(att["generation.json"])["assumptions"]
    slack = gen["range_noise_bound_m"] + gen["surface_tolerance_m"]
    tx0, ty0, tx1, ty1 = shape(truth.get("geometry", truth)).bounds
    r = doc["returns"]
    assert r["dimension"] == 2 and r["fixed_frame"] == "world"
    (x0, y0), (x1, y1) = r["min"], r["max"]
    assert x0 >= tx0 - slack and y0 >= ty0 - slack and x1 <= tx1 + slack and y1 <= ty1 + slack
    assert max(x0 - tx0, y0 - ty0, tx1 - x1, ty1 - y1) < 0.01  # seen all round
    roi = r["suggested_roi"]
    assert roi[0] < x0 and roi[1] < y0 and roi[2] > x1 and roi[3] > y1
    assert 0 < r["suggested_neighbour_gap_m"] < 0.05  # a small object: a tight gap
    out = tmp_path / "b"
    assert main(["bounds", str(STAR), "-o", str(out), "--roi=" + ",".join(map(str, roi)),
                 "--neighbour-gap", str(r["suggested_neighbour_gap_m"])]) == 0
    outer = read_polygon(out / "outer.geojson")
    assert box(*roi).contains(outer)
    capsys.readouterr()


def test_3d_extent_of_a_real_ouster_cloud_equals_numpy_decoding(capsys):
    """The real Ouster recording: every non-zero point of the clouds, moved into the TF root
    by the static transform, decoded here with numpy from the raw fields."""
    doc = _info(capsys, REAL)
    r = doc["returns"]
    assert r["fixed_frame"] == "os1_sensor" and r["dimension"] == 3
    (tf,) = [m for _, _, _, m in _decoded(REAL, ["/tf_static"])]
    (edge,) = [t for t in tf.transforms if t.child_frame_id == "os1_lidar"]
    q, p = edge.transform.rotation, edge.transform.translation
    rot = quaternion_matrix((q.x, q.y, q.z, q.w))[:3, :3]
    points = []
    for _, _, _, cloud in _decoded(REAL, ["/os1_cloud_node/points"]):
        raw = np.frombuffer(cloud.data, dtype=np.uint8).reshape(-1, cloud.point_step)
        xyz = raw[:, :12].copy().view("<f4").astype(float)
        keep = np.isfinite(xyz).all(axis=1) & (xyz != 0).any(axis=1)
        points.append(xyz[keep] @ rot.T + (p.x, p.y, p.z))
    points = np.concatenate(points)
    assert r["count"] == len(points)
    np.testing.assert_allclose(r["min"], points.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(r["max"], points.max(axis=0), atol=1e-6)
    assert doc["frames"] == ["os1_imu", "os1_lidar", "os1_sensor"]
    # an outdoor scan's returns are far apart: a gap well above the tabletop default
    assert r["suggested_neighbour_gap_m"] > 0.1
    assert "range_limits" in doc["sensors"]["/os1_cloud_node/points"]


def test_3d_synthetic_log_text_output(capsys):
    assert main(["info", str(TORUS)]) == 0
    text = capsys.readouterr().out
    assert "/lidar/points  sensor_msgs/PointCloud2  [cdr]  4 messages" in text
    assert "world -> base_link  dynamic, 4 samples" in text
    assert "suggested --roi=" in text and "suggested --neighbour-gap=" in text


def test_a_log_without_range_data_still_gets_its_topics(tmp_path, capsys):
    from scan2cage.ingest.writer import Ros2LogWriter

    path = tmp_path / "tf_only.mcap"
    with Ros2LogWriter(path) as log:
        log.write("/tf", "tf2_msgs/msg/TFMessage", {"transforms": [
            {"header": {"frame_id": "map"}, "child_frame_id": "base",
             "transform": {"rotation": {"w": 1.0}}}]}, 5)
    doc = _info(capsys, path)
    assert doc["topics"]["/tf"]["count"] == 1
    assert doc["tf"]["edges"] == [{"parent": "map", "child": "base", "static": False,
                                   "samples": 1}]
    assert "no range data" in doc["returns"]["error"]


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    log = tmp_path / "junk.mcap"
    log.write_bytes(b"this is not an MCAP file at all")
    assert main(["info", str(log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scan2cage info: error:") and "junk.mcap" in err[0]


def test_a_truncated_log_gets_the_time_span_of_what_is_left(tmp_path, capsys):
    """No summary: the span comes from the messages read linearly up to the damage."""
    from scan2cage.ingest.writer import Ros2LogWriter

    path = tmp_path / "long.mcap"
    with Ros2LogWriter(path, chunk_size=2048) as log:
        for i in range(40):
            log.write("/scan", "sensor_msgs/msg/LaserScan",
                      {"header": {"frame_id": "laser"}, "angle_max": 0.1,
                       "angle_increment": 0.001, "range_max": 5.0, "ranges": [1.0] * 100},
                      1000 + 10 * i)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    doc = _info(capsys, cut)
    assert doc["damage"]
    with open_log(cut) as log:
        times = [m.log_time_ns for m in log.messages(["/scan"])]
    assert 0 < len(times) < 40
    assert (doc["time_span"]["start_ns"], doc["time_span"]["end_ns"]) == (1000, max(times))
    assert doc["topics"]["/scan"]["count"] == len(times)


def test_an_unlimited_laser_range_is_strict_json(tmp_path, capsys):
    from scan2cage.ingest.writer import Ros2LogWriter

    path = tmp_path / "inf.mcap"
    with Ros2LogWriter(path) as log:
        log.write("/scan", "sensor_msgs/msg/LaserScan",
                  {"header": {"frame_id": "laser"}, "angle_max": 0.1, "angle_increment": 0.1,
                   "range_max": float("inf"), "ranges": [1.0, 1.0]}, 0)
    assert main(["info", "--json", str(path)]) == 0
    text = capsys.readouterr().out
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert doc["sensors"]["/scan"]["range_max_m"] == [None]
    assert main(["info", str(path)]) == 0
    assert "range 0 .. inf m" in capsys.readouterr().out


def test_the_object_on_a_synthetic_table_is_found(capsys):
    """The depth mug stands on a table: one object, on the declared table top, whose
    suggested ROI holds the true mug."""
    log = TORUS.parent / "mug_depth16_ring6_table.mcap"
    with open_log(log) as src:
        att = {a.name: a.data for a in src.attachments()}
    gen = json.loads(att["generation.json"])
    mesh = trimesh.load(io.BytesIO(att["ground_truth.ply"]), file_type="ply")
    assert main(["info", str(log), "--json"]) == 0
    found = json.loads(capsys.readouterr().out)["returns"]["scene_objects"]
    assert found["plane_z_m"] == pytest.approx(gen["support_plane_z_m"], abs=0.003)
    (mug,) = found["objects"]
    lo, hi = np.array(mug["roi"][:3]), np.array(mug["roi"][3:])
    above = mesh.vertices[mesh.vertices[:, 2] > found["z_cut_m"]]
    assert np.all((above >= lo) & (above <= hi))


def test_rays_without_a_return_are_counted_as_rep_117_reads_them(capsys):
    """+inf readings (nothing within range_max) and invalid ones (NaN, -inf, out of
    [range_min, range_max)) counted apart, against the mcap reader's own decoding: they
    decide whether --no-return-is-free carves anything."""
    doc = _info(capsys, STAR)
    beyond = invalid = 0
    for _, _, _, msg in _decoded(STAR, ["/scan"]):
        r = np.asarray(msg.ranges, dtype=float)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r >= msg.range_min) & (r < msg.range_max)
        beyond += int(np.isposinf(r).sum())
        invalid += int((~valid & ~np.isposinf(r)).sum())
    assert beyond > 0 and invalid > 0  # the synthetic laser writes both
    assert doc["returns"]["no_return_within_range"] == beyond
    assert doc["returns"]["invalid_readings"] == invalid
    assert main(["info", str(STAR)]) == 0
    assert f"rays without a return: {beyond} with none within range" in capsys.readouterr().out
