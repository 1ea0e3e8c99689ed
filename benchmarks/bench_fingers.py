"""Fingers with a radius on the 2D sample logs: the C-space step and the solver's cost.

Targets (the finger-radius issue): with r = 10 mm, ``cage`` on each 2D sample log stays
under 5 s at φ = 2 and 30 s at φ = 3. For each log the bounds are carved as ``run``
resolves them (the log's declared assumptions, derived voxel size), dilated into C⁻/C⁺
with the surface barriers, simplified (τ = min(voxel, r/10)), then caged. The table gives
the vertex counts before and after simplification (a count, beside the time), the cells,
and the caging sets for the family — and, at r = 0, what point fingers get.

    python3 benchmarks/bench_fingers.py [--radius 0.01] [--fingers 2 3] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from scan2cage.api import cage, family_from_polygons
from scan2cage.app.config import LogFacts, resolve_config, settings_from
from scan2cage.errors import InvalidInput
from scan2cage.geometry.simplify_planar import simplify_bounds
from scan2cage.ingest.loader import open_range_log
from scan2cage.perception.cspace_planar import planar_cspace
from scan2cage.perception.grid import grid_polygons
from scan2cage.perception.pipeline import compute_bounds

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"


def _config(log: Path, radius: float):
    """The run's configuration of a 2D log (None for other logs)."""
    try:
        with open_range_log(log, dimension=2) as src:
            gen = json.loads(src.report.ground_truth["generation.json"])
    except InvalidInput:
        return None
    return resolve_config(settings_from({"finger_radius": radius}), LogFacts(2, "range", gen))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--radius", type=float, default=0.01)
    parser.add_argument("--fingers", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--only", nargs="+")
    args = parser.parse_args()
    logs = [p for p in sorted(SAMPLE.glob("*.mcap"))
            if not args.only or p.stem in args.only]
    print(f"## r = {args.radius} m: C-space step and caging, per 2D sample log")
    print("| log | bounds (s) | C-space (s) | elements used / all | C⁻ vertices raw → "
          "simplified | C⁺ vertices | φ | cells | time (s) | family sets | point-finger sets |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for log in logs:
        cfg = _config(log, args.radius)
        if cfg is None:
            continue
        t0 = time.perf_counter()
        b = compute_bounds(log, assumptions=cfg.assumptions)
        t1 = time.perf_counter()
        inner, outer = grid_polygons(b.inner, b.roi), grid_polygons(b.outer, b.roi)
        cs = planar_cspace(inner, outer, args.radius, b.surface)
        t2 = time.perf_counter()
        simple = simplify_bounds(cs.inner, cs.outer, cfg.simplify_tolerance)
        point = simplify_bounds(inner, outer, cfg.assumptions.voxel_size)
        for phi in args.fingers:
            if simple.inner.is_empty:
                sets, cells, spent = 0, 0, 0.0
            else:
                t3 = time.perf_counter()
                cm = cage(family_from_polygons(simple.inner, simple.outer), phi)
                spent, sets, cells = time.perf_counter() - t3, len(cm.caging_sets), \
                    cm.stats["cells"]
            base = (len(cage(family_from_polygons(point.inner, point.outer), phi).caging_sets)
                    if not point.inner.is_empty else 0)
            print(f"| {log.stem} | {t1 - t0:.2f} | {t2 - t1:.2f} | "
                  f"{cs.stats.get('elements_used', 0)} / {cs.stats.get('elements', 0)} | "
                  f"{simple.inner_vertices[0]} → {simple.inner_vertices[1]} | "
                  f"{simple.outer_vertices[1]} | {phi} | {cells} | {spent:.2f} | {sets} | "
                  f"{base} |")


if __name__ == "__main__":
    main()
