"""``scan2cage batch``: bad logs become failure rows, results resume, kills leave nothing
half-written, two batches never compute one object twice, Dask gives the local summary."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from app_helpers import (
    FAST,
    SAMPLE,
    write_dumbbell_log,
    write_tf_only_log,
    write_truncated_log,
)

from scan2cage.app.batch import expected_seconds, print_summary, run_batch
from scan2cage.app.config import settings_from
from scan2cage.cli import main
from scan2cage.output import MARKER

REPO = Path(__file__).resolve().parents[1]
COMPARED = ("object", "dimension", "caged", "views", "caging_sets", "inner_caging_sets",
            "best_margin", "bound_gap", "cells", "audit", "status", "note")


def _stamps(out: Path) -> dict[str, tuple[int, int]]:
    """(inode, mtime) of every finished result.json: changes if it was written again."""
    return {p.parent.name: (p.stat().st_ino, p.stat().st_mtime_ns)
            for p in (out / "objects").glob("*/result.json")}


def _leftovers(out: Path) -> list[Path]:
    return [p for p in (out / "objects").iterdir() if p.name.startswith(".")]


@pytest.fixture(scope="module")
def good_logs(tmp_path_factory) -> list[Path]:
    folder = tmp_path_factory.mktemp("good")
    return [write_dumbbell_log(folder / f"dumbbell_{seed}.mcap", views=6 + seed, seed=seed)
            for seed in range(5)]


@pytest.fixture(scope="module")
def mixed(tmp_path_factory, good_logs):
    """Two good logs (one twice, in a subfolder), a sample log, and three unusable ones."""
    folder = tmp_path_factory.mktemp("mixed")
    for log in good_logs[:2]:
        shutil.copy(log, folder)
    (folder / "sub").mkdir()
    shutil.copy(good_logs[0], folder / "sub")
    shutil.copy(SAMPLE / "star_ring6.mcap", folder)
    write_truncated_log(SAMPLE / "star_ring6.mcap", folder / "corrupt.mcap")
    (folder / "empty.mcap").write_bytes(b"")
    write_tf_only_log(folder / "tf_only.mcap")
    out = folder.parent / f"{folder.name}-out"
    args = ["batch", str(folder), "-o", str(out), "--jobs", "2",
            "--voxel-size", str(FAST["voxel_size"])]
    code = main(args)
    return folder, out, args, code


def test_bad_logs_become_failure_rows_and_the_exit_code_says_so(mixed, capsys):
    _, out, _, code = mixed
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["object"]: r for r in summary["objects"]}
    assert set(rows) == {"dumbbell_0", "dumbbell_1", "sub__dumbbell_0", "star_ring6",
                         "corrupt", "empty", "tf_only"}
    for name in ("dumbbell_0", "dumbbell_1", "sub__dumbbell_0", "star_ring6"):
        assert rows[name]["status"] == "ok", name
        assert rows[name]["audit"] == ("pass" if rows[name]["caging_sets"] else "no claim"), name
    assert rows["dumbbell_0"]["caging_sets"] >= 1
    assert rows["corrupt"]["status"] == "failed" and "damaged" in rows["corrupt"]["note"]
    assert rows["empty"]["status"] == "failed" and "empty.mcap" in rows["empty"]["note"]
    assert rows["tf_only"]["status"] == "failed" and "range data" in rows["tf_only"]["note"]
    # one folder per object: the same file name in two folders did not collide
    a, b = (json.loads((out / "objects" / n / "result.json").read_text())
            for n in ("dumbbell_0", "sub__dumbbell_0"))
    assert a["log"] != b["log"] and a["fingerprint"]["input_sha256"] == \
        b["fingerprint"]["input_sha256"]
    csv_lines = (out / "summary.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 1 + 7
    assert not _leftovers(out)


def test_a_rerun_keeps_finished_results_and_retries_failures(mixed):
    folder, out, _, _ = mixed
    before = _stamps(out)
    summary = run_batch(folder, out, settings_from({"voxel_size": FAST["voxel_size"]}))
    states = {r["object"]: r["state"] for r in summary.rows}
    assert {n for n, s in states.items() if s == "up to date"} == {
        "dumbbell_0", "dumbbell_1", "sub__dumbbell_0", "star_ring6"}
    assert {n for n, s in states.items() if s == "computed"} == {"corrupt", "empty", "tf_only"}
    after = _stamps(out)
    for name in ("dumbbell_0", "dumbbell_1", "sub__dumbbell_0", "star_ring6"):
        assert after[name] == before[name], name
    # new bytes under an old name: only that object is computed again
    shutil.copy(folder / "dumbbell_1.mcap", folder / "sub" / "dumbbell_0.mcap")
    summary = run_batch(folder, out, settings_from({"voxel_size": FAST["voxel_size"]}))
    states = {r["object"]: r["state"] for r in summary.rows}
    assert states["sub__dumbbell_0"] == "computed" and states["dumbbell_0"] == "up to date"
    assert summary.exit_code == 1


def _batch_of_one(log: Path, tmp_path: Path, name: str):
    """A folder holding ``log`` as ``name``.mcap, batched once: (folder, out, settings)."""
    folder = tmp_path / "logs"
    folder.mkdir()
    shutil.copy(log, folder / f"{name}.mcap")
    out = tmp_path / "out"
    settings = settings_from({"voxel_size": FAST["voxel_size"]})
    run_batch(folder, out, settings)
    return folder, out, settings


def test_folders_a_log_no_longer_produces_leave_the_report(good_logs, tmp_path, capsys):
    """A scene counted as two objects once and one now: its ``__objectK`` folders go (they
    would stay in the dataset report as results of objects that no longer exist); another
    dataset's results in the same output, and a look-alike name from another log, stay."""
    folder, out, settings = _batch_of_one(good_logs[0], tmp_path, "scene")
    objects = out / "objects"
    for k in (1, 2):  # what an earlier count of two would have written
        shutil.copytree(objects / "scene", objects / f"scene__object{k}")
    shutil.copytree(objects / "scene", objects / "other_dataset")
    doc = json.loads((objects / "scene" / "result.json").read_text())
    (objects / "scene__object3").mkdir()
    (objects / "scene__object3" / "result.json").write_text(json.dumps(
        {**doc, "log": "elsewhere/other.mcap"}))
    summary = run_batch(folder, out, settings)
    assert sorted(p.name for p in objects.iterdir() if not p.name.startswith(".")) == [
        "other_dataset", "scene", "scene__object3"]
    assert summary.counts["stale_removed"] == 2
    assert [r["state"] for r in summary.rows] == ["up to date"]
    listed = {r["object"] for r in json.loads((out / "summary.json").read_text())["objects"]}
    assert "scene__object1" not in listed and "scene__object2" not in listed
    print_summary(summary)
    assert "removed 2 object folders" in capsys.readouterr().out


