"""``family.png``: the observed points with the bounds, and the simplified family that was caged.

Left: the returns, P⁺ (orange) and P⁻ (blue) as the bounds step made them.
Right: the simplified P⁻ (filled) and P⁺ (dotted) the solver saw. The true
shape, when the log carries it, is outlined in green on both.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from scan2cage.report.plot_planar import draw_family

__all__ = ["plot_family"]

_OUTER, _INNER, _TRUTH = "#f4a259", "#24577a", "#2a9d3f"


def _fill(ax, geom: BaseGeometry, color: str, alpha: float, zorder: int) -> None:
    for poly in shapely.get_parts(geom):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        xy = np.asarray(poly.exterior.coords)
        ax.fill(xy[:, 0], xy[:, 1], color=color, alpha=alpha, lw=0, zorder=zorder)
        for ring in poly.interiors:
            xy = np.asarray(ring.coords)
            ax.fill(xy[:, 0], xy[:, 1], color="white", lw=0, zorder=zorder)


def _outline(ax, geom: BaseGeometry | None) -> None:
    if geom is None:
        return
    for poly in shapely.get_parts(geom):
        xy = np.asarray(poly.exterior.coords)
        ax.plot(xy[:, 0], xy[:, 1], color=_TRUTH, lw=1.0, ls="--", zorder=6)


def plot_family(path: str | Path, points: np.ndarray, raw_inner: BaseGeometry,
                raw_outer: BaseGeometry, inner: BaseGeometry, outer: BaseGeometry,
                truth: BaseGeometry | None) -> None:
    """Write the two-panel PNG (module docstring); ``points`` are (n, 2) returns, metres."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 5.2))
    _fill(left, raw_outer, _OUTER, 0.55, 1)
    _fill(left, raw_inner, _INNER, 0.9, 2)
    if len(points):
        left.scatter(points[:, 0], points[:, 1], s=0.6, c="#111111", lw=0, zorder=5)
    _outline(left, truth)
    left.set_title(f"returns, P⁺ (orange) and P⁻ (blue): {len(points)} points shown", fontsize=9)
    if not inner.is_empty:
        draw_family(right, inner, outer)
    else:
        _fill(right, outer, "0.9", 1.0, 1)
    _outline(right, truth)
    right.set_title("simplified family caged: P⁻ solid, P⁺ dotted"
                    + (", truth dashed green" if truth is not None else ""), fontsize=9)
    geoms = [g for g in (raw_outer, outer, truth) if g is not None and not g.is_empty]
    if geoms:
        lo_x, lo_y, hi_x, hi_y = shapely.union_all(geoms).bounds
        pad = 0.05 * max(hi_x - lo_x, hi_y - lo_y)
        for ax in (left, right):
            ax.set_xlim(lo_x - pad, hi_x + pad)
            ax.set_ylim(lo_y - pad, hi_y + pad)
    for ax in (left, right):
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
