"""Output locations: no data loss, checked before the computation, all or nothing.

* ``bounds``/``run`` replace an output folder only when it is empty or an earlier output of
  the same command (its ``.scan2cage`` marker, or the result.json / bounds.json of an older
  version); a file or a folder of the user's own files is refused (exit 2) unless ``--force``.
* ``run`` on a bad log never replaces an earlier good result: the failure goes to OUT.failed/.
* Unwritable places (/proc, a read-only file system, a file as parent folder, a name too long
  for the file system, the current folder) are refused before any computation; a legal
  245-byte name works although its temporaries' names would not have.
* ``cage``'s --json/--save/--plot land together or not at all; ``--json -`` is standard
  output; a full disk is one line "no space left on device" naming the file — with a real
  64 kB tmpfs where this process may mount one (root), else by a write that raises ENOSPC.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
from pathlib import Path

import pytest
import shapely
from shapely.geometry import box, mapping

import scan2cage.api
import scan2cage.app.pipeline
import scan2cage.bounds_any
import scan2cage.report.bounds_files
from scan2cage.cli import main
from scan2cage.errors import InvalidInput
from scan2cage.output import MARKER, write_files

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample"
STAR = SAMPLE / "star_ring6.mcap"


def _one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"scan2cage {command}: error: ")
    return err[0]


@pytest.fixture
def no_computation(monkeypatch):
    """Make the computation fail loudly: a refusal must come before it."""
    def computed(*args, **kwargs):
        raise AssertionError("the computation ran before the output was checked")

    monkeypatch.setattr(scan2cage.bounds_any, "bounds_from_log", computed)
    monkeypatch.setattr(scan2cage.api, "cage", computed)
    monkeypatch.setattr(scan2cage.app.pipeline, "_pipeline", computed)


def _dumbbell_file(path: Path) -> Path:
    shape = shapely.union_all([box(0, 0, 1, 1), box(2, 0, 3, 1), box(1, 0.35, 2, 0.65)])
    path.write_text(json.dumps(mapping(shape)))
    return path


def _truncated(path: Path) -> Path:
    path.write_bytes(STAR.read_bytes()[:3000])
    return path


# --- 1. no data loss ----------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["bounds", "run"])
def test_an_existing_file_is_not_replaced_by_a_folder(tmp_path, capsys, no_computation, command):
    target = tmp_path / "notes.txt"
    target.write_text("my notes\n")
    assert main([command, str(STAR), "-o", str(target)]) == 2
    assert "exists and is not a folder" in _one_error_line(capsys, command)
    assert target.read_text() == "my notes\n"


@pytest.mark.parametrize("command", ["bounds", "run"])
def test_a_folder_of_the_users_files_is_refused(tmp_path, capsys, no_computation, command):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "thesis.tex").write_text("months of work\n")
    assert main([command, str(STAR), "-o", str(folder)]) == 2
    line = _one_error_line(capsys, command)
    assert str(folder) in line and "--force" in line and "'thesis.tex'" in line
    assert (folder / "thesis.tex").read_text() == "months of work\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]  # no temporaries either


def test_bounds_replaces_its_own_output_and_with_force_any_folder(tmp_path, capsys):
    folder = tmp_path / "b"
    folder.mkdir()
    (folder / "stale.txt").write_text("x")
    assert main(["bounds", str(STAR), "-o", str(folder), "--force"]) == 0
    assert not (folder / "stale.txt").exists()
    assert (folder / MARKER).read_text().strip() == "bounds"
    first = (folder / "bounds.json").stat().st_ino
    assert main(["bounds", str(STAR), "-o", str(folder)]) == 0  # its own output: replaced
    assert (folder / "bounds.json").stat().st_ino != first
    (folder / MARKER).unlink()  # an output of an older version: recognised by bounds.json
    assert main(["bounds", str(STAR), "-o", str(folder)]) == 0
    capsys.readouterr()
    assert main(["run", str(STAR), "-o", str(folder)]) == 2  # not a run output
    assert "not a scan2cage run output" in _one_error_line(capsys, "run")


def _good_result(folder: Path) -> str:
    folder.mkdir()
    text = json.dumps({"schema": "scan2cage.result/1", "status": "ok", "object": "star",
                       "fingerprint": {"digest": "d"}})
    (folder / "result.json").write_text(text)
    (folder / "report.html").write_text("<p>good</p>")
    (folder / MARKER).write_text("run\n")
    return text


def test_a_failing_run_keeps_the_earlier_good_result(tmp_path, capsys):
    out = tmp_path / "out"
    text = _good_result(out)
    assert main(["run", str(_truncated(tmp_path / "bad.mcap")), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the earlier result there is kept" in err
    assert f"failure report: {tmp_path / 'out.failed' / 'report.html'}" in err
    assert (out / "result.json").read_text() == text
    failed = json.loads((tmp_path / "out.failed" / "result.json").read_text())
    assert failed["status"] == "failed" and "bad.mcap" in failed["error"]["message"]
    assert not list(tmp_path.glob(".out*"))
    # again: the earlier failure report is replaced, the good result still kept
    assert main(["run", str(_truncated(tmp_path / "bad.mcap")), "-o", str(out)]) == 2
    assert (out / "result.json").read_text() == text
    # --force: the failure replaces the result, as asked
    assert main(["run", str(tmp_path / "bad.mcap"), "-o", str(out), "--force"]) == 2
    assert json.loads((out / "result.json").read_text())["status"] == "failed"


# --- 2. output places checked before the computation ---------------------------------------------

def _bad_places(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    return {"proc": (Path("/proc/scan2cage_out"), "cannot write there"),
            "long name": (tmp_path / ("n" * 300), "longer than the 255"),
            "file as parent": (blocker / "out", "cannot write there"),
            "current folder": (Path("."), "the current folder")}


@pytest.mark.parametrize("case", ["proc", "long name", "file as parent", "current folder"])
@pytest.mark.parametrize("command", ["bounds", "run", "batch"])
def test_unusable_places_are_refused_before_the_computation(tmp_path, capsys, monkeypatch,
                                                            no_computation, case, command):
    if command == "batch" and case == "current folder":
        pytest.skip("batch adds to its folder; the current one is fine")
    monkeypatch.chdir(tmp_path)
    target, expected = _bad_places(tmp_path)[case]
    log = STAR if command != "batch" else SAMPLE
    assert main([command, str(log), "-o", str(target)]) == 2
    assert expected in _one_error_line(capsys, command)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing left behind


def test_batch_into_an_existing_file_is_refused(tmp_path, capsys, no_computation):
    target = tmp_path / "out"
    target.write_text("keep")
    assert main(["batch", str(SAMPLE), "-o", str(target)]) == 2
    assert "exists and is not a folder" in _one_error_line(capsys, "batch")
    assert target.read_text() == "keep"


def test_batch_into_a_folder_of_the_users_files_is_refused(tmp_path, capsys, no_computation):
    """batch adds index.html, summary.csv, objects/… to OUT: a folder of the user's own files
    is refused (before anything is written), unless --force."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "index.html").write_text("my home page\n")
    assert main(["batch", str(SAMPLE), "-o", str(folder)]) == 2
    line = _one_error_line(capsys, "batch")
    assert str(folder) in line and "--force" in line and "'index.html'" in line
    assert sorted(p.name for p in folder.iterdir()) == ["index.html"]
    assert (folder / "index.html").read_text() == "my home page\n"