def test_a_rerun_rebuilds_the_pages_of_results_it_keeps(good_logs, tmp_path):
    """A kept result's page was left as an older version wrote it (the README says the
    pages are rebuilt): now it is rebuilt from result.json, which stays untouched."""
    folder, out, settings = _batch_of_one(good_logs[1], tmp_path, "one")
    page = out / "objects" / "one" / "report.html"
    page.write_text("<html>an older page</html>")
    before = _stamps(out)
    summary = run_batch(folder, out, settings)
    assert [r["state"] for r in summary.rows] == ["up to date"] and _stamps(out) == before
    from scan2cage.report.object_report import write_object_report

    doc = json.loads((out / "objects" / "one" / "result.json").read_text())
    (tmp_path / "expected").mkdir()
    assert page.read_text() == write_object_report(tmp_path / "expected", doc).read_text()
    assert "<h2>Caging sets</h2>" in page.read_text()
    assert not list((out / "objects" / "one").glob("*.part"))  # no partial page left


def _start_batch(folder: Path, out: Path, jobs: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "scan2cage", "batch", str(folder), "-o", str(out),
         "--jobs", str(jobs)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True)


def test_a_killed_batch_resumes_without_recomputing_what_it_finished(good_logs, tmp_path):
    out = tmp_path / "out"
    folder = good_logs[0].parent
    proc = _start_batch(folder, out, jobs=2)
    deadline = time.monotonic() + 120
    while not _stamps(out) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the batch and its workers, mid-run
    proc.wait()
    finished = _stamps(out)
    assert 1 <= len(finished) < len(good_logs), "the kill must land mid-run"
    for name in finished:  # what is there is complete
        assert json.loads((out / "objects" / name / "result.json").read_text())["status"] == "ok"
    summary = run_batch(folder, out, settings_from({}), jobs=2)
    assert summary.counts["up_to_date"] == len(finished)
    assert summary.counts["computed"] == len(good_logs) - len(finished)
    assert summary.counts["ok"] == len(good_logs)
    after = _stamps(out)
    assert all(after[name] == stamp for name, stamp in finished.items())
    assert not _leftovers(out)  # the killed run's temporary folders were cleaned


def test_ctrl_c_stops_the_batch_and_leaves_only_complete_results(good_logs, tmp_path):
    """Promptly (the workers are stopped, not waited for) and quietly (no traceback)."""
    out = tmp_path / "out"
    proc = _start_batch(good_logs[0].parent, out, jobs=2)
    deadline = time.monotonic() + 120
    while not _stamps(out) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C does: batch and workers
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 10, "the batch went on after Ctrl-C"
    assert proc.returncode == 130 and "interrupted" in err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert "leaked semaphore" not in err, err
    docs = [json.loads(p.read_text()) for p in (out / "objects").glob("*/result.json")]
    assert 1 <= len(docs) < len(good_logs)
    assert all(d["status"] == "ok" for d in docs)  # no failure row for interrupted objects
    assert not _leftovers(out)


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


