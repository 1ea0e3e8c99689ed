"""How OpenMP's idle threads waiting affects the solver, on a quiet and on a busy machine.

The solver alternates short parallel batches of QPs with sequential search
(``cage/propagate.py``). GNU OpenMP's default lets idle threads spin between the
batches; scan2cage sets ``OMP_WAIT_POLICY=PASSIVE`` when imported (they sleep).
Each row solves the same family (a 2D sample log's C-space family, r = 10 mm) in a
fresh process with one policy, with ``--busy K`` background processes burning CPU
beside it (a batch job or another user on the machine), and gives the wall time, the
CPU time of the solving process, and both as ratios to the sleeping policy.

    python3 benchmarks/bench_threads.py [--log dumbbell_ring8] [--fingers 2] \
        [--busy 0 2] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICIES = {  # name: environment changes
    "sleeping (default)": {"OMP_WAIT_POLICY": "PASSIVE"},
    "spinning": {"OMP_WAIT_POLICY": "ACTIVE"},
    "one thread": {"NUMBA_NUM_THREADS": "1"},
}

_CHILD = r"""
import json, sys, time
sys.path.insert(0, {bench!r})
from bench_fingers import _config
from scan2cage.api import cage, family_from_polygons
from scan2cage.geometry.simplify_planar import simplify_bounds
from scan2cage.perception.grid import grid_polygons
from scan2cage.perception.cspace_planar import planar_cspace
from scan2cage.perception.pipeline import compute_bounds
from pathlib import Path
log = Path({log!r})
cfg = _config(log, 0.01)
b = compute_bounds(log, assumptions=cfg.assumptions)
cs = planar_cspace(grid_polygons(b.inner, b.roi), grid_polygons(b.outer, b.roi), 0.01, b.surface)
simple = simplify_bounds(cs.inner, cs.outer, cfg.simplify_tolerance)
family = family_from_polygons(simple.inner, simple.outer)
cage(family, {phi})  # compile or load the kernels: not timed
runs = []
for _ in range({repeat}):
    t, c = time.perf_counter(), time.process_time()
    cm = cage(family, {phi})
    runs.append((time.perf_counter() - t, time.process_time() - c))
wall, cpu = sorted(runs)[len(runs) // 2]  # the median run by wall time
print(json.dumps({{"wall": wall, "cpu": cpu, "edges": cm.stats["edges_solved"],
                  "cells": cm.stats["cells"], "sets": len(cm.caging_sets)}}))
"""


def _burn() -> None:
    while True:
        pass


def _solve(log: Path, phi: int, repeat: int, env_changes: dict[str, str]) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY",
                                                            "NUMBA_NUM_THREADS")}
    env.update(env_changes)
    code = _CHILD.format(bench=str(ROOT / "benchmarks"), log=str(log), phi=phi, repeat=repeat)
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                         capture_output=True, text=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", default="dumbbell_ring8")
    parser.add_argument("--fingers", type=int, default=2)
    parser.add_argument("--busy", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--repeat", type=int, default=3, help="solves per row (median shown)")
    args = parser.parse_args()
    log = ROOT / "datasets" / "sample" / f"{args.log}.mcap"
    print(f"## {args.log}, φ = {args.fingers}, {os.cpu_count()} cores")
    print("| busy processes | waiting | wall (s) | CPU (s) | wall / sleeping | CPU / sleeping | "
          "edges solved | caging sets |")
    print("|---|---|---|---|---|---|---|---|")
    for busy in args.busy:
        burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(busy)]
        for b in burners:
            b.start()
        time.sleep(0.5)
        try:
            rows = {name: _solve(log, args.fingers, args.repeat, env)
                    for name, env in POLICIES.items()}
        finally:
            for b in burners:
                b.terminate()
        ref = rows["sleeping (default)"]
        for name, r in rows.items():
            print(f"| {busy} | {name} | {r['wall']:.2f} | {r['cpu']:.2f} | "
                  f"{r['wall'] / ref['wall']:.2f} | {r['cpu'] / ref['cpu']:.2f} | "
                  f"{r['edges']} | {r['sets']} |")


if __name__ == "__main__":
    main()
