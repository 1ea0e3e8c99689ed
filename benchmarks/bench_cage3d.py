"""3D caging speed (issue 4): mesh families with at most 8 convex pieces per bound.

Families:

* ``hand-built``: a dumbbell of triangular prisms (heads of circumradius 0.23
  around a bar of 0.2; exact shape, 3 pieces) — caged by three fingers;
* ``dumbbell``, ``l_bracket``, ``mug``, ``torus``: the synthetic objects
  (``scan2cage.synthetic.objects3d``, watertight meshes of 40–130 k
  triangles) through ``family_from_meshes`` with CoACD ``max_convex_hull=8``;
  the shape is known exactly, so P⁻ and P⁺ bracket it from inside and out.

Per family and φ the table shows the cell complex, the roadmap, the work done
(one-finger edges solved of all edges, QPs, vertices and edges pruned) and the
time: complex + solve, against the target (φ = 2: 10 s, φ = 3: 120 s). Loading
(CoACD and the containment proofs) is timed on the family's own line.

    python3 benchmarks/bench_cage3d.py [--objects dumbbell l_bracket] [--fingers 2 3]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.solver import solve
from scan2cage.cells.spatial import build_spatial_complex
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope
from scan2cage.geometry.simplify import SimplifyOptions, family_from_meshes
from scan2cage.synthetic import objects3d

TARGET_S = {2: 10.0, 3: 120.0}


def hand_built() -> ShapeFamily:
    def prism(r, x0, x1):
        a = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
        return ConvexPolytope.from_points(np.array([[x, r * np.cos(t), r * np.sin(t)]
                                                    for x in (x0, x1) for t in a]))
    pieces = (prism(0.23, -2, -1), prism(0.23, 1, 2), prism(0.2, -1.5, 1.5))
    return ShapeFamily(3, pieces, pieces)


def mesh_family(name: str) -> tuple[ShapeFamily, str]:
    obj = getattr(objects3d, name)()
    t0 = time.perf_counter()
    family = family_from_meshes(obj.mesh, opts=SimplifyOptions(max_convex_hull=8))
    seconds = time.perf_counter() - t0
    n = family.notes
    note = (f"{len(obj.mesh.faces)} triangles; load {seconds:.1f} s (CoACD "
            f"{n['coacd']['seconds']:.1f} s, P⁺ proof {n['outer']['seconds']:.1f} s, P⁻ proof "
            f"{n['inner']['seconds']:.1f} s); P⁻ lost {100 * n['inner']['fraction_lost']:.1f}% "
            f"of the volume (largest gap between P⁻ pieces {n['inner']['largest_gap']:.3g} m), "
            f"P⁺ gained {100 * n['outer']['fraction_gained']:.1f}%")
    return family, note


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=["hand-built", "dumbbell", "l_bracket"],
                        help="hand-built and/or synthetic object names")
    parser.add_argument("--fingers", type=int, nargs="+", default=[2, 3])
    args = parser.parse_args()
    solve(build_spatial_complex(hand_built()), make_dispersion("pairwise", 2))  # load kernels
    header = (f"{'family':<11} {'φ':>2} {'pieces':>6} {'cells':>5} {'facets':>6} "
              f"{'pinch':>5} {'pack s':>6} {'vertices':>8} {'edges':>9} {'solved':>8} "
              f"{'QPs':>8} {'v.pruned':>8} "
              f"{'e.pruned':>8} {'sets':>4} {'cx s':>5} {'solve s':>7} {'total s':>7} "
              f"{'target':>6} {'ratio':>5}")
    rows, notes = [], []
    for name in args.objects:
        if name == "hand-built":
            family, note = hand_built(), "3 triangular prisms, exact"
        else:
            family, note = mesh_family(name)
        notes.append(f"{name}: {note}")
        t0 = time.perf_counter()
        cx = build_spatial_complex(family)
        cx_s = time.perf_counter() - t0
        for phi in args.fingers:
            t0 = time.perf_counter()
            cm = solve(cx, make_dispersion("pairwise", phi))
            solve_s = time.perf_counter() - t0
            s, p = cm.stats, cm.stats["pruned"]
            total = cx_s + solve_s
            target = TARGET_S.get(phi, math.nan)
            pieces = f"{len(family.inner)}/{len(family.outer)}"
            rows.append(
                f"{name:<11} {phi:>2} {pieces:>6} {cx.n_cells:>5} {cx.n_facets:>6} "
                f"{s['pinch_contacts']:>5} {s['pack_s']:>6.3f} {s['vertices']:>8} "
                f"{s['edges_total']:>9} {s['edges_solved']:>8} "
                f"{s['qp_solved']:>8} {p['vertices']['ceiling'] + p['vertices']['symmetry']:>8} "
                f"{p['edges']['lower_bound'] + p['edges']['pruned_target']:>8} "
                f"{len(cm.caging_sets):>4} {cx_s:>5.2f} {solve_s:>7.2f} {total:>7.2f} "
                f"{target:>6.0f} {total / target:>5.3f}")
            print(rows[-1] if len(rows) > 1 else header + "\n" + "-" * len(header) + "\n"
                  + rows[-1], flush=True)
    print()
    print("pieces: P⁻/P⁺ convex pieces; pinch: pinch contacts crossed as edges; "
          "pack s: the table of cells, facets and contacts; edges: one-finger edges of the "
          "full roadmap; solved: "
          "edges whose QP was solved; v.pruned: vertices never built (symmetry + ceiling); "
          "e.pruned: edges left unsolved by the lazy bound; ratio: total / target")
    for line in notes:
        print(line)


if __name__ == "__main__":
    main()
