"""Figures in the style of the paper's figs. 2–3: P⁻ solid, P⁺ dotted, one panel per caging set.

Each panel shows a caging set's representative (its least-dispersion
formation) and, as a red bar beside the shape, the margin √(d* − d_min) at one
common scale so panels compare.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import shapely
from matplotlib.patches import Circle
from shapely.geometry.base import BaseGeometry

from scan2cage.cage.cagemap import CagingSet

__all__ = ["draw_family", "draw_formation", "plot_caging_sets"]

MAX_PANELS = 30


def draw_family(ax, inner: BaseGeometry, outer: BaseGeometry | None) -> None:
    """P⁻ filled with a solid outline, P⁺ as a dotted outline (when it differs)."""
    for poly in shapely.get_parts(inner):
        xy = np.asarray(poly.exterior.coords)
        ax.fill(xy[:, 0], xy[:, 1], color="0.82", zorder=1)
        ax.plot(xy[:, 0], xy[:, 1], color="black", lw=1.2, zorder=2)
    if outer is not None and not outer.equals(inner):
        for poly in shapely.get_parts(outer):
            xy = np.asarray(poly.exterior.coords)
            ax.plot(xy[:, 0], xy[:, 1], color="black", lw=1.0, ls=":", zorder=2)


def draw_formation(ax, rep: np.ndarray, color: str, size: float,
                   finger_radius: float = 0.0) -> None:
    """Fingers as dots joined in order (discs of ``finger_radius`` around them when > 0);
    fingers at one spot are labelled ×k."""
    ring = np.vstack([rep, rep[:1]]) if len(rep) > 2 else rep
    ax.plot(ring[:, 0], ring[:, 1], color=color, lw=0.8, alpha=0.6, zorder=3)
    for x, y in rep if finger_radius > 0 else ():
        ax.add_patch(Circle((x, y), finger_radius, facecolor=color, alpha=0.35,
                            edgecolor=color, lw=0.8, zorder=3))
    ax.scatter(rep[:, 0], rep[:, 1], s=22, color=color, edgecolor="black", lw=0.5, zorder=4)
    spots, counts = np.unique(np.round(rep / (1e-6 * size)), axis=0, return_counts=True)
    for spot, count in zip(spots, counts, strict=True):
        if count > 1:
            x, y = spot * 1e-6 * size
            ax.annotate(f"×{count}", (x, y), xytext=(4, 4), textcoords="offset points",
                        fontsize=7, zorder=5)


def _wrapped(text: str, width_in: float, fontsize: float) -> list[str]:
    """``text``'s lines wrapped to a figure ``width_in`` inches wide (a one-panel figure cut
    its title off at both sides)."""
    chars = max(20, int(width_in * 72 / (0.55 * fontsize)))
    return [part for line in text.split("\n") for part in textwrap.wrap(line, chars) or [""]]


def plot_caging_sets(
    path: str | Path,
    inner: BaseGeometry,
    outer: BaseGeometry | None,
    sets: Sequence[CagingSet],
    *,
    title: str,
    bounds: np.ndarray | None = None,
    finger_radius: float = 0.0,
) -> None:
    """Write a PNG: one panel per caging set (the largest margins first, up to MAX_PANELS).

    With ``finger_radius`` > 0 pass the object's bounds (not the finger centres' family):
    the fingers are drawn as discs, so the clearance shows.
    """
    shown = list(sets)[:MAX_PANELS]
    n = max(len(shown), 1)
    cols = min(n, 5)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 3.0 * rows + 0.6), squeeze=False)
    lo, hi = (np.asarray(shapely.bounds(outer if outer is not None else inner)).reshape(2, 2)
              if bounds is None else bounds)
    size = float(np.max(hi - lo))
    pad = 0.12 * size
    top_margin = max((math.sqrt(max(s.margin, 0.0)) for s in shown), default=0.0)
    bar_scale = 0.9 * size / top_margin if top_margin > 0 else 0.0
    for k, ax in enumerate(axes.flat):
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        if k >= len(shown):
            ax.axis("off")
            continue
        s = shown[k]
        draw_family(ax, inner, outer)
        draw_formation(ax, s.representative, "tab:blue", size, finger_radius)
        bar = math.sqrt(max(s.margin, 0.0)) * bar_scale
        x_bar = hi[0] + 0.6 * pad
        ax.plot([x_bar, x_bar], [lo[1], lo[1] + bar], color="red", lw=3, solid_capstyle="butt")
        ax.set_xlim(lo[0] - pad, hi[0] + 1.2 * pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ge = "≥ " if s.at_least else ""
        ax.set_title(f"set {s.id}: d* {ge}{s.max_dispersion:.3g}\n"
                     f"√(d*−d) = {math.sqrt(max(s.margin, 0.0)):.3g}", fontsize=8)
    if not shown:
        ax = axes.flat[0]
        ax.axis("on")
        draw_family(ax, inner, outer)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_title("no caging set", fontsize=9)
    more = f" (first {len(shown)} of {len(sets)})" if len(sets) > len(shown) else ""
    lines = _wrapped(f"{title}{more}\nred bar: √(d* − d_min), {bar_scale:.3g}× to scale",
                     fig.get_figwidth(), 9)
    fig.suptitle("\n".join(lines), fontsize=9)
    room = (0.2 + 0.16 * len(lines)) / fig.get_figheight()  # the title's lines, in inches
    fig.tight_layout(rect=(0, 0, 1, 1 - room))
    fig.savefig(path, dpi=110)
    plt.close(fig)
