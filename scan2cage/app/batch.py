"""Every log in a folder tree, in parallel processes or on a Dask cluster, resumably.

Each object gets its own folder ``OUT/objects/<name>/``, written by
:func:`~scan2cage.app.pipeline.run_object` into a temporary sibling and
renamed into place, so an interrupted batch leaves finished objects intact
and unfinished ones absent. A worker holds an exclusive lock
(``OUT/.locks/<name>.lock``, ``flock``) while it computes an object, and
checks again under the lock whether the result is up to date — so two
workers, even of two batches started at once, never compute or write the
same object. A 3D range log that records no region of interest (and is given
no ``--roi`` or ``--object``) whose scene holds K > 1 objects on its support
plane is K objects, ``<log>__object1`` … ``<log>__objectK`` (largest first, the
numbering of ``run --object K``), each with its object number in its settings;
the count is kept in ``OUT/.scenes/`` by the log's fingerprint, so a rerun
does not search the scene again; when the count changes, the folders the log no longer
produces are removed. A result is up to date when its fingerprint (input bytes,
settings, scan2cage version) matches and it did not fail. A failing log
becomes a failure row; a worker that dies becomes one too. Local workers
run their libraries single-threaded (parallelism is across objects); the
logs expected to take longest go first (:func:`expected_seconds`), so no long one
starts last. The dataset report is written at the end.
"""

from __future__ import annotations

import fcntl
import glob
import hashlib
import json
import multiprocessing
import os
import re
import shutil
import signal
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scan2cage.app.fingerprint import fingerprint, stored_fingerprint
from scan2cage.errors import InvalidInput
from scan2cage.ingest.source import ROSBAG_SUFFIXES
from scan2cage.kernel_cache import quiet_numba_threading
from scan2cage.output import prepare_output_root, temp_prefix

__all__ = ["BatchSummary", "batch_objects", "expected_seconds", "find_logs", "print_summary",
           "process_object", "run_batch", "scene_object_count"]

_KEEP = ("ok", "audit_failed")  # stored statuses that count as done
#: Rough seconds per megabyte of log by its costliest data type, measured on the sample set
#: (benchmarks/bench_app.py): a 3D cloud goes on to CoACD and 3D caging, a few kB of
#: LaserScans to planar caging. Only the order of the work depends on these.
#: The log files a batch picks up: MCAP, rosbag2 (sqlite3) and ROS 1 bags.
LOG_SUFFIXES = (".mcap", *ROSBAG_SUFFIXES)
_SECONDS_PER_MB = {"sensor_msgs/PointCloud2": 8.0, "sensor_msgs/LaserScan": 50.0,
                   "sensor_msgs/CompressedImage": 2.0, "sensor_msgs/Image": 1.0}
#: Thread pools of the libraries below us (numba prange, OpenMP in CoACD, BLAS): one
#: thread each in a worker, so N workers share N cores instead of oversubscribing them.
#: Seconds to wait for the Dask scheduler before saying it cannot be reached.
_DASK_CONNECT_S = 10
_THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                "MKL_NUM_THREADS")


@dataclass(frozen=True)
class BatchSummary:
    """One row per object (see ``dataset_report.summary_row``) plus how each was obtained;
    ``counts`` also holds how many logs they came from."""

    rows: list[dict[str, Any]]
    index: Path
    wall_s: float
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        """0: all ok; 1: some log failed; 3: some audit failed (a soundness bug)."""
        if self.counts.get("audit_failed"):
            return 3
        return 1 if self.counts.get("failed") else 0


def find_logs(root: str | Path) -> list[tuple[str, Path]]:
    """(object name, path) of every log (``*.mcap``, ``*.db3``, ``*.bag``) under ``root``;
    names are unique folder names.

    >>> import tempfile
    >>> root = Path(tempfile.mkdtemp())
    >>> for p in ("a.mcap", "sub/a.mcap", "sub__a.mcap", "notes.txt"):
    ...     (root / p).parent.mkdir(exist_ok=True); _ = (root / p).write_bytes(b"")
    >>> names = [n for n, _ in find_logs(root)]
    >>> names[0], [n.split("-")[0] for n in names[1:]], len(set(names))
    ('a', ['sub__a', 'sub__a'], 3)
    """
    root = Path(root)
    if not root.is_dir():
        raise InvalidInput(f"{root}: not a folder")
    paths = sorted(p for p in root.rglob("*") if p.suffix in LOG_SUFFIXES and p.is_file())
    plain = {p: "__".join(p.relative_to(root).with_suffix("").parts) for p in paths}
    clashes = {n for n in plain.values() if list(plain.values()).count(n) > 1}
    out = []
    for p, n in plain.items():
        if n in clashes:
            n += "-" + hashlib.sha256(str(p.relative_to(root)).encode()).hexdigest()[:8]
        out.append((n, p))
    return out


