"""Solver speed (issue 2): fast solver against the plain reference on a non-convex family.

Family: the bundled six-tooth gear with a 3 mm uncertainty band
(datasets/examples/gear_*.geojson, 48 polygon vertices in P⁻ and P⁺ together).
For φ = 2, 3, 4 the table shows the roadmap's size, the work done and the time,
and the speed-up over the plain reference (ordered tuples, every vertex and
every one-finger edge solved by OSQP, no laziness): measured in full where it
takes under ``--naive-budget`` seconds, otherwise timed on a random sample of its
QPs and extrapolated (marked "est.").

    python3 benchmarks/bench_solver.py [--naive-budget 60]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from scan2cage.api import build_complex, load_family
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.reference import _qp_value, reference_dstar
from scan2cage.cage.solver import solve

EXAMPLES = Path(__file__).resolve().parents[1] / "datasets" / "examples"


def naive_estimate(cx, phi: int, samples: int, rng: np.random.Generator) -> tuple[float, int]:
    """Seconds the reference would take, from timing a random sample of its QPs."""
    n, m = cx.n_cells, cx.n_facets
    cells = [(c.A, c.b) for c in cx.cells]
    w = make_dispersion("pairwise", phi).weights
    n_vertices, n_edges = n**phi, n ** (phi - 1) * phi * m
    t0 = time.perf_counter()
    for _ in range(samples):
        _qp_value([cells[c] for c in rng.integers(0, n, phi)], w, cx.dimension)
    per_vertex = (time.perf_counter() - t0) / samples
    t0 = time.perf_counter()
    for _ in range(samples):
        v = list(rng.integers(0, n, phi))
        a, b = cx.facet_cells[rng.integers(0, m)]
        v[0] = None
        cons = [(np.vstack([cells[a][0], cells[b][0]]), np.concatenate([cells[a][1],
                                                                       cells[b][1]]))]
        cons += [cells[c] for c in v[1:]]
        _qp_value(cons, w, cx.dimension)
    per_edge = (time.perf_counter() - t0) / samples
    return per_vertex * n_vertices + per_edge * n_edges, n_vertices + n_edges


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--naive-budget", type=float, default=60.0,
                        help="run the reference in full when its estimate is below this (s)")
    parser.add_argument("--fingers", type=int, nargs="+", default=[2, 3, 4])
    parser.add_argument("--repeat", type=int, default=3, help="fast runs per φ (best is shown)")
    args = parser.parse_args()
    family = load_family(EXAMPLES / "gear_inner.geojson", EXAMPLES / "gear_outer.geojson")
    n_poly = sum(len(p.exterior.coords) - 1 for p in (family.inner_shape, family.outer_shape))
    cx = build_complex(family)
    solve(cx, make_dispersion("pairwise", 2))  # compile / load the kernels once
    print(f"family: gear, {n_poly} polygon vertices (P⁻ + P⁺), {cx.n_cells} cells "
          f"({int(cx.inside_outer.sum())} inside P⁺), {cx.n_facets} facets")
    header = (f"{'φ':>2} {'vertices':>9} {'edges':>9} {'solved':>9} {'skipped':>9} "
              f"{'QPs':>9} {'sets':>5} {'fast s':>8} {'naive QPs':>10} {'naive s':>10} "
              f"{'speed-up':>9}")
    print(header)
    print("-" * len(header))
    rng = np.random.default_rng(0)
    for phi in args.fingers:
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            cm = solve(cx, make_dispersion("pairwise", phi))
            times.append(time.perf_counter() - t0)
        fast = min(times)
        s = cm.stats
        estimate, naive_qps = naive_estimate(cx, phi, 300, rng)
        if estimate <= args.naive_budget:
            t0 = time.perf_counter()
            _, stats = reference_dstar(cx, make_dispersion("pairwise", phi))
            naive, tag = time.perf_counter() - t0, ""
            naive_qps = stats["qp_solved"]
        else:
            naive, tag = estimate, " est."
        print(f"{phi:>2} {s['vertices']:>9} {s['edges_total']:>9} {s['edges_solved']:>9} "
              f"{s['edges_skipped_by_bound']:>9} {s['qp_solved']:>9} {len(cm.caging_sets):>5} "
              f"{fast:>8.3f} {naive_qps:>10} {naive:>10.1f}{tag} {naive / fast:>8.0f}×")
    ordered = {phi: cx.n_cells**phi for phi in args.fingers}
    multisets = {phi: math.comb(cx.n_cells + phi - 1, phi) for phi in args.fingers}
    print("symmetry: ordered/multiset vertices " + ", ".join(
        f"φ={p}: {ordered[p] / multisets[p]:.1f}×" for p in args.fingers))


if __name__ == "__main__":
    main()
