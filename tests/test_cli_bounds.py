"""The ``bounds`` command: a log to P⁻/P⁺ files that ``cage`` accepts as they are.

Checked against the log's own ground truth (its attachment), not against the
command's own output; bad input gives one line on stderr and no output folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from shapely.geometry import shape

from scan2cage.cli import main
from scan2cage.geometry.planar import read_polygon
from scan2cage.ingest.source import open_log

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"
STAR = SAMPLE / "star_ring6.mcap"
FINE = SAMPLE / "dumbbell_fine_ring12.mcap"  # precise enough for a non-empty P⁻


def _truth_and_assumptions(path: Path):
    with open_log(path) as log:
        att = {a.name: a.data for a in log.attachments()}
    doc = json.loads(att["ground_truth.geojson"])
    gen = json.loads(att["generation.json"])["assumptions"]
    return shape(doc.get("geometry", doc)), gen


def test_bounds_of_a_2d_log_contain_the_truth_and_feed_cage(tmp_path, capsys):
    truth, gen = _truth_and_assumptions(FINE)
    out = tmp_path / "b"
    flags = ["--range-noise", str(gen["range_noise_bound_m"] + gen["surface_tolerance_m"]),
             "--min-thickness", str(gen["min_wall_thickness_m"]),
             "--min-feature-radius", str(gen["min_feature_radius_m"]), "--voxel-size", "0.002"]
    assert main(["bounds", str(FINE), "-o", str(out), *flags]) == 0
    assert "2D bounds" in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} >= {"inner.geojson", "outer.geojson", "bounds.json",
                                              "bounds.png"}
    inner = read_polygon(out / "inner.geojson")
    outer = read_polygon(out / "outer.geojson")
    tol = gen["surface_tolerance_m"]
    assert inner.difference(truth.buffer(tol)).area < 1e-9 * truth.area
    assert truth.buffer(-tol).difference(outer).area < 1e-9 * truth.area
    doc = json.loads((out / "bounds.json").read_text())
    assert doc["assumptions"]["min_thickness"] == gen["min_wall_thickness_m"]
    assert 0 <= doc["unknown_fraction"] <= 1
    assert inner.area > 0.5 * truth.area
    assert main(["cage", "--inner", str(out / "inner.geojson"), "--outer",
                 str(out / "outer.geojson"), "--fingers", "2",
                 "--json", str(tmp_path / "c.json")]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["schema"] == "scan2cage.cage/1"


def _scene_entities(path: Path) -> dict[str, list]:
    """topic → the messages of scene.mcap, decoded with the protobuf schemas it carries."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            pool = descriptor_pool.DescriptorPool()
            for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            out.setdefault(channel.topic, []).append(cls.FromString(message.data))
    return out


def test_bounds_also_writes_a_scene_at_the_scan_planes_height(tmp_path):
    """scene.mcap beside the bounds: P⁺ as written, the unknown space P⁺ minus P⁻, the observed
    surface, the log's transforms — all at the laser's height in the fixed frame (0.2 m: the
    log's base_link → laser offset; its robot drives at z = 0)."""
    import numpy as np
    from shapely.geometry import Polygon

    from scan2cage.report.scene_mcap import (
        BOUNDS_TOPIC,
        SURFACE_TOPIC,
        TF_TOPIC,
        UNKNOWN_TOPIC,
    )

    out = tmp_path / "b"
    assert main(["bounds", str(STAR), "-o", str(out)]) == 0
    got = _scene_entities(out / "scene.mcap")
    assert set(got) == {BOUNDS_TOPIC, UNKNOWN_TOPIC, SURFACE_TOPIC, TF_TOPIC}
    frame = json.loads((out / "bounds.json").read_text())["fixed_frame"]
    bounds = {e.id: e for e in got[BOUNDS_TOPIC][0].entities}
    assert set(bounds) == {"P-", "P+"} and {e.frame_id for e in bounds.values()} == {frame}
    outer, inner = (shape(json.loads((out / f"{name}.geojson").read_text())["features"][0]
                          ["geometry"]) for name in ("outer", "inner"))  # P⁻ empty here
    drawn = [np.array([[q.x, q.y, q.z] for q in line.points]) for line in bounds["P+"].lines]
    rings = [np.asarray(r.coords) for p in getattr(outer, "geoms", [outer])
             for r in (p.exterior, *p.interiors)]
    assert len(drawn) == len(rings)
    for xyz, ring in zip(drawn, rings, strict=True):
        np.testing.assert_allclose(xyz[:, :2], ring, atol=1e-12)
        np.testing.assert_allclose(xyz[:, 2], 0.2, atol=1e-12)
    (unknown,) = got[UNKNOWN_TOPIC][0].entities
    tris = np.array([[q.x, q.y, q.z] for q in unknown.triangles[0].points]).reshape(-1, 3, 3)
    np.testing.assert_allclose(tris[:, :, 2], 0.2, atol=1e-12)
    area = sum(Polygon(t[:, :2]).area for t in tris)
    assert area == pytest.approx(outer.area - inner.area, rel=1e-9)  # inner ⊆ outer
    (surface,) = got[SURFACE_TOPIC][0].entities
    lines = json.loads((out / "surface.geojson").read_text())["features"]
    assert len(surface.lines[0].points) == 2 * sum(len(f["geometry"]["coordinates"]) - 1
                                                   for f in lines) > 0
    with open_log(STAR) as log:
        tf_count = sum(len(m.message.transforms) for m in log.messages(["/tf", "/tf_static"]))
    assert sum(len(m.transforms) for m in got[TF_TOPIC]) == tf_count == 7