@pytest.mark.parametrize("earlier", ["marker", "summary", "interrupted", "forced"])
def test_batch_goes_on_in_its_own_earlier_output(tmp_path, earlier):
    """An earlier batch output (its marker; the summary.json or the .locks/ of an older
    version) is accepted and marked; so is any folder with force."""
    from scan2cage.output import prepare_output_root

    out = tmp_path / "out"
    out.mkdir()
    if earlier == "marker":
        (out / MARKER).write_text("batch\n")
    elif earlier == "summary":
        (out / "summary.json").write_text('{"schema": "scan2cage.dataset/1"}')
    elif earlier == "interrupted":
        (out / ".locks").mkdir()
    else:
        (out / "notes.txt").write_text("mine\n")
    assert prepare_output_root(out, "batch", force=earlier == "forced") == out
    assert (out / MARKER).read_text() == "batch\n"
    with pytest.raises(InvalidInput, match="not a scan2cage batch output"):
        (tmp_path / "other").mkdir()
        (tmp_path / "other" / MARKER).write_text("run\n")  # a run output is not a batch's
        prepare_output_root(tmp_path / "other", "batch")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_an_unwritable_folder_is_refused(tmp_path, capsys, no_computation):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    assert main(["bounds", str(STAR), "-o", str(locked / "out")]) == 2
    assert "Permission denied" in _one_error_line(capsys, "bounds")


def _mount_tmpfs(where: Path, options: str) -> bool:
    where.mkdir()
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                          capture_output=True).returncode == 0


