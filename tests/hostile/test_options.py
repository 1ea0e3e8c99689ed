"""Bad option values name the option and what it expects; hostile numbers give a clean error
(or a sound reading) without a RuntimeWarning printed first."""

from __future__ import annotations

import json
import struct
import warnings
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest
import trimesh

from scan2cage.bounds_any import bounds_from_log
from scan2cage.cli import main
from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.mesh import clean_mesh
from scan2cage.ingest.pointcloud2 import read_pointcloud2

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample"
STAR = SAMPLE / "star_ring6.mcap"
LIDAR = SAMPLE / "torus_lidar3d_ring4_table.mcap"  # PointCloud2: the logs --max-range is for


def _argparse_error(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize(("flag", "value", "expected"), [
    ("--max-facets", "1", "max_facets must be at least 6 facets per piece, got 1"),
    ("--max-facets", "5", "max_facets must be at least 6 facets per piece, got 5"),
    ("--max-convex-hull", "0", "max_convex_hull must be at least 1 convex piece per bound (a "
                             "whole number), got 0"),
    ("--max-facets", "6.5", "expected a whole number, got '6.5'"),
    ("--fingers", "1", "fingers must be a whole number of at least 2, got 1"),
])
@pytest.mark.parametrize("command", ["cage", "run"])
def test_count_options_say_what_they_count(tmp_path, capsys, flag, value, expected, command):
    head = (["cage", "--inner", str(tmp_path / "in.ply"), "--fingers", "2"] if command == "cage"
            else ["run", str(STAR), "-o", str(tmp_path / "out")])
    line = _argparse_error(capsys, [*head, flag, value])
    assert line.endswith(f"argument {flag}: {expected}"), line
    assert flag == "--fingers" or "fingers" not in line


def test_config_max_facets_below_a_cube_names_the_file(tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text("max_facets = 3\n")
    assert main(["run", str(STAR), "-o", str(tmp_path / "out"), "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"scan2cage run: error: {config}: max_facets must be at least 6 facets per "
                   f"piece, got 3"]


@pytest.mark.parametrize("value", ["-1", "0", "nan", "-inf", "far"])
@pytest.mark.parametrize("command", ["bounds", "run", "info"])
def test_a_bad_max_range_names_the_option(tmp_path, capsys, value, command):
    argv = [command, str(LIDAR), f"--max-range={value}"]
    if command != "info":
        argv += ["-o", str(tmp_path / "out")]
    line = _argparse_error(capsys, argv)
    read = repr(value) if value == "far" else repr(float(value))  # unreadable, or read
    said = "expected a reach" if value == "far" else "max_range must be a number" \
        if value == "nan" else "max_range must be a reach"
    assert f"argument --max-range: {said}" in line and line.endswith(f"got {read}"), line
    assert value == "nan" or "in metres > 0 (inf: unlimited)" in line, line
    assert not (tmp_path / "out").exists()


def test_max_range_unlimited_is_still_accepted(capsys):
    assert main(["info", str(STAR), "--max-range", "inf", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)


def test_a_bad_max_range_from_the_api_or_config_names_it_not_a_message(tmp_path, capsys):
    with pytest.raises(InvalidInput, match=r"^max_range must be a reach in metres > 0") as exc:
        bounds_from_log(LIDAR, max_range=-1.0)
    assert "#0" not in str(exc.value)  # not blamed on the first message any more
    config = tmp_path / "c.toml"
    config.write_text("max_range = -2.0\n")
    assert main(["run", str(LIDAR), "-o", str(tmp_path / "out"), "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"scan2cage run: error: {config}: max_range must be a reach in metres > 0 "
                   f"(inf: unlimited), got -2.0"]


def _float64_cloud(points: np.ndarray) -> NS:
    """A 1-row PointCloud2 of FLOAT64 x y z, packed with struct."""
    data = b"".join(struct.pack("<ddd", *p) for p in points)
    fields = [NS(name=n, offset=8 * i, datatype=8, count=1) for i, n in enumerate("xyz")]
    return NS(header=NS(stamp=NS(sec=1, nanosec=0), frame_id="lidar"), height=1,
              width=len(points), fields=fields, is_bigendian=False, point_step=24,
              row_step=24 * len(points), data=data, is_dense=False)


def test_float64_coordinates_no_sensor_measures_are_no_return_without_warnings():
    """1e300 overflowed the range (a RuntimeWarning, then 'ray directions must be unit
    vectors'): such a point, like ±inf, is read as no return, which asserts nothing."""
    good = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [1.0, 1.0, 1.0]])
    points = np.vstack([good, [[1e300, 0.0, 0.0], [0.5, -1e200, 0.0], [np.inf, 0, 0]]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        bundle = read_pointcloud2(_float64_cloud(points), np.eye(4), "/p#0")
    np.testing.assert_allclose(bundle.ranges, np.linalg.norm(good, axis=1))
    np.testing.assert_allclose(bundle.directions, good / np.linalg.norm(good, axis=1)[:, None])


@pytest.mark.parametrize("squash", [0.0, 1e-12])
def test_a_flat_mesh_is_refused_without_a_runtime_warning(squash):
    box = trimesh.creation.box((1, 1, 1))
    vertices = box.vertices.copy()
    vertices[:, 2] *= squash
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InvalidGeometry, match=r"flat\.ply: the mesh encloses no volume"):
            clean_mesh(trimesh.Trimesh(vertices, box.faces, process=False), source="flat.ply")


def test_coordinates_whose_squares_overflow_are_one_line(tmp_path, capsys):
    huge = tmp_path / "huge.geojson"
    huge.write_text('{"type": "Polygon", "coordinates": [[[0, 0], [1e300, 0], [1e300, 1e300], '
                    '[0, 0]]]}')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["cage", "--inner", str(huge), "--fingers", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"scan2cage cage: error: {huge}: polygon coordinates reach 1e+300; expected "
                   f"below 1e+150"]