def _holds_a_lock(pid: int, locks: Path) -> bool:
    try:
        return any(os.readlink(fd).startswith(str(locks)) for fd in
                   (Path("/proc") / str(pid) / "fd").iterdir())
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_a_worker_killed_mid_run_is_replaced_and_every_log_still_computed(good_logs, tmp_path):
    """kill -9 of one worker breaks the process pool: the batch starts a new pool, runs the
    logs that never began and the two that were running again, and cleans up."""
    out = tmp_path / "out"
    proc = _start_batch(good_logs[0].parent, out, jobs=2)
    deadline = time.monotonic() + 120
    victim = None
    while victim is None and time.monotonic() < deadline and proc.poll() is None:
        workers = [p for p in _descendants(proc.pid) if _holds_a_lock(p, out / ".locks")]
        victim = workers[0] if workers and _leftovers(out) else None
        time.sleep(0.05)
    assert victim is not None, "no worker was computing"
    os.kill(victim, signal.SIGKILL)
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, (stdout, err)
    assert f"{len(good_logs)} logs: {len(good_logs)} computed" in stdout
    docs = [json.loads(p.read_text()) for p in (out / "objects").glob("*/result.json")]
    assert len(docs) == len(good_logs) and all(d["status"] == "ok" for d in docs)
    assert not _leftovers(out)


def test_two_batches_at_once_never_compute_the_same_object(good_logs, tmp_path):
    out = tmp_path / "out"
    folder = good_logs[0].parent
    first, second = _start_batch(folder, out, 1), _start_batch(folder, out, 1)
    outputs = [p.communicate(timeout=300) for p in (first, second)]
    assert first.returncode == 0 and second.returncode == 0, outputs
    computed = [int(re.search(r"(\d+) computed", o).group(1)) for o, _ in outputs]
    assert sum(computed) == len(good_logs), outputs  # each object exactly once
    docs = [json.loads(p.read_text()) for p in (out / "objects").glob("*/result.json")]
    assert len(docs) == len(good_logs) and all(d["status"] == "ok" for d in docs)
    assert not _leftovers(out)


def test_dask_gives_the_same_summary_as_local_processes(good_logs, tmp_path):
    from distributed import LocalCluster

    folder = tmp_path / "logs"
    folder.mkdir()
    shutil.copy(good_logs[2], folder)
    write_truncated_log(good_logs[3], folder / "cut.mcap")
    settings = settings_from({})
    local = run_batch(folder, tmp_path / "local", settings, jobs=1)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        remote = run_batch(folder, tmp_path / "dask", settings,
                           dask_scheduler=cluster.scheduler_address)
    assert [r["object"] for r in remote.rows] == ["cut", "dumbbell_2"]
    assert remote.counts == local.counts and remote.exit_code == local.exit_code == 1
    for a, b in zip(local.rows, remote.rows, strict=True):
        assert {k: a[k] for k in COMPARED} == pytest.approx({k: b[k] for k in COMPARED})
    assert (tmp_path / "dask" / "index.html").is_file()


def test_logs_expected_to_take_longest_go_first(good_logs, tmp_path):
    folder, out = tmp_path / "logs", tmp_path / "out"
    folder.mkdir()
    for log in good_logs[:2]:
        shutil.copy(log, folder)
    small, large = (folder / p.name for p in good_logs[:2])
    assert small.stat().st_size < large.stat().st_size
    assert 0 < expected_seconds(small, out / "none.json") < expected_seconds(large, out / "x")
    write_truncated_log(small, tmp_path / "cut.mcap")
    write_tf_only_log(tmp_path / "tf_only.mcap")
    assert expected_seconds(tmp_path / "cut.mcap", out / "x") == 0.0
    assert expected_seconds(tmp_path / "tf_only.mcap", out / "x") == 0.0
    # a stale earlier result (no fingerprint: recomputed) tells the smaller log is the slow one
    (out / "objects" / small.stem).mkdir(parents=True)
    (out / "objects" / small.stem / "result.json").write_text('{"run_time_s": 100.0}')
    (out / MARKER).write_text("batch\n")  # an earlier batch's output, which batch goes on in
    assert expected_seconds(small, out / "objects" / small.stem / "result.json") == 100.0
    summary = run_batch(folder, out, settings_from({}), jobs=1)
    assert summary.counts["computed"] == 2
    stamps = _stamps(out)
    assert stamps[small.stem][1] < stamps[large.stem][1]


def test_without_a_terminal_each_finished_log_is_a_line_on_stderr(tmp_path, capsys):
    """A batch run from a script or CI shows no bar but one line per finished log."""
    folder = tmp_path / "logs"
    folder.mkdir()
    (folder / "a.mcap").write_bytes(b"\x89MCAP0")  # damaged: fails fast
    (folder / "b.mcap").write_bytes(b"not a log at all")
    assert main(["batch", str(folder), "-o", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("batch: ")]
    assert len(lines) == 2
    assert lines[-1].startswith("batch: 2/2 ") and all(line.endswith(": failed") for line in lines)
    assert {line.split()[2].rstrip(":") for line in lines} == {"a", "b"}