def scene_object_count(log: Path, settings: dict[str, Any]) -> int:
    """How many objects a batch makes of ``log``: the objects on the support plane of a 3D
    range log that records no ROI, when the settings give no ROI and choose no object;
    else 1.

    The search is the bounds' own (``scene_objects_of`` with the run's frame, topics, reach
    and TF gap), so object k here is object k of ``run --object k``. A log whose probe or
    search fails counts 1: its run reports why.
    """
    if any(settings.get(k, {}).get("value") is not None for k in ("roi", "scene_object")):
        return 1
    from scan2cage.app.config import resolve_config
    from scan2cage.app.probe import probe_log
    from scan2cage.perception.pipeline import scene_objects_of

    try:
        facts, _ = probe_log(log, settings)
        if facts.dimension != 3 or facts.kind != "range" or facts.scene_roi is not None:
            return 1
        cfg = resolve_config(settings, facts)
        gap = None if cfg.max_tf_gap is None else round(cfg.max_tf_gap * 1e9)
        scene = scene_objects_of(log, cfg.fixed_frame, cfg.topics, cfg.max_range, gap)
    except Exception:  # bad settings, a damaged log, no plane: the log's own run says so
        return 1
    return len(scene.objects)


def _stored_count(out_root: Path, name: str, log: Path, settings: dict[str, Any],
                  fp: dict[str, str]) -> int:
    """``scene_object_count``, kept in ``OUT/.scenes/<name>.json`` by the log's
    fingerprint (a scene search reads the whole log)."""
    cache = out_root / ".scenes" / f"{name}.json"
    try:
        stored = json.loads(cache.read_text())
        if stored["digest"] == fp["digest"]:
            return int(stored["objects"])
    except (OSError, ValueError, TypeError, KeyError):
        pass
    count = scene_object_count(log, settings)
    try:  # only a cache: a write that fails costs one more search next time
        cache.parent.mkdir(exist_ok=True)
        tmp = cache.with_name(f".{name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"digest": fp["digest"], "objects": count}) + "\n")
        os.replace(tmp, cache)
    except OSError:
        pass
    return count


def batch_objects(logs: list[tuple[str, Path]], settings: dict[str, Any],
                  fps: dict[str, dict[str, str]], out_root: Path,
                  ) -> dict[str, tuple[Path, dict[str, Any], dict[str, str]]]:
    """Every object a batch computes, by name: (log, settings, fingerprint).

    One per log, except a log whose scene holds K > 1 objects (``scene_object_count``):
    ``<name>__object1`` … ``<name>__objectK``, each with ``scene_object`` = k in its
    settings and so in its fingerprint. ``fps``: each log's fingerprint. A name another
    log already has gets a hash suffix, as in ``find_logs``.
    """
    taken = {name for name, _ in logs}
    out: dict[str, tuple[Path, dict[str, Any], dict[str, str]]] = {}
    for name, path in logs:
        count = _stored_count(out_root, name, path, settings, fps[name])
        if count <= 1:
            out[name] = (path, settings, fps[name])
            continue
        for k in range(1, count + 1):
            chosen = {**settings, "scene_object": {
                "value": k, "source": f"batch (object {k} of the {count} on the support plane)"}}
            key = f"{name}__object{k}"
            if key in taken:
                key += "-" + hashlib.sha256(f"{path}#{k}".encode()).hexdigest()[:8]
            out[key] = (path, chosen, fingerprint(path, chosen, fps[name]["input_sha256"]))
    return out


def expected_seconds(log: Path, result_json: Path) -> float:
    """How long ``log`` will probably take: its last run time if it was run before (with
    whatever settings), else its size × the cost of its costliest data type (from the MCAP
    summary); 0 when that cannot be read (the log then fails fast or is small)."""
    from mcap.reader import make_reader

    try:
        return float(json.loads(result_json.read_text())["run_time_s"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    try:
        with open(log, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # a damaged log (struct.error, McapError, zstd, ...): only the order
        return 0.0     # depends on this, and the log's own run reports the damage
    names = [s.name.replace("/msg/", "/") for s in (summary.schemas.values() if summary else ())]
    rate = max((_SECONDS_PER_MB.get(n, 0.0) for n in names), default=0.0)
    return rate * log.stat().st_size / 1e6


@contextmanager
def _object_lock(out_root: Path, name: str) -> Iterator[None]:
    locks = out_root / ".locks"
    locks.mkdir(parents=True, exist_ok=True)
    with open(locks / f"{name}.lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _up_to_date(result_json: Path, fp: dict[str, str]) -> bool:
    stored = stored_fingerprint(result_json)
    return bool(stored and stored.get("digest") == fp["digest"] and stored["status"] in _KEEP)


def _row(doc: dict[str, Any], name: str, state: str) -> dict[str, Any]:
    from scan2cage.report.dataset_report import summary_row

    return {**summary_row(doc, f"objects/{name}/report.html"), "state": state}


def _stored_row(out_root: Path, name: str, state: str) -> dict[str, Any]:
    """The row of a stored result; its page is rebuilt from it (this version's page)."""
    from scan2cage.report.object_report import write_object_report

    folder = out_root / "objects" / name
    doc = json.loads((folder / "result.json").read_text())
    write_object_report(folder, doc)
    return _row(doc, name, state)


def _remove_stale(out_root: Path, logs: list[tuple[str, Path]],
                  items: dict[str, Any]) -> list[str]:
    """Remove the folders a log of this batch wrote under a name it no longer gets (its
    scene's object count changed: ``<log>`` became ``<log>__object1…K`` or back); the names.

    A folder counts only when its name is the log's own or one of its ``__objectK`` names
    and its result names a log of the same file name, so another dataset's results in the
    same output are kept. Each is removed under its lock (a concurrent batch may write it).
    """
    objects = out_root / "objects"
    removed = []
    for name, path in logs:
        own = re.compile(re.escape(name) + r"(__object\d+(-[0-9a-f]{8})?)?")
        for folder in sorted(objects.glob(glob.escape(name) + "*")):
            if folder.name in items or not own.fullmatch(folder.name):
                continue
            if _stored_log_name(folder / "result.json") != path.name:
                continue
            with _object_lock(out_root, folder.name):
                shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder.name)
    return removed


def _stored_log_name(result_json: Path) -> str | None:
    """The file name of the log a stored result was computed from, None if unreadable."""
    try:
        doc = json.loads(result_json.read_text())
    except (OSError, ValueError):
        return None
    return Path(doc["log"]).name if isinstance(doc, dict) and isinstance(doc.get("log"), str) \
        else None


def _clean_leftovers(objects: Path, name: str) -> None:
    """Temporary folders of this object left by a killed run (called under its lock)."""
    for old in objects.glob(temp_prefix(name, "old") + "*"):  # killed inside commit_dir:
        if not (objects / name).exists() and (old / name).is_dir():  # the earlier result
            os.replace(old / name, objects / name)
    for pattern in (temp_prefix(name) + "*", temp_prefix(name, "old") + "*"):
        for leftover in objects.glob(pattern):
            shutil.rmtree(leftover, ignore_errors=True)


def process_object(log: str, out_root: str, name: str, settings: dict[str, Any],
                   fp: dict[str, str]) -> dict[str, Any]:
    """Compute one object unless its result is up to date (checked under its lock); its row.

    The unit of work of a batch, for local processes and Dask workers alike; ``fp`` is the
    log's fingerprint, taken once by the batch (hashing a large log is not free).
    """
    from scan2cage.app.edge import library_threads, quiet_library_logs
    from scan2cage.app.pipeline import run_object

    quiet_library_logs()  # a Dask worker's process has no other edge of ours
    root = Path(out_root)
    objects = root / "objects"
    with _object_lock(root, name):
        if _up_to_date(objects / name / "result.json", fp):
            return _stored_row(root, name, "up to date")
        _clean_leftovers(objects, name)
        result = run_object(log, objects / name, settings, name=name, fp=fp,
                            threads=library_threads())
    return _row(result.to_json(), name, "computed")


def _crash_row(exc: BaseException, log: str, out_root: str, name: str,
               settings: dict[str, Any], fp: dict[str, str]) -> dict[str, Any]:
    """A failure result for an object whose worker died (nothing of it was written)."""
    from scan2cage.app.fingerprint import scan2cage_version
    from scan2cage.app.result import RunError, RunResult
    from scan2cage.output import commit_dir, make_temp_dir, write_error
    from scan2cage.report.object_report import write_object_report

    doc = RunResult(object=name, log=str(log), fingerprint=fp, settings=settings,
                    scan2cage_version=scan2cage_version(), status="failed",
                    error=RunError(type(exc).__name__, f"the worker died: {exc}",
                                   expected=False)).to_json()
    root = Path(out_root)
    objects = root / "objects"
    with _object_lock(root, name):
        tmp = make_temp_dir(objects / name)
        try:
            write_object_report(tmp, doc)
            (tmp / "result.json").write_text(json.dumps(doc, indent=1) + "\n")
            commit_dir(tmp, objects / name, "run")
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise write_error(objects / name, exc) from exc
    return _row(doc, name, "computed")


class _Progress:
    """A tqdm bar on a terminal (``bar``), else (``lines``) one line per finished log on
    stderr, else nothing."""

    def __init__(self, total: int, bar: bool, lines: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, disable=not bar, unit="log", desc="batch")
        self.lines = lines and not bar
        self.total, self.count = total, 0

    def done(self, name: str, row: dict[str, Any]) -> None:
        self.count += 1
        self.bar.update(1)
        if self.lines:
            print(f"batch: {self.count}/{self.total} {name}: {row.get('status', '?')}",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        self.bar.close()


def _worker_start() -> None:
    """Worker start-up: SIGINT ignored (a terminal's Ctrl-C reaches every process; the batch
    stops its workers itself), one thread per library pool unless the user set a number,
    no process-shared locks a terminated worker would leak."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    quiet_numba_threading()
    # tqdm, and numba's thread pool when the start method has "fork" in its name, make a
    # multiprocessing lock (a named semaphore) in each worker; a worker stopped by
    # terminate() cannot release it, and the resource tracker reports it leaked
    import threading

    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    multiprocessing.set_start_method("spawn", force=True)  # this worker starts no process
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")
    import numba

    numba.set_num_threads(int(os.environ["NUMBA_NUM_THREADS"]))


def _context() -> multiprocessing.context.BaseContext:
    """forkserver (or spawn): workers start clean, never forked from a threaded parent."""
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    return multiprocessing.get_context(method)


def run_batch(root: str | Path, out_dir: str | Path, settings: dict[str, Any], *,
              jobs: int = 1, dask_scheduler: str | None = None,
              progress: bool = False, lines: bool = False,
              force: bool = False) -> BatchSummary:
    """Process every log under ``root`` into ``out_dir`` and write the dataset report.

    ``jobs`` local processes (1: in this process), or the Dask cluster at
    ``dask_scheduler`` (its workers must see the same file system). ``out_dir`` must be
    new, empty or an earlier batch output unless ``force`` (its files could be overwritten).
    ``progress``: a bar on stderr; else ``lines``: one line per finished log (for logs of a
    batch that runs without a terminal).
    """
    t0 = time.perf_counter()
    if jobs < 1:
        raise InvalidInput(f"--jobs must be at least 1, got {jobs}")
    logs = find_logs(root)
    if not logs:
        raise InvalidInput(f"{root}: no log ({', '.join(LOG_SUFFIXES)}) in this folder tree")
    out = prepare_output_root(out_dir, "batch", force=force)
    (out / "objects").mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, Any]] = {}
    todo = []
    items = batch_objects(logs, settings, {name: fingerprint(path, settings)
                                           for name, path in logs}, out)
    stale = _remove_stale(out, logs, items)
    for name, (path, _, fp) in items.items():
        if _up_to_date(out / "objects" / name / "result.json", fp):
            rows[name] = _stored_row(out, name, "up to date")
        else:
            todo.append((name, path))
    todo.sort(key=lambda item: -expected_seconds(item[1], out / "objects" / item[0]
                                                 / "result.json"))
    bar = _Progress(len(todo), progress, lines)
    args = {name: (str(path), str(out), name, items[name][1], items[name][2])
            for name, path in todo}
    try:
        if dask_scheduler:
            _dask(args, dask_scheduler, rows, bar)
        elif jobs == 1 or len(todo) <= 1:
            for name in args:
                rows[name] = process_object(*args[name])
                bar.done(name, rows[name])
        else:
            _run_pool(args, jobs, rows, bar, out / "objects")
    finally:
        bar.close()
    ordered = [rows[name] for name in items]
    counts = {"logs": len(logs), "objects": len(ordered),
              "computed": sum(r["state"] == "computed" for r in ordered),
              "up_to_date": sum(r["state"] == "up to date" for r in ordered),
              "ok": sum(r["status"] == "ok" for r in ordered),
              "failed": sum(r["status"] == "failed" for r in ordered),
              "audit_failed": sum(r["status"] == "audit_failed" for r in ordered),
              "stale_removed": len(stale)}
    from scan2cage.report.dataset_report import write_dataset_report

    index = write_dataset_report(out)
    return BatchSummary(ordered, index, time.perf_counter() - t0, counts)


def _run_pool(args: dict[str, tuple], jobs: int, rows: dict[str, dict[str, Any]], bar,
              objects: Path) -> None:
    """Every object of ``args`` in local processes, surviving a worker that dies.

    A dead worker (killed, out of memory) breaks the whole pool: the pool is started again
    and the logs that never began run again; those that were running (their temporary
    folder exists) run once more each alone afterwards, so a log that kills its worker
    takes no other log with it and becomes the only failure row.
    """
    pending, suspects = list(args), []
    while pending:
        broken = _pool_round(pending, jobs, args, rows, bar, objects)
        started = [n for n in broken if any(objects.glob(temp_prefix(n) + "*"))]
        if broken and not started:  # the pool itself cannot run (workers die at start-up)
            suspects += broken
            break
        suspects += started
        pending = [n for n in broken if n not in started]
    for name in suspects:
        for exc in _pool_round([name], 1, args, rows, bar, objects).values():
            rows[name] = _crash_row(exc, *args[name])
            bar.done(name, rows[name])


def _pool_round(names: list[str], jobs: int, args: dict[str, tuple],
                rows: dict[str, dict[str, Any]], bar, objects: Path) -> dict[str, BaseException]:
    """Run ``names`` in one process pool; the names whose work the pool's breaking lost."""
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(names)), mp_context=_context(),
                               initializer=_worker_start)
    broken: dict[str, BaseException] = {}
    try:
        futures = {pool.submit(process_object, *args[name]): name for name in names}
        for future in as_completed(futures):
            name = futures[future]
            exc = future.exception()
            if isinstance(exc, BrokenProcessPool):
                broken[name] = exc
                continue
            rows[name] = future.result() if exc is None else _crash_row(exc, *args[name])
            bar.done(name, rows[name])
    except BaseException:  # Ctrl-C: stop every worker now, then remove what they left
        _stop_workers(pool)
        for name in names:
            _clean_unlocked(objects.parent, name)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return broken


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the workers (they ignore SIGINT)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # shutdown clears it
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(timeout=5)


def _clean_unlocked(out_root: Path, name: str) -> None:
    """Remove an object's leftovers unless another batch holds its lock (and is writing)."""
    lock = out_root / ".locks" / f"{name}.lock"
    try:
        with open(lock, "a") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return
            _clean_leftovers(out_root / "objects", name)
    except OSError:
        pass


def _dask(args: dict[str, tuple], address: str, rows: dict[str, dict[str, Any]],
          bar) -> None:
    from distributed import Client
    from distributed import as_completed as dask_completed

    try:
        client = Client(address, timeout=_DASK_CONNECT_S)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise InvalidInput(f"--dask-scheduler {address}: cannot reach the scheduler within "
                           f"{_DASK_CONNECT_S} s ({exc})") from exc
    with client:
        futures = {client.submit(process_object, *a, key=f"scan2cage-{name}-{time.time_ns()}",
                                 pure=False): name for name, a in args.items()}
        for future in dask_completed(list(futures)):
            name = futures[future]
            if future.status == "finished":
                rows[name] = future.result()
            else:
                rows[name] = _crash_row(future.exception(), *args[name])
            bar.done(name, rows[name])


def print_summary(summary: BatchSummary, stream: Any = None) -> None:
    """The batch's outcome in a few lines: counts, failures with their errors, the report
    (on ``stream``, default the standard output at the time of the call)."""
    stream = stream or sys.stdout
    c = summary.counts
    logs = c.get("logs", c["objects"])
    what = f"{logs} logs" if logs == c["objects"] else f"{logs} logs, {c['objects']} objects"
    print(f"{what}: {c['computed']} computed, {c['up_to_date']} up to date; "
          f"{c['ok']} ok, {c['failed']} failed, {c['audit_failed']} failed the soundness audit "
          f"({summary.wall_s:.1f} s)", file=stream)
    for r in summary.rows:
        if r["status"] != "ok":
            print(f"  {r['status']}: {r['object']}: {r['note']}", file=stream)
    if c.get("stale_removed"):
        print(f"  removed {c['stale_removed']} object folders that their logs no longer "
              f"produce (a scene's object count changed)", file=stream)
    print(f"dataset report: {summary.index}", file=stream)
