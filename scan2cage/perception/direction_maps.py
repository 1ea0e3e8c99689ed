"""Per-frame maps over ray directions, queried over square windows in O(1) (3D bounds).

Directions are put on a plane by the gnomonic (central) projection
g = (d·e1, d·e2) / (d·axis). Its inverse is 1-Lipschitz from the plane to the
sphere, so two directions whose projections are within distance w make an
angle ≤ w: a square window of half-width a in the plane holds only
directions within a·√2 of its centre. The plane is cut into cells (aligned
with the pixels of an image-organised frame); each cell keeps one value
valid for *all* directions through it, and a sparse table of power-of-two
square blocks answers "min or max over a square of cells" with four
lookups. A frame whose rays spread wider than a cone of half-angle
``SINGLE_FACE_HALF_ANGLE`` uses the six faces of a cube instead; each ray
belongs to the face of its dominant axis.

Values are stored as float32 rounded in the safe direction for their use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

__all__ = ["SINGLE_FACE_HALF_ANGLE", "FaceGrid", "FaceMap", "build_table", "face_maps", "round_f32",
           "square_query"]

SINGLE_FACE_HALF_ANGLE = math.radians(60.0)
_MAX_CELLS = 4096  # per side
LEVELS = 8  # blocks of 1 .. 128 cells


class FaceGrid(NamedTuple):
    """The cell grid of one projection plane, as the compiled passes read it.

    A direction d projects to (d·e1, d·e2) / (d·axis); cell (row j, column i) holds the
    directions whose projection lies in [x0 + i·dx, x0 + (i+1)·dx] × [y0 + j·dy, y0 + (j+1)·dy].
    """

    axis: np.ndarray  # (3,) unit normal of the plane
    e1: np.ndarray  # (3,) the plane's first axis
    e2: np.ndarray  # (3,) its second axis
    x0: float
    y0: float
    dx: float
    dy: float
    width: int
    height: int


@dataclass(frozen=True)
class FaceMap:
    """One projection plane of a frame (its ``grid``) and the cells of its rays.

    ``rays`` are the indices of the frame's rays on this face, ``col``/``row`` their cells
    and ``g`` their projections.
    """

    grid: FaceGrid
    rays: np.ndarray
    col: np.ndarray
    row: np.ndarray
    g: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.height, self.grid.width


def round_f32(values: np.ndarray, *, down: bool) -> np.ndarray:
    """``values`` as float32, never above them (``down``) or never below them.

    >>> float(round_f32(np.array([0.1]), down=True)[0]) <= 0.1
    True
    """
    x = np.asarray(values, dtype=np.float64)
    y = x.astype(np.float32)
    with np.errstate(invalid="ignore"):
        if down:
            bad = y.astype(np.float64) > x
            y[bad] = np.nextafter(y[bad], np.float32(-np.inf))
        else:
            bad = y.astype(np.float64) < x
            y[bad] = np.nextafter(y[bad], np.float32(np.inf))
    return y


def _orthonormal(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - (a @ axis) * axis
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def _project(d: np.ndarray, axis: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    z = d @ axis
    return np.stack([(d @ e1) / z, (d @ e2) / z], axis=1)


def _make_face(axis, e1, e2, g, rays, dx, dy, ref) -> FaceMap:
    """Cells of size dx × dy whose centres include ``ref`` (a ray's projection) if given."""
    lo = g.min(axis=0) - np.array([dx, dy])
    hi = g.max(axis=0) + np.array([dx, dy])
    if ref is not None:  # align the cell grid so that ``ref`` sits at a cell centre
        lo = ref - np.array([dx, dy]) * (np.ceil((ref - lo) / np.array([dx, dy])) + 0.5)
    size = np.ceil((hi - lo) / np.array([dx, dy])).astype(int) + 1
    if size.max() > _MAX_CELLS:  # coarsen rather than run out of memory (only loosens)
        f = size.max() / _MAX_CELLS
        dx, dy = dx * f, dy * f
        size = np.ceil((hi - lo) / np.array([dx, dy])).astype(int) + 1
    col = np.floor((g[:, 0] - lo[0]) / dx).astype(np.int64)
    row = np.floor((g[:, 1] - lo[1]) / dy).astype(np.int64)
    grid = FaceGrid(np.asarray(axis, float), np.asarray(e1, float), np.asarray(e2, float),
                    float(lo[0]), float(lo[1]), float(dx), float(dy), int(size[0]), int(size[1]))
    return FaceMap(grid=grid, rays=rays, col=col, row=row, g=g)


def face_maps(directions: np.ndarray, use: np.ndarray,
              image_shape: tuple[int, int] | None) -> list[FaceMap]:
    """The projection faces of one frame for the rays flagged in ``use``.

    One face around the mean direction when every ray is within
    ``SINGLE_FACE_HALF_ANGLE`` of it (cells fitted to the pixel grid for an
    image-organised frame), else the six cube faces.
    """
    idx = np.flatnonzero(use)
    if len(idx) == 0:
        return []
    d = directions[idx]
    mean = d.mean(axis=0)
    norm = np.linalg.norm(mean)
    if norm > 0 and (d @ (mean / norm)).min() > math.cos(SINGLE_FACE_HALF_ANGLE):
        axis = mean / norm
        if image_shape is not None and len(idx) >= 8:
            fitted = _pinhole_face(d, idx, image_shape[1], axis)
            if fitted is not None:
                return [fitted]
        e1, e2 = _orthonormal(axis)
        g = _project(d, axis, e1, e2)
        step = _median_spacing(g)
        return [_make_face(axis, e1, e2, g, idx, step, step, None)]
    faces = []
    dom = np.argmax(np.abs(d), axis=1)
    sgn = np.sign(d[np.arange(len(d)), dom])
    for ax in range(3):
        for s in (-1.0, 1.0):
            sel = (dom == ax) & (sgn == s)
            if not sel.any():
                continue
            axis = np.zeros(3)
            axis[ax] = s
            e1, e2 = _orthonormal(axis)
            g = _project(d[sel], axis, e1, e2)
            step = _median_spacing(g)
            faces.append(_make_face(axis, e1, e2, g, idx[sel], step, step, None))
    return faces


def _pinhole_face(d: np.ndarray, idx: np.ndarray, width: int, mean_axis: np.ndarray
                  ) -> FaceMap | None:
    """A face whose cells are the pixels, if the rays fit a pinhole camera (else None).

    Fits d ∝ M·(col, row, 1) (direct linear transform); the optical axis is
    the normal of M's first two columns, on which the projection of the
    pixel grid is affine.
    """
    pix = np.stack([idx % width, idx // width, np.ones(len(idx))], axis=1).astype(float)
    take = np.linspace(0, len(idx) - 1, min(len(idx), 600)).astype(int)
    p, q = pix[take], d[take]
    zero = np.zeros_like(p)
    rows = np.concatenate([
        np.hstack([zero, -q[:, 2:3] * p, q[:, 1:2] * p]),
        np.hstack([q[:, 2:3] * p, zero, -q[:, 0:1] * p]),
        np.hstack([-q[:, 1:2] * p, q[:, 0:1] * p, zero]),
    ])
    m = np.linalg.eigh(rows.T @ rows)[1][:, 0].reshape(3, 3)  # the null vector of ``rows``
    axis = np.cross(m[:, 0], m[:, 1])
    if np.linalg.norm(axis) == 0:
        return None
    axis /= np.linalg.norm(axis)
    if axis @ mean_axis < 0:
        axis = -axis
    if (d @ axis).min() <= 0:
        return None
    e1 = m[:, 0] - (m[:, 0] @ axis) * axis
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    g = _project(d, axis, e1, e2)
    coef, *_ = np.linalg.lstsq(pix[take], g[take], rcond=None)  # g ≈ [col, row, 1] @ coef
    dx, dy = abs(coef[0, 0]), abs(coef[1, 1])
    if not (dx > 0 and dy > 0):
        return None
    resid = np.abs(pix @ coef - g)
    if resid[:, 0].max() > 0.05 * dx or resid[:, 1].max() > 0.05 * dy:
        return None
    return _make_face(axis, e1, e2, g, idx, dx, dy, coef[2])


def _median_spacing(g: np.ndarray) -> float:
    """A cell size close to the typical distance between neighbouring projections."""
    if len(g) < 2:
        return 1e-3
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(g).query(g, k=2)
    step = float(np.median(dist[:, 1]))
    return step if step > 0 else 1e-3


@numba.njit(cache=True)
def build_table(base, use_max):
    """Sparse table (LEVELS, H, W): level k holds the min/max over the 2^k × 2^k block at (j, i)."""
    h, w = base.shape
    t = np.empty((LEVELS, h, w), dtype=np.float32)
    t[0] = base
    for k in range(1, LEVELS):
        s = 1 << (k - 1)
        for j in range(h):
            for i in range(w):
                if j + 2 * s > h or i + 2 * s > w:
                    t[k, j, i] = t[k - 1, j, i]
                    continue
                a = t[k - 1, j, i]
                b = t[k - 1, j, i + s]
                c = t[k - 1, j + s, i]
                d = t[k - 1, j + s, i + s]
                if use_max:
                    t[k, j, i] = max(max(a, b), max(c, d))
                else:
                    t[k, j, i] = min(min(a, b), min(c, d))
    return t


@numba.njit(cache=True)
def square_query(table, j0, i0, side, use_max):
    """Min/max over cells [j0, j0 + side) × [i0, i0 + side) (must lie in the map, side ≥ 1)."""
    k = 0
    while (1 << (k + 1)) <= side and k + 1 < LEVELS:
        k += 1
    b = 1 << k
    if b * 2 <= side:  # side too large for the table: caller must not ask
        return np.nan
    far = side - b
    a = table[k, j0, i0]
    c = table[k, j0, i0 + far]
    d = table[k, j0 + far, i0]
    e = table[k, j0 + far, i0 + far]
    if use_max:
        return max(max(a, c), max(d, e))
    return min(min(a, c), min(d, e))
