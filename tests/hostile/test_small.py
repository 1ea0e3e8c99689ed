"""Smaller hostile cases: negative ROI values, the user's umask, warnings without noise,
``report`` pointed at a ``run`` output."""

from __future__ import annotations

import json
import os
import stat
import warnings
from pathlib import Path

import pytest

import scan2cage.bounds_any
from scan2cage.cli import main
from scan2cage.errors import InvalidInput
from scan2cage.output import MARKER

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample"
STAR = SAMPLE / "star_ring6.mcap"
SQUARE = '{"type": "Polygon", "coordinates": [[[0, 0], [3, 0], [3, 1], [0, 1], [0, 0]]]}'


@pytest.mark.parametrize("command", ["bounds", "run"])
def test_a_roi_starting_with_a_minus_sign_is_accepted(tmp_path, capsys, monkeypatch, command):
    seen = []

    def record(log, frame, roi, *args, **kwargs):
        seen.append(roi)
        raise InvalidInput("stop here")

    monkeypatch.setattr(scan2cage.bounds_any, "bounds_from_log", record)
    code = main([command, str(STAR), "-o", str(tmp_path / "o"), "--roi", "-0.2,-0.25,0.2,0.3"])
    if command == "bounds":
        assert code == 2 and seen == [(-0.2, -0.25, 0.2, 0.3)]
    else:  # run resolves the ROI into its settings
        doc = json.loads((tmp_path / "o" / "result.json").read_text())
        assert doc["settings"]["roi"]["value"] == [-0.2, -0.25, 0.2, 0.3]
    assert "expected one argument" not in capsys.readouterr().err


