"""3D C-space runs (finger radius 10 mm): where ``run``'s time goes on the 3D sample logs.

Runs ``scan2cage run`` on each log as its own process (like a user) and prints, from its
result.json, the stage times, CoACD's seconds per bound, the C⁻ mesh's faces, the pieces,
C⁺'s volume against the voxel C⁺ (the ratio < 1: tighter), the cells and the audit.

Measured on the shared 2-core machine (load 3–5 from other jobs; wall seconds, numba
caches warm), before = CoACD on the voxel C⁻ and C⁺ meshes, after = C⁺ from the P⁺
pieces grown by r and CoACD on C⁻ simplified by two voxels:

| log | run before | run after | CoACD before | CoACD after (C⁻ + P⁺) | C⁺ / voxel C⁺ |
|---|---|---|---|---|---|
| torus_lidar3d_ring4_table | 250 s | 111 s | 210 s | 57 + 18 s | 0.93 |
| mug_depth16_ring6_table | 866 s* | 321 s | 772 s* | 215 + 46 s | 0.92 |

(* the mug's before run also compiled the numba kernels of the depth path and ran at a
load of 5–6; the simplify stage alone on the torus's own meshes, same load, one after
the other: before 216 s wall / 79 s CPU, after 113 s wall / 70 s CPU.)

    python3 benchmarks/bench_cspace3d.py [--logs NAME ...] [--radius 0.01]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "datasets" / "sample"
LOGS = ("torus_lidar3d_ring4_table", "mug_depth16_ring6_table")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", nargs="+", default=list(LOGS))
    parser.add_argument("--radius", type=float, default=0.01)
    args = parser.parse_args()
    print("| log | wall (s) | simplify (s) | CoACD C⁻ / C⁺ side (s) | C⁻ faces | pieces C⁻ / C⁺ "
          "| C⁺ vol / voxel C⁺ | C⁻ vol lost | cage (s) | cells | sets | audit |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.logs:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / name
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "scan2cage", "run", str(SAMPLE / f"{name}.mcap"),
                            "-o", str(out), "--finger-radius", str(args.radius)], cwd=REPO,
                           capture_output=True, check=False)
            wall = time.perf_counter() - t0
            doc = json.loads((out / "result.json").read_text())
        t = doc["timings_s"]
        fam = doc.get("family") or {}
        n = fam.get("notes") or {}
        coacd, inner, outer = n.get("coacd", {}), n.get("inner", {}), n.get("outer", {})
        audit = doc.get("audit")
        print(f"| {name} | {wall:.0f} | {t.get('simplify', 0):.0f} | "
              f"{coacd.get('inner_seconds', float('nan')):.0f} / "
              f"{coacd.get('outer_seconds', float('nan')):.0f} | "
              f"{inner.get('mesh', {}).get('faces_read')} | {fam.get('inner_pieces')} / "
              f"{fam.get('outer_pieces')} | {1 + outer.get('fraction_gained', float('nan')):.3f} "
              f"| {100 * inner.get('fraction_lost', float('nan')):.1f} % | "
              f"{t.get('cage', 0):.0f} | {doc.get('cells')} | {doc['cage']['count']} | "
              f"{'pass' if audit and audit['passed'] else audit and 'FAIL'} |")


if __name__ == "__main__":
    main()
