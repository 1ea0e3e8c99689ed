"""``scan2cage run``: one log end to end, checked against its ground truth independently.

The truth is read from the log with the plain mcap reader and caged here with
the exact-shape solver; the run's own audit must agree, and on the 2D sample
set it must pass for every log.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import shapely
from app_helpers import (
    FAST,
    SAMPLE,
    SAMPLE_2D,
    local_refs,
    with_false_truth,
    write_dumbbell_log,
    write_truncated_log,
)
from shapely.geometry import shape
from synthetic_helpers import read_log

from scan2cage.api import cage, family_from_polygons
from scan2cage.app.batch import run_batch
from scan2cage.app.config import _PLANAR_CELL_PER_RHO, settings_from
from scan2cage.cli import main
from scan2cage.output import load_cagemap
from scan2cage.report.htmlpage import fmt

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dumbbell_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run")
    log = write_dumbbell_log(folder / "dumbbell.mcap")
    out = folder / "out"
    code = main(["run", str(log), "-o", str(out), "--fingers", "2"])
    return log, out, code, json.loads((out / "result.json").read_text())


def test_run_cages_the_neck_and_every_claim_holds_for_the_true_shape(dumbbell_run):
    log, out, code, doc = dumbbell_run
    assert code == 0 and doc["status"] == "ok"
    assert doc["caging_space"] == {"path": "plane", "dimension": 2,
                                   "z_m": pytest.approx(0.2, abs=1e-12),  # the laser's height
                                   "z_source": "the scans' origins' z in the fixed frame"}
    sets = doc["cage"]["caging_sets"]
    assert len(sets) >= 1
    truth_doc = json.loads(read_log(log).attachments["ground_truth.geojson"][1])
    truth = shape(truth_doc.get("geometry", truth_doc))
    r = doc["finger_radius"]["value_m"]
    assert r == 0.01 and doc["finger_radius"]["source"] == "default"
    # the claims are about finger centres: check them on truth ⊕ B(r) (GEOS, 64 segments
    # per quarter circle: within 1e-4·r of the exact dilation)
    exact = cage(family_from_polygons(truth.buffer(r, quad_segs=64)), 2)
    family_map = load_cagemap(out / "cagemap.npz")
    best_true = max(s.max_dispersion for s in exact.caging_sets)
    for s in sets:
        rep = s["representative"]
        # two fingers pinching the bar from both sides, between the heads
        (x0, y0), (x1, y1) = rep
        assert y0 * y1 < 0 and abs(x0) < 0.06 and abs(x1) < 0.06
        assert shapely.distance(truth, shapely.points(rep)).min() >= r * (1 - 1e-6)
        q = exact.query(rep)
        assert q.caging and q.max_dispersion >= s["max_dispersion"] - 1e-9  # Lemma 1
        # the representative touches P⁺ (the map calls that invalid); a little further out
        # it is in its set
        off = [[x0, 1.05 * y0], [x1, 1.05 * y1]]
        assert family_map.query(off).caging_set == s["id"]
        assert s["max_dispersion"] <= best_true + 1e-9
    audit = doc["audit"]
    assert audit["passed"] and audit["formations_checked"] > len(sets)
    assert audit["true_sets_found"] >= 1
    assert all(0 < v <= 1 for v in audit["margin_kept"].values())


def test_each_formation_is_in_result_json_and_scene_mcap_in_the_fixed_frame(dumbbell_run):
    """What a grasp executive reads: result.json's formation of each caging set — the inside
    formation in metres, at the laser plane's height, which the saved map places in its set
    — and the same poses as a ROS 2 PoseArray in scene.mcap (decoded by mcap-ros2-support),
    with the clearance recomputed from family_outer.geojson."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from scan2cage.report.scene_mcap import formation_topics

    _, out, _, doc = dumbbell_run
    frame = doc["fixed_frame"]
    family_map = load_cagemap(out / "cagemap.npz")
    outer = shape(json.loads((out / "family_outer.geojson").read_text())["features"][0]
                  ["geometry"])
    with open(out / "scene.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = [c.topic for c in summary.channels.values()
                  if summary.schemas[c.schema_id].name == "geometry_msgs/msg/PoseArray"]
        arrays = {c.topic: (m, c.metadata)
                  for _, c, _, m in reader.iter_decoded_messages(topics=topics)}
    sent = [s for s in doc["cage"]["caging_sets"] if s["formation"] is not None]
    assert sent and {formation_topics(s["id"])[1] for s in sent} == set(arrays)
    for s in doc["cage"]["caging_sets"]:
        assert (s["formation"] is None) == (s["inside_formation"] is None)
    for s in sent:
        f = s["formation"]
        xyz = np.asarray(f["positions_m"])
        assert f["frame_id"] == frame and xyz.shape == (2, 3)
        np.testing.assert_allclose(xyz[:, 2], 0.2, atol=1e-12)
        q = family_map.query(xyz[:, :2])
        assert q.caging and q.caging_set == s["id"]
        assert f["clearance_m"] == pytest.approx(
            shapely.distance(outer, shapely.points(xyz[:, :2])).min(), rel=1e-9)
        assert f["clearance_m"] > 0 and f["max_opening_m"] == s["max_opening"]
        msg, meta = arrays[formation_topics(s["id"])[1]]
        assert msg.header.frame_id == frame
        np.testing.assert_array_equal(
            [[p.position.x, p.position.y, p.position.z] for p in msg.poses], xyz)
        assert json.loads(meta["clearance_m"]) == f["clearance_m"]