def test_a_formation_starting_with_a_minus_sign_is_accepted(tmp_path, capsys):
    inner = tmp_path / "in.geojson"
    inner.write_text(SQUARE)
    assert main(["cage", "--inner", str(inner), "--fingers", "2",
                 "--save", str(tmp_path / "m.npz")]) == 0
    capsys.readouterr()
    assert main(["query", str(tmp_path / "m.npz"), "--formation", "-1,0.5 4,0.5"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["dispersion"] == pytest.approx(25.0) and answer["caging"] is False


def test_outputs_follow_the_users_umask(tmp_path, capsys):
    inner = tmp_path / "in.geojson"
    inner.write_text(SQUARE)
    old = os.umask(0o022)
    try:
        assert main(["cage", "--inner", str(inner), "--fingers", "2", "--json",
                     str(tmp_path / "r.json"), "--save", str(tmp_path / "m.npz")]) == 0
        assert main(["bounds", str(STAR), "-o", str(tmp_path / "b")]) == 0
    finally:
        os.umask(old)
    for path, mode in ((tmp_path / "r.json", 0o644), (tmp_path / "m.npz", 0o644),
                       (tmp_path / "b", 0o755), (tmp_path / "b" / "bounds.json", 0o644)):
        assert stat.S_IMODE(path.stat().st_mode) == mode, path


def test_nan_coordinates_are_one_line_without_a_runtime_warning(tmp_path, capsys):
    bad = tmp_path / "nan.geojson"
    bad.write_text('{"type": "Polygon", "coordinates": [[[0, 0], [1, NaN], [1, 1], [0, 0]]]}')
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning now escapes as an exception
        assert main(["cage", "--inner", str(bad), "--fingers", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nan.geojson: polygon has non-finite coordinates" in err[0]


def test_report_on_a_run_output_says_what_it_expects(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "result.json").write_text(json.dumps({"schema": "scan2cage.result/1"}))
    (out / MARKER).write_text("run\n")
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the output of 'scan2cage run', whose page is" in err
    assert str(out / "report.html") in err and "'batch' output" in err


@pytest.mark.parametrize("text, message", [
    ('fingers = "x"', "fingers must be a whole number of at least 2, got 'x'"),
    ("roi = 5", "roi must be a list of 4 (2D) or 6 (3D) numbers"),
    ('z_cut = "abc"', "z_cut must be a number"),
    ("topics = 3", "topics must be a list of topic names"),
    ('[assumptions]\nrange_noise = "big"', "assumptions.range_noise must be a number >= 0"),
    ("[assumptions]\nno_return_is_free = 1", "assumptions.no_return_is_free must be true or"),
])
def test_bad_config_values_name_the_config_file(tmp_path, capsys, text, message):
    config = tmp_path / "c.toml"
    config.write_text(text + "\n")
    assert main(["run", str(STAR), "-o", str(tmp_path / "out"), "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"scan2cage run: error: {config}: {message}"), err
    assert not (tmp_path / "out").exists()


def test_an_empty_3d_bound_is_no_file_and_said_so(tmp_path):
    """A PLY of 0 vertices is refused by Open3D and others: none is written, bounds.json says
    the bound is empty (files.inner is null) and P⁺ is still a readable mesh."""
    import numpy as np
    import trimesh

    from scan2cage.perception.assumptions import SensorAssumptions
    from scan2cage.perception.bounds import Bounds
    from scan2cage.perception.grid import Grid, GridSet
    from scan2cage.report.bounds_files import write_bounds

    grid = Grid.covering((0, 0, 0, 0.1, 0.1, 0.1), 0.02)
    outer = np.zeros(grid.shape, dtype=bool)
    outer[1:4, 1:4, 1:4] = True
    bounds = Bounds(3, (0, 0, 0, 0.1, 0.1, 0.1), GridSet(grid, np.zeros(grid.shape, dtype=bool)),
                    GridSet(grid, outer), SensorAssumptions(), np.zeros((0, 3)))
    out = write_bounds(bounds, tmp_path / "b")
    doc = json.loads((out / "bounds.json").read_text())
    assert doc["files"] == {"inner": None, "outer": "outer.ply"}
    assert not (out / "inner.ply").exists()
    assert doc["exported"]["inner_volume_m3"] == 0.0
    mesh = trimesh.load(out / "outer.ply")
    assert mesh.is_watertight and mesh.volume == pytest.approx(0.06 ** 3)


def test_scans_contradicting_the_assumptions_name_the_log(tmp_path, capsys):
    """Pose errors declared 0 on a log recorded with pose noise: cells both certainly occupied
    and seen through. The one line names the log."""
    log = SAMPLE / "key_ring8_posenoise.mcap"
    assert main(["bounds", str(log), "-o", str(tmp_path / "b"), "--range-noise", "0.00001",
                 "--pose-error-translation", "0", "--pose-error-rotation", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"scan2cage bounds: error: {log}: the scans contradict the assumptions"), err


def test_bounds_that_do_not_nest_name_both_files(tmp_path, capsys):
    inner, outer = tmp_path / "big.geojson", tmp_path / "small.geojson"
    inner.write_text(SQUARE)
    outer.write_text('{"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 1], '
                     '[0, 0]]]}')
    assert main(["cage", "--inner", str(inner), "--outer", str(outer), "--fingers", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"scan2cage cage: error: {inner} and {outer}: P⁻ is not inside P⁺"), err


def test_a_missing_log_is_named_not_the_output(tmp_path, capsys):
    """`run` on a log that is not there said "OUT: cannot write it (No such file or
    directory)", blaming the output folder: the fingerprint's read of the log raised OSError
    where the output's errors are caught."""
    missing = tmp_path / "no_such_log.mcap"
    assert main(["run", str(missing), "-o", str(tmp_path / "out"), "--progress", "none"]) == 2
    err = capsys.readouterr().err
    assert f"{missing}: cannot open the log" in err and "cannot write" not in err
    doc = json.loads((tmp_path / "out" / "result.json").read_text())
    assert doc["status"] == "failed" and doc["fingerprint"]["input_sha256"] is None


def test_a_rosbag2_folder_is_fingerprinted_by_its_files(tmp_path):
    """A bag given as its folder was hashed with open(folder) (IsADirectoryError): its
    fingerprint is now its files' names and bytes, so editing any file changes it."""
    from scan2cage.app.fingerprint import file_sha256, fingerprint

    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "bag_0.db3").write_bytes(b"\0" * 10)
    first = fingerprint(bag, {})
    assert first["input_sha256"] == file_sha256(bag) and first["input_sha256"] is not None
    (bag / "bag_0.db3").write_bytes(b"\0" * 9 + b"\1")
    assert fingerprint(bag, {})["input_sha256"] != first["input_sha256"]
    single = tmp_path / "log.mcap"
    single.write_bytes(b"abc")  # a file's hash is its bytes' SHA-256, as before
    assert file_sha256(single) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_a_2d_log_whose_pose_error_exceeds_the_radius_says_so_without_a_slab(tmp_path):
    """The key's declared 5 mm / 0.5° of pose error puts every element's w above the 10 mm
    radius. The warning said "in the slab … the 3D elements' w" for this 2D log."""
    log = SAMPLE / "key_ring8_posenoise.mcap"
    out = tmp_path / "run"
    assert main(["run", str(log), "-o", str(out), "--progress", "none", "--no-audit"]) == 0
    doc = json.loads((out / "result.json").read_text())
    lines = [w["message"] for w in doc["warnings"] if w["stage"] == "cspace"]
    assert len(lines) == 1 and "no surface element bars a finger: " in lines[0], lines
    assert "slab" not in lines[0] and "3D" not in lines[0]
    assert doc["cspace"]["elements_used"] == 0 < doc["cspace"]["elements"]
