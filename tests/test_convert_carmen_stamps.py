"""The CARMEN converter pairs every scan with its own line's pose, whatever the stamps say.

The Intel log's timestamps are relative seconds with six significant digits;
written as absolute epoch seconds with ``%g`` (as other public CARMEN logs
are: ``1.13486e+09``) every line carries the same stamp. Rewritten so here,
converted, and carved with the assumptions of ``test_bounds_realdata_carmen``:
the scans must keep their own poses, the returns must lie in P⁺ and the
robot's path in carved free space, as for the log with usable stamps.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest
from convert_carmen import CONVERSION_METADATA, convert, unique_stamps

import scan2cage.perception.pipeline as pipeline
from scan2cage.ingest.fields import stamp_ns
from scan2cage.ingest.loader import open_range_log
from scan2cage.ingest.source import open_log
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.planar import PlanarCarver

CARMEN = Path(__file__).parents[1] / "datasets" / "realdata" / "carmen" / "intel-corrected.log.gz"
EPOCH_S = 1_134_860_000.0  # "%g" % (EPOCH_S + t) is "1.13486e+09" for every t of the log
ROI = (-11.0, -24.0, 19.0, 7.0)
SICK = SensorAssumptions(range_noise=0.03, min_thickness=0.1, min_feature_radius=0.25,
                         neighbour_gap=0.2, pose_error_translation=0.03,
                         pose_error_rotation=0.003, voxel_size=0.05)


def rewrite_stamps(dst: Path, logger_format: str) -> Path:
    """The Intel log with its IPC timestamps as ``%g`` epoch seconds, its logger
    timestamps as ``logger_format`` epoch seconds."""
    out = []
    with gzip.open(CARMEN, "rt") as lines:
        for line in lines:
            words = line.split()
            if words and words[0] == "FLASER":
                n = int(words[1])
                words[8 + n] = "%g" % (EPOCH_S + float(words[8 + n]))
                words[10 + n] = logger_format % (EPOCH_S + float(words[10 + n]))
                line = " ".join(words) + "\n"
            out.append(line)
    dst.write_text("".join(out))
    return dst


def flaser_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, 3) and ranges (n, 180, NaN = no return) straight from the FLASER lines."""
    poses, ranges = [], []
    for line in path.read_text().splitlines():
        words = line.split()
        if words and words[0] == "FLASER":
            ranges.append([float(w) for w in words[2:182]])
            poses.append([float(w) for w in words[182:185]])
    r = np.array(ranges)
    return np.array(poses), np.where(r >= 81.83, np.nan, r)


class _Kept(PlanarCarver):
    """The pipeline's own carver, kept so the test can read which cells it proved free."""

    made: list[PlanarCarver] = []  # noqa: RUF012

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _Kept.made.append(self)


def test_g_stamps_collide_and_the_converter_makes_them_unique(tmp_path, capsys):
    src = rewrite_stamps(tmp_path / "intel-g.log", "%g")
    assert {line.split()[188] for line in src.read_text().splitlines()
            if line.startswith("FLASER")} == {"1.13486e+09"}
    dst = tmp_path / "intel.mcap"
    assert convert(src, dst) == 910
    err = capsys.readouterr().err
    assert "header stamps from the IPC timestamps, 909 of 910 moved" in err
    with open_log(dst) as log:
        how = log.metadata()[CONVERSION_METADATA]
        tf = [m.message.transforms[0] for m in log.messages(["/tf"])]
        scan_stamps = [stamp_ns(m.message.header.stamp) for m in log.messages(["/scan"])]
    assert how["scans"] == "910" and "909 of 910 moved" in how["stamps"]
    tf_stamps = [stamp_ns(ts.header.stamp) for ts in tf]
    assert tf_stamps == scan_stamps and np.all(np.diff(tf_stamps) > 0)  # unique, in line order
    # one pose per scan: each scan is posed from its own line
    poses, ranges = flaser_poses(src)
    with open_range_log(dst) as log:
        scans = list(log.records())
        report = log.report
    assert len(scans) == 910 and not report.skipped and not report.warnings
    assert np.allclose([s.origin for s in scans], poses[:, :2], atol=1e-9)
    # the map: returns in P⁺, the robot's path in carved free space
    _Kept.made.clear()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "PlanarCarver", _Kept)
        bounds = pipeline.compute_bounds(dst, roi=ROI, assumptions=SICK)
    (carver,) = _Kept.made
    grid, outer = bounds.outer.grid, bounds.outer.mask
    beam = poses[:, 2:3] + np.radians(-90.0 + np.arange(180))
    hits = np.stack([poses[:, 0:1] + ranges * np.cos(beam),
                     poses[:, 1:2] + ranges * np.sin(beam)], axis=-1)[np.isfinite(ranges)]

    def cells(points):
        c = np.floor((points - grid.origin) / grid.cell).astype(np.int64)
        inside = np.all((c >= 0) & (c < np.asarray(grid.shape)), axis=1)
        assert inside.mean() > 0.999  # the ROI holds the building
        return tuple(c[inside].T)

    assert outer[cells(hits)].mean() >= 0.99
    assert (~outer[cells(poses[:, :2])]).mean() >= 0.9  # 93 % for the log as published
    assert not (~outer & ~carver.free).any()


def test_precise_logger_stamps_are_used_when_the_ipc_ones_collide(tmp_path, capsys):
    src = rewrite_stamps(tmp_path / "intel-g-ipc.log", "%.6f")
    dst = tmp_path / "intel.mcap"
    assert convert(src, dst) == 910
    assert "from the logger timestamps, 4 of 910 moved" in capsys.readouterr().err
    logger = [float(line.split()[190]) for line in src.read_text().splitlines()
              if line.startswith("FLASER")]
    with open_range_log(dst) as log:
        stamps = [s.stamp_ns for s in log.records()]
        assert not log.report.skipped
    # the logger's own stamps, but for the 4 lines where the log goes back in time
    kept = np.array(stamps) == np.round(np.array(logger) * 1e9).astype(np.int64)
    assert kept.sum() == 906 and np.all(np.diff(stamps) > 0)


def test_usable_stamps_are_kept_and_said_so(tmp_path, capsys):
    src = tmp_path / "tiny.log"
    line = "FLASER 3 1.0 2.0 90.0 0.5 0.25 0.1 0 0 0 {t} host {t}\n"
    src.write_text("".join(line.format(t=t) for t in (10.0, 10.5, 11.0)))
    assert convert(src, tmp_path / "tiny.mcap") == 3
    assert capsys.readouterr().err == ""
    with open_log(tmp_path / "tiny.mcap") as log:
        assert log.metadata()[CONVERSION_METADATA]["stamps"] == "the IPC timestamps"
    stamps, how = unique_stamps([1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    assert stamps == [10**9, 10**9 + 1000, 10**9 + 2000] and "IPC timestamps, 2 of 3" in how

