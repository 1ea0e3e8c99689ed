"""Regenerate the example shape families in this folder (GeoJSON, metres).

``dumbbell_inner/outer``: a dumbbell with round heads (radius 5 cm) known only
up to polygons inscribed in and circumscribed about it, as in the paper's
fig. 2. ``gear_inner/outer``: a six-tooth gear with a 3 mm uncertainty band.
"""

import json
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box

from scan2cage.geometry.planar import polygon_to_geojson

HERE = Path(__file__).resolve().parent


def regular(cx: float, cy: float, r: float, n: int, outside: bool) -> Polygon:
    """Regular n-gon inscribed in (or, if ``outside``, circumscribed about) a circle."""
    rr = r / np.cos(np.pi / n) if outside else r
    a = np.arange(n) * 2 * np.pi / n
    return Polygon(np.c_[cx + rr * np.cos(a), cy + rr * np.sin(a)])


def dumbbell(outside: bool) -> Polygon:
    pad = 0.002 if outside else 0.0
    bar = box(-0.06, -0.012 - pad, 0.06, 0.012 + pad)
    return shapely.union_all([regular(-0.08, 0, 0.05, 10, outside), bar,
                              regular(0.08, 0, 0.05, 10, outside)])


def gear(r_in: float, r_out: float, teeth: int = 6) -> Polygon:
    pts = []
    for k in range(teeth):
        a0 = 2 * np.pi * k / teeth
        for frac, r in ((0.0, r_in), (0.2, r_out), (0.5, r_out), (0.7, r_in)):
            a = a0 + frac * 2 * np.pi / teeth
            pts.append((r * np.cos(a), r * np.sin(a)))
    return Polygon(pts)


def main() -> None:
    shapes = {
        "dumbbell_inner": dumbbell(False),
        "dumbbell_outer": dumbbell(True),
        "gear_inner": gear(0.05, 0.065),
        "gear_outer": gear(0.05, 0.065).buffer(0.003, join_style="mitre"),
    }
    assert Point(0, 0).within(shapes["dumbbell_inner"])
    for name, geom in shapes.items():
        (HERE / f"{name}.geojson").write_text(json.dumps(polygon_to_geojson(geom), indent=1))


if __name__ == "__main__":
    main()
