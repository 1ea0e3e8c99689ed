"""``scan2cage report`` over damaged results: every object folder stays in the report.

A result.json cut off, holding a JSON list, binary garbage, JSON nested too deep for Python, or
an object whose sections have the wrong types becomes a failure row saying which file and
why, instead of vanishing from the table and the totals (or stopping the report with a
traceback).
"""

from __future__ import annotations

import csv
import json
import shutil

import pytest
from app_helpers import FAST, SAMPLE, local_refs, write_dumbbell_log, write_truncated_log

from scan2cage.app.batch import run_batch
from scan2cage.app.config import settings_from
from scan2cage.cli import main


def _with_audit(good: bytes, **fields) -> bytes:
    """``good`` with some of its audit's fields replaced."""
    doc = json.loads(good)
    return json.dumps({**doc, "audit": {**doc["audit"], **fields}}).encode()


DAMAGE = {  # object folder → (what its result.json is turned into, words of the row's note)
    "cut_off": (lambda good: good[: len(good) // 2], "is not valid JSON"),
    "a_list": (lambda good: b"[1, 2]", "holds a JSON list"),
    "garbage": (lambda good: bytes(range(256)) * 4, "is not valid JSON"),
    "too_deep": (lambda good: b"[" * 100_000 + b"]" * 100_000, "is not valid JSON"),
    "bad_types": (lambda good: json.dumps({**json.loads(good), "cage": [1, 2]}).encode(),
                  "'cage' is a JSON list"),
    "bad_number": (lambda good: json.dumps({**json.loads(good), "run_time_s": "fast"}).encode(),
                   "run_time_s is 'fast', expected a number"),
    "no_status": (lambda good: json.dumps({**json.loads(good), "status": None}).encode(),
                  "status None"),
    "bad_yield": (lambda good: _with_audit(good, true_sets="many"),
                  "audit.true_sets is 'many', expected a number"),
    "bad_kept": (lambda good: _with_audit(good, margin_kept=[0.5]),
                 "audit.margin_kept is not an object of numbers"),
}


@pytest.fixture(scope="module")
def damaged_out(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    write_dumbbell_log(folder / "dumbbell.mcap")
    write_truncated_log(SAMPLE / "star_ring6.mcap", folder / "cut.mcap")
    out = tmp_path_factory.mktemp("damaged") / "out"  # its own: other modules use <base>/out
    summary = run_batch(folder, out, settings_from({"voxel_size": FAST["voxel_size"]}))
    objects = out / "objects"
    good = (objects / "dumbbell" / "result.json").read_bytes()
    for name, (damage, _) in DAMAGE.items():
        shutil.copytree(objects / "dumbbell", objects / name)
        (objects / name / "result.json").write_bytes(damage(good))
    (objects / "a_list" / "report.html").unlink()  # its row then links to the result.json
    return out, summary


def test_no_damaged_result_is_dropped(damaged_out, capsys):
    out, batch = damaged_out
    assert main(["report", str(out)]) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "dataset report:" in captured.out
    doc = json.loads((out / "summary.json").read_text())
    rows = {r["object"]: r for r in doc["objects"]}
    assert sorted(rows) == sorted(["dumbbell", "cut", *DAMAGE])
    assert doc["totals"] == {**doc["totals"], "objects": 2 + len(DAMAGE), "ok": 1,
                             "failed": 1 + len(DAMAGE)}
    for name, (_, words) in DAMAGE.items():
        row = rows[name]
        assert row["status"] == "failed", name
        assert f"{name}/result.json" in row["note"] and words in row["note"], row["note"]
        assert row["caging_sets"] is None and row["run_time_s"] is None
    # the good rows are as the batch wrote them
    by_batch = {r["object"]: r for r in batch.rows}
    for name in ("dumbbell", "cut"):
        assert rows[name]["status"] == by_batch[name]["status"]
        assert rows[name]["caging_sets"] == by_batch[name]["caging_sets"]
    with open(out / "summary.csv", newline="") as fh:
        assert sorted(r["object"] for r in csv.DictReader(fh)) == sorted(rows)


def test_damaged_rows_are_listed_as_failures_and_their_links_resolve(damaged_out):
    out, _ = damaged_out
    assert main(["report", str(out)]) == 0
    index = (out / "index.html").read_text()
    failures = index[index.index("<h2>Failures</h2>"):]
    for name in DAMAGE:
        assert f"{name}/result.json" in failures
    refs = local_refs(index)
    assert "objects/a_list/result.json" in refs and "objects/cut_off/report.html" in refs
    for ref in refs:
        assert (out / ref).is_file(), ref