def test_bounds_help_names_every_log_format(capsys):
    with pytest.raises(SystemExit):
        main(["bounds", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "the recording (.mcap)" not in text  # the help before .db3/.bag were read
    assert "rosbag2 (.db3" in text and "ROS 1 (.bag)" in text
    assert "scene.mcap" in text


@pytest.mark.parametrize("case", ["missing", "not_mcap", "empty_roi"])
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, capsys, case):
    log = {"missing": tmp_path / "nope.mcap", "not_mcap": tmp_path / "junk.mcap",
           "empty_roi": STAR}[case]
    if case == "not_mcap":
        log.write_bytes(b"this is not an MCAP file at all")
    extra = ["--roi", "5,5,6,6"] if case == "empty_roi" else []
    out = tmp_path / "out"
    assert main(["bounds", str(log), "-o", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scan2cage bounds: error:")
    assert str(log.name) in err[0] or case == "empty_roi"
    assert not out.exists()
    assert not any(p.name.startswith(".out") for p in tmp_path.iterdir())


def test_a_colour_only_log_goes_to_multi_view(tmp_path, capsys, monkeypatch):
    """The command routes a colour log to the multi-view path (stubbed: it takes ~30 s)."""
    import scan2cage.multiview.pipeline as mv

    def fake(log_path, **kwargs):
        raise mv.InvalidInput(f"{log_path}: multi-view reached")

    monkeypatch.setattr(mv, "multiview_bounds", fake)
    log = SAMPLE / "mug_colour_ring24_table.mcap"
    assert main(["bounds", str(log), "-o", str(tmp_path / "o")]) == 2
    assert "multi-view reached" in capsys.readouterr().err


def test_bounds_resolves_assumptions_as_run_does(tmp_path):
    """`bounds` used its own defaults and ignored the log's declared assumptions, so it gave
    other bounds than `run` on the same log (star_fine: P⁻ 0 m² against run's 0.0024 m²)."""
    log = SAMPLE / "star_fine_ring12.mcap"
    _, declared = _truth_and_assumptions(log)
    out = tmp_path / "b"
    assert main(["bounds", str(log), "-o", str(out)]) == 0
    doc = json.loads((out / "bounds.json").read_text())
    got = doc["assumptions"]
    assert got["range_noise"] == pytest.approx(declared["range_noise_bound_m"]
                                               + declared.get("surface_tolerance_m", 0.0))
    assert got["min_feature_radius"] == pytest.approx(declared["min_feature_radius_m"])
    assert doc["inner_area_m2"] > 0
    flagged = tmp_path / "f"
    assert main(["bounds", str(log), "-o", str(flagged), "--range-noise", "0.002"]) == 0
    assert json.loads((flagged / "bounds.json").read_text())["assumptions"]["range_noise"] \
        == 0.002  # a flag still wins over the log


def test_bounds_cuts_a_3d_log_at_its_declared_table_as_run_does(tmp_path):
    """`bounds` took no z-cut unless given one while `run` takes a synthetic log's declared
    table height, so the two wrote other 3D bounds for one log (the table in P⁺ or not)."""
    log = SAMPLE / "l_bracket_depth16_random5_posenoise.mcap"
    with open_log(log) as opened:
        table = json.loads({a.name: a.data for a in opened.attachments()}["generation.json"])[
            "support_plane_z_m"]
    assert main(["bounds", str(log), "-o", str(tmp_path / "b")]) == 0
    assert main(["run", str(log), "-o", str(tmp_path / "r"), "--no-audit"]) == 0
    alone = json.loads((tmp_path / "b" / "bounds.json").read_text())
    in_run = json.loads((tmp_path / "r" / "bounds" / "bounds.json").read_text())
    assert alone["z_cut_m"] == table == in_run["z_cut_m"]
    for key in ("outer_volume_m3", "inner_volume_m3", "grid_shape", "grid_origin_m"):
        assert alone[key] == in_run[key], key
    assert main(["bounds", str(log), "-o", str(tmp_path / "c"), "--z-cut", str(table - 0.05)]) \
        == 0  # a flag still wins: the table top back in P⁺
    lower = json.loads((tmp_path / "c" / "bounds.json").read_text())
    assert lower["z_cut_m"] == table - 0.05 and lower["outer_volume_m3"] > alone["outer_volume_m3"]