def test_every_parameter_and_assumption_says_where_it_came_from(dumbbell_run):
    _, _, _, doc = dumbbell_run
    assert doc["parameters"]["fingers"] == {"value": 2, "source": "flag"}
    assert doc["parameters"]["ceiling"]["source"] == "default"
    a = doc["assumptions"]
    assert a["range_noise"]["source"].startswith("log (generation.json range_noise_bound_m")
    assert a["min_feature_radius"] == {"value": 0.012, "source":
                                       "log (generation.json min_feature_radius_m)"}
    assert a["voxel_size"]["source"].startswith("derived")
    assert math.isclose(a["voxel_size"]["value"], _PLANAR_CELL_PER_RHO * 0.012)
    assert set(doc["fingerprint"]) == {"input_sha256", "settings_sha256", "scan2cage_version",
                                       "digest"}
    assert set(doc["timings_s"]) >= {"ingest", "bounds", "simplify", "cage", "cage_inner",
                                     "audit", "figures", "report"}


def test_the_object_page_links_only_to_files_that_exist(dumbbell_run):
    _, out, _, _ = dumbbell_run
    page = (out / "report.html").read_text()
    refs = local_refs(page)
    assert {"family.png", "caging_sets.png", "inner_caging_sets.png",
            "truth_caging_sets.png", "cagemap.npz", "result.json"} <= set(refs)
    for ref in refs:
        assert (out / ref).is_file(), ref
    for section in ("Observed points and bounds", "Caging sets", "P⁻ alone", "Soundness audit",
                    "Assumptions the bounds rest on", "Timings per stage", "Warnings"):
        assert section in page
    assert "http://" not in page and "https://" not in page  # nothing from elsewhere


def test_the_saved_cage_map_answers_queries(dumbbell_run, capsys):
    _, out, _, doc = dumbbell_run
    rep = doc["cage"]["caging_sets"][0]["representative"]
    capsys.readouterr()
    assert main(["query", str(out / "cagemap.npz"),
                 "--formation", " ".join(f"{x},{1.05 * y}" for x, y in rep)]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["caging"] and answer["caging_set"] == 0


def test_a_log_whose_object_is_smaller_than_it_says_fails_the_audit_loudly(dumbbell_run,
                                                                          tmp_path, capsys):
    """The same scans, but the attached 'truth' is the dumbbell shrunk to 85 %: the family's
    claims (made for the scanned, bigger object) no longer hold for it."""
    log, _, _, _ = dumbbell_run
    liar = with_false_truth(log, tmp_path / "liar.mcap", 0.85)
    out = tmp_path / "liar"
    code = main(["run", str(liar), "-o", str(out), "--fingers", "2"])
    err = capsys.readouterr().err
    doc = json.loads((out / "result.json").read_text())
    assert code == 3 and doc["status"] == "audit_failed"
    assert "SOUNDNESS AUDIT FAILED" in err
    audit = doc["audit"]
    assert audit["failures"], "the pinch formations must be found broken"
    assert audit["containment"]["carved"]["inner_outside_truth"] > \
        audit["bounds_tolerance"]
    assert "SOUNDNESS AUDIT FAILED" in (out / "report.html").read_text()


def test_a_damaged_log_gives_exit_2_and_a_failure_page(tmp_path, capsys):
    log = write_truncated_log(SAMPLE / "star_ring6.mcap", tmp_path / "cut.mcap")
    out = tmp_path / "cut"
    assert main(["run", str(log), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("scan2cage run: error: ") and "cut.mcap" in err
    doc = json.loads((out / "result.json").read_text())
    assert doc["status"] == "failed" and doc["error"]["type"] == "InvalidInput"
    assert doc["error"]["message"] in (out / "report.html").read_text()
    assert not list(tmp_path.glob(".cut.tmp-*"))  # no temporary folder left behind


def test_ctrl_c_leaves_no_result_and_no_temporary_folder(dumbbell_run, tmp_path):
    log, _, _, _ = dumbbell_run
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "scan2cage", "run", str(log), "-o", str(out)],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".out.tmp-*")) and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.5)  # into the pipeline's stages
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


