"""Application speed (issue 5): the sample set end to end, ``--jobs 1`` against ``--jobs 2``.

Runs ``scan2cage batch datasets/sample`` from scratch (fresh output folders,
so nothing is up to date) with ``--jobs 1`` and then ``--jobs 2``, each as its
own process like a user would, ``--repeats`` times, and prints the wall time
of each run, the speed-up of each pair and their median (target ≥ 1.8× on
2 cores), and the share of time per pipeline stage summed over the objects
(from their result.json, last ``--jobs 2`` run). The speed of this virtual
machine drifts by ±10 % over minutes, so a pair runs back to back and the
median of the pairs is the figure; one untimed ``--jobs 2`` run first warms
the disk and numba caches. The load average is printed before and after.

    python3 benchmarks/bench_app.py [--sample DIR] [--repeats N] [--keep OUT] [-- batch flags]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def batch(sample: Path, out: Path, jobs: int, extra: list[str]) -> float:
    """Wall seconds of one batch run in a fresh process."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "scan2cage", "batch", str(sample), "-o",
                           str(out), "--jobs", str(jobs), *extra], cwd=REPO,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 1, 3):
        raise SystemExit(f"batch failed ({done.returncode}):\n{done.stderr}")
    print(f"--jobs {jobs}: {done.stdout.strip().splitlines()[0]}")
    return wall


def stage_table(out: Path) -> None:
    totals: dict[str, float] = defaultdict(float)
    per_object = []
    for path in sorted((out / "objects").glob("*/result.json")):
        doc = json.loads(path.read_text())
        per_object.append((doc["object"], doc.get("run_time_s", 0.0), doc["status"],
                           (doc.get("caging_space") or {}).get("path", "–"), doc.get("cells")))
        for stage, seconds in (doc.get("timings_s") or {}).items():
            totals[stage] += seconds
    whole = sum(totals.values()) or 1.0
    print("\n| stage | seconds (sum over objects) | share |\n| --- | ---: | ---: |")
    for stage, seconds in sorted(totals.items(), key=lambda kv: -kv[1]):
        print(f"| {stage} | {seconds:.1f} | {100 * seconds / whole:.0f} % |")
    print("\n| object | run time (s) | caged | cells | status |\n| --- | ---: | --- | ---: | --- |")
    for name, seconds, status, path, cells in sorted(per_object, key=lambda r: -r[1]):
        print(f"| {name} | {seconds:.1f} | {path} | {cells} | {status} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=Path, default=REPO / "datasets" / "sample")
    parser.add_argument("--repeats", type=int, default=3, help="pairs of runs (default 3)")
    parser.add_argument("--keep", type=Path, help="keep the last --jobs 2 output here")
    parser.add_argument("extra", nargs="*", help="flags passed on to scan2cage batch")
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs; load before: {os.getloadavg()}")
    work = Path(tempfile.mkdtemp(prefix="bench-app-"))
    pairs = []
    try:
        batch(args.sample, work / "warm-up", 2, args.extra)
        for _ in range(args.repeats):
            shutil.rmtree(work, ignore_errors=True)
            one = batch(args.sample, work / "jobs1", 1, args.extra)
            two = batch(args.sample, work / "jobs2", 2, args.extra)
            pairs.append((one, two))
        print(f"load after: {os.getloadavg()}")
        print("\n| pair | --jobs 1 wall (s) | --jobs 2 wall (s) | speed-up |\n"
              "| --- | ---: | ---: | ---: |")
        for i, (one, two) in enumerate(pairs, 1):
            print(f"| {i} | {one:.1f} | {two:.1f} | {one / two:.2f}× |")
        ratios = sorted(one / two for one, two in pairs)
        print(f"\nspeed-up of --jobs 2 over --jobs 1, median of {len(pairs)} pairs: "
              f"{statistics.median(ratios):.2f}× (range {ratios[0]:.2f}–{ratios[-1]:.2f}×; "
              "target ≥ 1.8×)")
        stage_table(work / "jobs2")
        if args.keep:
            shutil.rmtree(args.keep, ignore_errors=True)
            shutil.copytree(work / "jobs2", args.keep)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