@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 kB file system (tmpfs): a full disk after a few writes."""
    where = tmp_path / "disk"
    if not _mount_tmpfs(where, "size=64k"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield where
    subprocess.run(["umount", "-l", str(where)], check=True)


@pytest.fixture
def read_only_disk(tmp_path):
    where = tmp_path / "ro"
    if not _mount_tmpfs(where, "ro,size=64k"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield where
    subprocess.run(["umount", "-l", str(where)], check=True)


def test_a_read_only_file_system_is_refused_before_the_computation(read_only_disk, tmp_path,
                                                                     capsys, no_computation):
    inner = _dumbbell_file(tmp_path / "in.geojson")
    assert main(["cage", "--inner", str(inner), "--fingers", "2",
                 "--json", str(read_only_disk / "r.json")]) == 2
    assert "Read-only file system" in _one_error_line(capsys, "cage")
    assert main(["bounds", str(STAR), "-o", str(read_only_disk / "b")]) == 2
    assert "Read-only file system" in _one_error_line(capsys, "bounds")


def test_a_full_disk_is_one_line_and_leaves_nothing(tiny_disk, tmp_path, capsys):
    inner = _dumbbell_file(tmp_path / "in.geojson")
    (tiny_disk / "filler").write_bytes(b"\0" * 60_000)  # one 4 kB page left
    out = tiny_disk / "r"
    assert main(["cage", "--inner", str(inner), "--fingers", "2", "--json", str(out / "r.json"),
                 "--plot", str(out / "r.png"), "--save", str(out / "m.npz")]) == 2
    assert "No space left on device" in _one_error_line(capsys, "cage")
    assert not out.exists() or not any(out.iterdir())
    assert main(["bounds", str(STAR), "-o", str(tiny_disk / "b")]) == 2
    assert "No space left on device" in _one_error_line(capsys, "bounds")
    assert sorted(p.name for p in tiny_disk.iterdir()) in (["filler"], ["filler", "r"])


def test_a_full_disk_while_writing_bounds_is_one_line(tmp_path, capsys, monkeypatch):
    """Simulated: the figure's write raises ENOSPC (the tmpfs test does it for real)."""
    def full(bounds, path):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(scan2cage.report.bounds_files, "plot_bounds", full)
    assert main(["bounds", str(STAR), "-o", str(tmp_path / "b")]) == 2
    line = _one_error_line(capsys, "bounds")
    assert f"{tmp_path / 'b'}: cannot write it (No space left on device)" in line
    assert list(tmp_path.iterdir()) == []


def test_a_245_byte_name_works_and_temporaries_stay_legal(tmp_path, capsys):
    inner = _dumbbell_file(tmp_path / "in.geojson")
    name = "r" * 240 + ".json"
    assert main(["cage", "--inner", str(inner), "--fingers", "2",
                 "--json", str(tmp_path / name)]) == 0
    assert json.loads((tmp_path / name).read_text())["schema"] == "scan2cage.cage/1"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["in.geojson", name])


@pytest.mark.parametrize("plot, expected", [("p.txt", "must be a .png file"),
                                            ("p", "must be a .png file"),
                                            ("folder.png", "is a folder")])
def test_bad_plot_paths_are_refused_and_nothing_is_written(tmp_path, capsys, no_computation,
                                                           plot, expected):
    inner = _dumbbell_file(tmp_path / "in.geojson")
    (tmp_path / "folder.png").mkdir()
    assert main(["cage", "--inner", str(inner), "--fingers", "2", "--json",
                 str(tmp_path / "r.json"), "--save", str(tmp_path / "m.npz"),
                 "--plot", str(tmp_path / plot)]) == 2
    assert expected in _one_error_line(capsys, "cage")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.png", "in.geojson"]


def test_the_same_file_twice_is_refused(tmp_path, capsys, no_computation):
    inner = _dumbbell_file(tmp_path / "in.geojson")
    assert main(["cage", "--inner", str(inner), "--fingers", "2", "--json",
                 str(tmp_path / "x.npz"), "--save", str(tmp_path / "x.npz")]) == 2
    assert "the same file" in _one_error_line(capsys, "cage")


def test_json_dash_is_standard_output(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    inner = _dumbbell_file(tmp_path / "in.geojson")
    assert main(["cage", "--inner", str(inner), "--fingers", "2", "--json", "-"]) == 0
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert doc["schema"] == "scan2cage.cage/1" and len(doc["caging_sets"]) == 1
    assert "caging sets for 2 fingers" in out.err  # the summary moved to stderr
    assert not (tmp_path / "-").exists()


def test_write_files_is_all_or_nothing(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("old a")

    def full(path: Path) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    with pytest.raises(InvalidInput, match=r"b\.txt: cannot write it \(No space left on device"):
        write_files({a: lambda p: p.write_text("new a"), b: full})
    assert a.read_text() == "old a" and sorted(tmp_path.iterdir()) == [a]
    b.mkdir()  # a move that fails after the first target was moved: the first is restored
    with pytest.raises(InvalidInput, match=r"b\.txt: cannot write it"):
        write_files({a: lambda p: p.write_text("new a"), b: lambda p: p.write_text("b")})
    assert a.read_text() == "old a" and sorted(tmp_path.iterdir()) == [a, b]
    assert list(b.iterdir()) == []
