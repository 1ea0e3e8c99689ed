"""``bounds.png``: the observed points with P⁻ and P⁺ (2D: the plane; 3D: three projections)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from scan2cage.perception.bounds import Bounds

__all__ = ["plot_bounds"]

_OUTER, _INNER, _POINTS = "#f4a259", "#24577a", "#111111"


def _panel(ax, outer: np.ndarray, inner: np.ndarray, extent, points: np.ndarray,
           labels: tuple[str, str]) -> None:
    """One view: masks indexed [u, v] over ``extent`` = (u0, u1, v0, v1), points (n, 2)."""
    rgba = np.zeros((*outer.shape[::-1], 4))
    rgba[outer.T] = matplotlib.colors.to_rgba(_OUTER, 0.55)
    rgba[inner.T] = matplotlib.colors.to_rgba(_INNER, 0.9)
    ax.imshow(rgba, origin="lower", extent=extent, interpolation="nearest")
    if len(points):
        ax.scatter(points[:, 0], points[:, 1], s=0.5, c=_POINTS, linewidths=0)
    ax.set_xlabel(labels[0] + " (m)")
    ax.set_ylabel(labels[1] + " (m)")
    ax.set_aspect("equal")


def plot_bounds(bounds: Bounds, path: str | Path) -> None:
    """Write the picture of ``bounds`` to ``path`` (PNG)."""
    grid = bounds.outer.grid
    lo = grid.origin
    hi = lo + grid.cell * np.asarray(grid.shape)
    inner, outer, pts = bounds.inner.mask, bounds.outer.mask, bounds.points
    title = (f"P⁺ (orange) ⊇ object ⊇ P⁻ (blue); unknown fraction "
             f"{bounds.stats.get('unknown_fraction', float('nan')):.3f}")
    if bounds.dimension == 2:
        fig, ax = plt.subplots(figsize=(6, 6))
        _panel(ax, outer, inner, (lo[0], hi[0], lo[1], hi[1]), pts, ("x", "y"))
    else:
        fig, axes = plt.subplots(1, 3, figsize=(15, 5))
        views = (((0, 1), 2, ("x", "y")), ((0, 2), 1, ("x", "z")), ((1, 2), 0, ("y", "z")))
        for ax, ((a, b), along, labels) in zip(axes, views, strict=True):
            _panel(ax, outer.any(axis=along), inner.any(axis=along),
                   (lo[a], hi[a], lo[b], hi[b]), pts[:, [a, b]] if len(pts) else pts, labels)
        title += " (projections)"
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
