"""The typed run result and its result.json, and the progress lines of ``run`` and ``bounds``.

``run_object`` returns a :class:`~scan2cage.app.result.RunResult`; result.json
must be that result's JSON and keep the keys earlier versions wrote (the
committed reports are the reference), and the records must read back what
those files hold. Without a terminal the commands print one line per stage;
an error stays one line after them.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from app_helpers import write_dumbbell_log, write_tf_only_log

from scan2cage.app.config import settings_from
from scan2cage.app.pipeline import STAGES, run_object
from scan2cage.app.result import CagingSpaceRecord, FingerRadiusRecord, RunResult, SetsSummary
from scan2cage.cli import main
from scan2cage.output import load_cagemap
from scan2cage.report.dataset_report import summary_row

REPO = Path(__file__).resolve().parents[1]
REPORTS = REPO / "reports" / "objects"
STAR = REPO / "datasets" / "sample" / "star_ring6.mcap"
_STAGE_LINE = re.compile(r"^scan2cage (run|bounds): stage (\d+)/(\d+) (\w+)( \((\w+)\))?$")


@pytest.fixture(scope="module")
def dumbbell(tmp_path_factory):
    folder = tmp_path_factory.mktemp("result")
    return write_dumbbell_log(folder / "dumbbell.mcap")


def _stage_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if _STAGE_LINE.match(ln)]


def test_result_json_is_the_typed_result_with_the_keys_of_earlier_versions(dumbbell, tmp_path,
                                                                          capsys):
    out = tmp_path / "out"
    result = run_object(dumbbell, out, settings_from({"fingers": 2}), progress="lines")
    assert isinstance(result, RunResult) and result.status == "ok"
    written = json.loads((out / "result.json").read_text())
    assert written == json.loads(json.dumps(result.to_json()))  # finite: nothing replaced
    committed = json.loads((REPORTS / "dumbbell_ring8" / "result.json").read_text())
    assert sorted(written) == sorted(committed)
    assert sorted(written["timings_s"]) == sorted(committed["timings_s"])
    assert sorted(written["cage"]) == sorted(committed["cage"])
    # the typed sets are the saved map's sets (d* from the map file, not from the result)
    saved = load_cagemap(out / "cagemap.npz")
    assert [s["max_dispersion"] for s in written["cage"]["caging_sets"]] == \
        [s.max_dispersion for s in saved.caging_sets]
    assert result.cage.family.count == len(saved.caging_sets) >= 1
    assert all(s["formation"]["frame_id"] == written["fixed_frame"]
               for s in written["cage"]["caging_sets"] if s["inside_formation"])
    assert summary_row(written, "r.html")["object"] == "dumbbell"  # the readers read it
    # one line per stage, in order, each naming its caging space
    lines = _stage_lines(capsys.readouterr().err)
    names = [_STAGE_LINE.match(ln).group(4) for ln in lines]
    assert names == list(STAGES)
    assert lines[3] == f"scan2cage run: stage 4/{len(STAGES)} cspace (plane)"


def test_a_failed_result_holds_the_parts_it_reached(tmp_path):
    log = write_tf_only_log(tmp_path / "tf_only.mcap")
    result = run_object(log, tmp_path / "out", settings_from({}))
    doc = json.loads((tmp_path / "out" / "result.json").read_text())
    assert result.status == doc["status"] == "failed"
    assert doc["error"]["type"] == "InvalidInput" and doc["error"]["expected"] is True
    assert "no range data" in doc["error"]["message"]
    assert list(doc) == ["schema", "scan2cage_version", "object", "log", "fingerprint",
                         "settings", "status", "error", "warnings", "files", "timings_s",
                         "run_time_s"]
    assert list(doc["timings_s"]) == ["ingest", "report"]


@pytest.mark.parametrize("name", ["star_ring6", "l_bracket_depth16_random5_posenoise",
                                  "torus_lidar3d_ring4_table"])
def test_records_read_back_what_committed_results_hold(name):
    doc = json.loads((REPORTS / name / "result.json").read_text())
    assert CagingSpaceRecord(**doc["caging_space"]).to_dict() == doc["caging_space"]
    assert vars(FingerRadiusRecord(**doc["finger_radius"])) == doc["finger_radius"]
    for key in ("cage", "cage_inner"):
        summary = {k: v for k, v in doc[key].items() if k != "count"}
        sets = tuple({k: v for k, v in s.items() if k != "formation"}
                     for s in summary.pop("caging_sets"))
        record = SetsSummary(sets, **summary)
        assert record.count == doc[key]["count"]
        assert record.to_dict() == {**doc[key], "caging_sets": [dict(s) for s in sets]}


def test_nothing_caged_is_written_as_before():
    assert SetsSummary.of(None).to_dict() == {"caging_sets": [], "count": 0,
                                              "best_margin": None, "stats": {}}


def test_bounds_prints_its_stages_on_request(tmp_path, capsys):
    assert main(["bounds", str(STAR), "-o", str(tmp_path / "b"), "--progress", "lines"]) == 0
    lines = _stage_lines(capsys.readouterr().err)
    assert lines == ["scan2cage bounds: stage 1/3 ingest", "scan2cage bounds: stage 2/3 bounds",
                     "scan2cage bounds: stage 3/3 write"]


def test_a_python_caller_gets_no_progress_lines_by_default(tmp_path, capsys):
    log = write_tf_only_log(tmp_path / "tf_only.mcap")
    assert main(["bounds", str(log), "-o", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scan2cage bounds: error: "), err


@pytest.mark.parametrize("progress", ["auto", "none"])
def test_without_a_terminal_the_error_is_one_line_after_the_progress_lines(tmp_path, progress):
    """The program with stderr piped: ``auto`` gives progress lines, then one error line."""
    log = write_tf_only_log(tmp_path / "tf_only.mcap")
    done = subprocess.run([sys.executable, "-m", "scan2cage", "bounds", str(log), "-o",
                           str(tmp_path / "b"), "--progress", progress],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    progress_lines = _stage_lines(done.stderr)
    assert progress_lines == (["scan2cage bounds: stage 1/3 ingest"] if progress == "auto"
                              else [])
    others = [ln for ln in lines if ln not in progress_lines]
    assert len(others) == 1 and others[0].startswith("scan2cage bounds: error: "), lines
    assert lines[-1] == others[0]  # the error comes last


def test_a_dead_workers_failure_is_a_run_result_too(tmp_path):
    from scan2cage.app.batch import _crash_row

    row = _crash_row(RuntimeError("killed"), "x.mcap", str(tmp_path), "x", {}, {"digest": "d"})
    doc = json.loads((tmp_path / "objects" / "x" / "result.json").read_text())
    assert doc["status"] == row["status"] == "failed"
    assert doc["error"] == {"type": "RuntimeError", "message": "the worker died: killed",
                            "expected": False}
    assert doc["fingerprint"] == {"digest": "d"} and doc["warnings"] == doc["files"] == []
    assert (tmp_path / "objects" / "x" / "report.html").is_file()
