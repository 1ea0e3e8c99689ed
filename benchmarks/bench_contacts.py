"""Cost of finding pinch contacts (cage/contacts.py) as the 2D complex grows.

A seven-lobed star of n vertices with P⁺ = P⁻ grown by 0.05: the table gives the cells,
the pairs of cells whose boxes overlap without sharing a facet (each one tested), the
unique contacts whose surroundings were checked, the pinches found (0: the star has none)
and the time, also per tested pair.

    python3 benchmarks/bench_contacts.py [--vertices 64 256 1024]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import shapely

from scan2cage.api import build_complex, family_from_polygons
from scan2cage.cage.contacts import (
    CONTACT_REL_TOL,
    _overlapping_boxes,
    _PaddedCells,
    pinch_contacts,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vertices", type=int, nargs="+", default=[64, 256, 1024])
    args = parser.parse_args()
    print("| vertices | cells | pairs tested | pinches | seconds | µs per pair |")
    print("|---|---|---|---|---|---|")
    for n in args.vertices:
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        radius = 1 + 0.3 * np.sin(7 * t)
        star = shapely.Polygon(np.stack([radius * np.cos(t), radius * np.sin(t)], axis=1))
        cx = build_complex(family_from_polygons(star, star.buffer(0.05)))
        tol = CONTACT_REL_TOL * float(np.max(cx.box[1] - cx.box[0]))
        cells = _PaddedCells(cx.cells)
        facets = {tuple(p) for p in cx.facet_cells.tolist()}
        pairs = [p for p in _overlapping_boxes(cells.lo, cells.hi, tol) if p not in facets]
        t0 = time.perf_counter()
        found = pinch_contacts(cx)
        spent = time.perf_counter() - t0
        print(f"| {n} | {cx.n_cells} | {len(pairs)} | {len(found)} | {spent:.3f} | "
              f"{1e6 * spent / max(len(pairs), 1):.1f} |")


if __name__ == "__main__":
    main()