@pytest.fixture(scope="module")
def sample_2d(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sample2d")
    for name in SAMPLE_2D:
        shutil.copy(SAMPLE / f"{name}.mcap", folder)
    out = folder / "out"
    summary = run_batch(folder, out, settings_from({**FAST, "fingers": 2}), jobs=2)
    return {r["object"]: r for r in summary.rows}, out


@pytest.mark.parametrize("name", SAMPLE_2D)
def test_the_audit_passes_on_every_2d_sample_log(sample_2d, name):
    rows, out = sample_2d
    doc = json.loads((out / "objects" / name / "result.json").read_text())
    # "no claim" when the family has no caging set: then only the bounds were checked
    assert rows[name]["audit"] == ("pass" if doc["cage"]["count"] else "no claim"), \
        rows[name]["note"]
    assert doc["status"] == "ok"
    assert doc["audit"]["bounds_contain_truth"]
    assert doc["audit"]["formations_checked"] >= doc["cage"]["count"]


def test_the_fine_sample_scan_cages_the_family_and_finds_the_true_cage(sample_2d):
    """The precise, dense scan closes P⁻ around the neck: the family is caged, every claim
    holds for the true shape, and the true caging set is found (the coarse scans' fragmented
    P⁻ cages nothing, which is sound but shows why the fine log is in the sample)."""
    _, out = sample_2d
    doc = json.loads((out / "objects" / "dumbbell_fine_ring12" / "result.json").read_text())
    assert doc["cage"]["count"] >= 1 and doc["cage"]["best_margin"] > 0
    assert doc["cage_inner"]["count"] >= doc["cage"]["count"]
    assert doc["audit"]["passed"] and doc["audit"]["true_sets_found"] >= 1


def test_a_ceiling_that_prunes_vertices_is_a_warning(dumbbell_run, tmp_path, capsys):
    log, _, _, doc = dumbbell_run
    capsys.readouterr()
    best = doc["cage"]["best_margin"] + max(s["min_dispersion"]
                                            for s in doc["cage"]["caging_sets"])
    out = tmp_path / "capped"
    assert main(["run", str(log), "-o", str(out), "--fingers", "2", "--no-audit",
                 "--ceiling", str(best / 4)]) == 0
    capped = json.loads((out / "result.json").read_text())
    pruned = capped["cage"]["stats"]["pruned"]["vertices"]["ceiling"]
    assert pruned > 0
    assert any(f"{pruned} of" in w["message"] and "ceiling" in w["message"]
               for w in capped["warnings"])
    printed = capsys.readouterr()  # warnings go to stderr, the results to stdout
    assert "warning (cage)" in printed.err and "warning" not in printed.out


def test_the_object_page_states_what_each_assumption_means(dumbbell_run):
    from scan2cage.perception.assumptions import MEANINGS

    _, out, _, doc = dumbbell_run
    page = (out / "report.html").read_text()
    for name in doc["assumptions"]:
        assert MEANINGS[name] in page, name


def test_a_3d_log_caged_in_3d_is_audited_against_its_true_solid(tmp_path):
    """The torus sample takes the 3D path (CoACD pieces, 3D cells): its bounds and its claims
    are audited against the attached true mesh, in m³."""
    out = tmp_path / "torus"
    assert main(["run", str(SAMPLE / "torus_lidar3d_ring4_table.mcap"), "-o", str(out),
                 "--finger-radius", "0", "--space", "3d"]) == 0  # auto: the slice (0 sets)
    doc = json.loads((out / "result.json").read_text())
    assert doc["caging_space"]["path"] == "3d"
    audit = doc["audit"]
    assert audit["units"] == "m³" and audit["passed"] and audit["bounds_contain_truth"]
    assert set(audit["containment"]) == {"carved", "simplified"}
    assert audit["true_stats"]["samples_inside"] > 0  # the samples do reach the solid
    page = (out / "report.html").read_text()
    assert "m³" in page
    # the simplification's cost is on the page, the gap between P⁻ pieces beside the volume
    inner = doc["family"]["notes"]["inner"]
    assert inner["largest_gap"] == 0.0
    assert (f"{fmt(100 * inner['fraction_lost'])} % of its volume given up, largest gap "
            f"between neighbouring P⁻ pieces inside the mesh 0 m") in page
