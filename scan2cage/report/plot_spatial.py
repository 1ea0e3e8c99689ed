"""3D figures: P⁻ solid, P⁺ transparent, each caging set's representative with its margin.

One row per caging set (the widest margins first), seen from three
viewpoints — from the side, from above and from a corner — because a single
view often hides fingers behind the object. The margin √(d* − d_min) is
drawn as a red bar, to one scale across the figure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from scipy.spatial import ConvexHull

from scan2cage.cage.cagemap import CagingSet
from scan2cage.geometry.family import ShapeFamily

__all__ = ["plot_caging_sets_3d"]

MAX_ROWS = 8
VIEWS = ((15.0, -60.0, "side"), (75.0, -90.0, "above"), (30.0, 35.0, "corner"))


def _triangles(pieces) -> list[np.ndarray]:
    tris = []
    for piece in pieces:
        hull = ConvexHull(piece.vertices)
        tris.extend(piece.vertices[s] for s in hull.simplices)
    return tris


def _draw_family(ax, inner_tris, outer_tris, same: bool) -> None:
    ax.add_collection3d(Poly3DCollection(inner_tris, facecolor="0.7", edgecolor="none",
                                         alpha=0.9))
    if not same:
        ax.add_collection3d(Poly3DCollection(outer_tris, facecolor="tab:orange",
                                             edgecolor="none", alpha=0.12))


def plot_caging_sets_3d(path: str | Path, family: ShapeFamily, sets: Sequence[CagingSet], *,
                        title: str) -> None:
    """Write a PNG: a row of three views per caging set (up to MAX_ROWS)."""
    shown = list(sets)[:MAX_ROWS]
    rows = max(len(shown), 1)
    fig = plt.figure(figsize=(3.2 * len(VIEWS), 3.0 * rows + 0.7))
    inner_tris, outer_tris = _triangles(family.inner), _triangles(family.outer)
    lo, hi = family.bounding_box()
    centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2 * 1.1
    top = max((math.sqrt(max(s.margin, 0.0)) for s in shown), default=0.0)
    bar_scale = 1.6 * half / top if top > 0 else 0.0
    for r in range(rows):
        s = shown[r] if shown else None
        for c, (elev, azim, name) in enumerate(VIEWS):
            ax = fig.add_subplot(rows, len(VIEWS), r * len(VIEWS) + c + 1, projection="3d")
            _draw_family(ax, inner_tris, outer_tris, family.exact)
            if s is not None:
                rep = s.representative
                ring = np.vstack([rep, rep[:1]]) if len(rep) > 2 else rep
                ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color="tab:blue", lw=1.0)
                ax.scatter(rep[:, 0], rep[:, 1], rep[:, 2], color="tab:blue", s=25,
                           edgecolor="black", depthshade=False)
                base = centre + np.array([half, half, -half])
                bar = math.sqrt(max(s.margin, 0.0)) * bar_scale
                ax.plot([base[0]] * 2, [base[1]] * 2, [base[2], base[2] + bar], color="red",
                        lw=3)
            for axis, set_lim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
                set_lim(centre[axis] - half, centre[axis] + half)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=elev, azim=azim)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_zticks([])
            if c == 0:
                label = "no caging set" if s is None else (
                    f"set {s.id}: d* {'≥ ' if s.at_least else ''}{s.max_dispersion:.3g}, "
                    f"√(d*−d) = {math.sqrt(max(s.margin, 0.0)):.3g}")
                ax.set_title(label, fontsize=8, loc="left")
            if r == 0:
                ax.text2D(0.5, 1.02 if c else 1.1, name, transform=ax.transAxes, fontsize=7,
                          ha="center")
    more = f" (first {len(shown)} of {len(sets)})" if len(sets) > len(shown) else ""
    fig.suptitle(f"{title}{more}\nP⁻ grey, P⁺ orange (transparent); red bar: √(d* − d_min), "
                 f"{bar_scale:.3g}× to scale", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
