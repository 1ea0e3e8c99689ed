"""Fingers with a radius on the 2D sample logs: the C-space step and the solver's cost.

Targets (the finger-radius issue): with r = 10 mm, ``cage`` on each 2D sample log stays
under 5 s at φ = 2 and 30 s at φ = 3. For each log the bounds are carved as ``run``
resolves them (the log's declared assumptions, derived voxel size), dilated into C⁻/C⁺
with the surface barriers, simplified as ``run`` does (τ = min(voxel, r/10), widened to
the roadmap budget ``RUN_ROADMAP_VERTICES``), then caged. The table gives
the vertex counts before and after simplification (a count, beside the time), the cells
and roadmap vertices, and the caging sets for the family — and, at r = 0 and φ = 2, what
point fingers get.

    python3 benchmarks/bench_fingers.py [--radius 0.01] [--fingers 2 3] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from scan2cage.api import cage, family_from_polygons
from scan2cage.app.config import LogFacts, resolve_config, settings_from
from scan2cage.app.space_planar import simplify_for_roadmap
from scan2cage.errors import InvalidInput
from scan2cage.geometry.family import BOX_MARGIN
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
    print("| log | bounds (s) | C-space (s) | elements used / all | φ | τ (mm) | C⁻ vertices "
          "raw → simplified | C⁺ vertices | cells | roadmap vertices | time (s) | family sets "
          "| point-finger sets |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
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
        for phi in args.fingers:  # simplified as `run` does: widened to the roadmap budget
            simple = simplify_for_roadmap(cs.inner, cs.outer, cfg.simplify_tolerance, phi,
                                          "pairwise", BOX_MARGIN).simplified
            point = simplify_for_roadmap(inner, outer, cfg.assumptions.voxel_size, phi,
                                         "pairwise", BOX_MARGIN, widen=False).simplified
            sets, cells, vertices, spent = 0, 0, 0, 0.0
            if not simple.inner.is_empty:
                t3 = time.perf_counter()
                cm = cage(family_from_polygons(simple.inner, simple.outer), phi)
                spent, sets = time.perf_counter() - t3, len(cm.caging_sets)
                cells, vertices = cm.stats["cells"], cm.stats["vertices"]
            base = "—"  # point fingers: only for φ = 2 (at φ = 3 their fine family is slow)
            if phi == 2:
                base = (len(cage(family_from_polygons(point.inner, point.outer), phi)
                            .caging_sets) if not point.inner.is_empty else 0)
            print(f"| {log.stem} | {t1 - t0:.2f} | {t2 - t1:.2f} | "
                  f"{cs.stats.get('elements_used', 0)} / {cs.stats.get('elements', 0)} | "
                  f"{phi} | {1e3 * simple.tolerance_m:.2f} | "
                  f"{simple.inner_vertices[0]} → {simple.inner_vertices[1]} | "
                  f"{simple.outer_vertices[1]} | {cells} | {vertices} | {spent:.2f} | {sets} | "
                  f"{base} |")


if __name__ == "__main__":
    main()
