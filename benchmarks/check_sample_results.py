"""No behaviour change: rerun sample logs and compare with the committed ``reports/objects``.

Each selected log of ``datasets/sample`` is run again with ``scan2cage run``
(default settings, as the README's batch runs them) into a fresh folder, and
its ``result.json`` is compared with ``reports/objects/NAME/result.json``:
status, caging space, cells, the audit's verdict, the family's and P⁻'s
caging sets (count; each set's d*, lower d, margin, vertices, representative),
the top-level keys, the timing keys and the warnings. Floats are compared to
a relative 1e-9 (the solver's certified gap is 1e-10). Prints one line per
log and exits 1 when any differs.

    python3 benchmarks/check_sample_results.py [NAME ...] [--sample DIR] [--reports DIR]

Without names: the fast 2D logs and one slice log (the 3D logs take minutes).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
FAST = ("dumbbell_ring8", "star_ring6", "peanut_ring8", "key_fine_ring12",
        "l_bracket_depth16_random5_posenoise")
_REL = 1e-9
_SET_FIELDS = ("id", "max_dispersion", "max_dispersion_at_least", "min_dispersion", "margin",
               "vertices", "representative")


def _close(a: Any, b: Any) -> bool:
    """Equal, with floats (also nested in lists) equal to a relative ``_REL``."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            return a is b
        return math.isclose(a, b, rel_tol=_REL, abs_tol=1e-12)
    return a == b


def _sets(doc: dict[str, Any], key: str) -> list[dict[str, Any]]:
    return [{f: s.get(f) for f in _SET_FIELDS} for s in (doc.get(key) or {}).get("caging_sets", [])]


def _facts(doc: dict[str, Any]) -> dict[str, Any]:
    """What must not change between two runs of the same log and settings."""
    audit = doc.get("audit") or {}
    return {"status": doc.get("status"),
            "caging space": (doc.get("caging_space") or {}).get("path"),
            "slice height": (doc.get("caging_space") or {}).get("z_m"),
            "cells": doc.get("cells"),
            "audit": [audit.get("passed"), audit.get("formations_checked"),
                      audit.get("true_sets"), audit.get("true_sets_found")],
            "family sets": _sets(doc, "cage"), "P⁻ sets": _sets(doc, "cage_inner"),
            "keys": sorted(doc), "timing keys": sorted(doc.get("timings_s") or {}),
            "warnings": [[w["stage"], w["message"]] for w in doc.get("warnings", [])]}


def compare(new: dict[str, Any], old: dict[str, Any]) -> list[str]:
    """The names of the facts that differ between two result documents."""
    a, b = _facts(new), _facts(old)
    return [k for k in a if not _close(a[k], b[k])]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(FAST))
    parser.add_argument("--sample", type=Path, default=REPO / "datasets" / "sample")
    parser.add_argument("--reports", type=Path, default=REPO / "reports" / "objects")
    args = parser.parse_args()
    bad = 0
    with tempfile.TemporaryDirectory(prefix="check-sample-") as work:
        for name in args.names:
            out = Path(work) / name
            t0 = time.perf_counter()
            done = subprocess.run([sys.executable, "-m", "scan2cage", "run",
                                   str(args.sample / f"{name}.mcap"), "-o", str(out)],
                                  cwd=REPO, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if not (out / "result.json").is_file():
                print(f"{name}: no result.json (exit {done.returncode}): "
                      f"{done.stderr.strip()[-300:]}")
                bad += 1
                continue
            new = json.loads((out / "result.json").read_text())
            old = json.loads((args.reports / name / "result.json").read_text())
            diff = compare(new, old)
            bad += bool(diff)
            print(f"{name}: {'DIFFERS in ' + ', '.join(diff) if diff else 'same'} "
                  f"({new['cage']['count']} family sets, "
                  f"{new['cage_inner']['count']} for P⁻ alone, "
                  f"{(new.get('caging_space') or {}).get('path')}, {wall:.1f} s)", flush=True)
    print(f"{len(args.names) - bad} of {len(args.names)} logs give the committed results")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
