"""Sets of grid cells (2D squares, 3D cubes) and their exact boundaries as polygons or meshes.

The bounds are rounded to a grid on the safe side: P⁻ keeps only cells proven
occupied, P⁺ every cell not proven free. A cell set's polygon (2D) or closed
mesh (3D) is exactly the union of its cells, so no further rounding happens
on export. Voxel sets that touch only along an edge or at a vertex would give
a non-manifold mesh; :func:`well_composed` removes those contacts by adding
voxels (for P⁺) or removing them (for P⁻) — both on the safe side.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numba
import numpy as np
import shapely
import trimesh
from shapely.geometry.base import BaseGeometry

from scan2cage.errors import InvalidInput

__all__ = ["Grid", "GridSet", "cell_span", "grid_polygons", "mask_polygons",
           "unknown_fraction", "voxel_mask", "voxel_mesh", "well_composed"]


@dataclass(frozen=True)
class Grid:
    """A regular grid: cell (i, j[, k]) spans origin + cell·[index, index + 1] per axis.

    >>> g = Grid.covering((0, 0, 1, 0.45), 0.1)
    >>> g.shape
    (10, 5)
    """

    origin: np.ndarray
    cell: float
    shape: tuple[int, ...]

    @classmethod
    def covering(cls, roi: tuple[float, ...], cell: float, pad: int = 0) -> Grid:
        """The grid of ``cell``-sized cells covering the box ``roi``, plus ``pad`` cells around."""
        d = len(roi) // 2
        lo = np.asarray(roi[:d], dtype=float)
        hi = np.asarray(roi[d:], dtype=float)
        n = np.ceil((hi - lo) / cell - 1e-9).astype(int)
        shape = tuple(int(x) + 2 * pad for x in n)
        cells = math.prod(shape)
        if cells > 2_000_000_000:
            raise InvalidInput(f"a grid of {shape} cells of {cell} m over the ROI is too large; "
                               f"use a larger cell/voxel size or a smaller ROI")
        return cls(origin=lo - pad * cell, cell=float(cell), shape=shape)

    @property
    def dimension(self) -> int:
        return len(self.shape)

    def inside(self, box: tuple[float, ...]) -> np.ndarray:
        """Mask of the cells lying entirely inside ``box`` (mins then maxs).

        >>> int(Grid.covering((0, 0, 1, 0.45), 0.1).inside((0, 0, 1, 0.45)).sum())
        40
        """
        d = self.dimension
        ok = np.ones(self.shape, dtype=bool)
        for axis in range(d):
            lo = self.origin[axis] + self.cell * np.arange(self.shape[axis])
            fits = (lo >= box[axis] - 1e-12) & (lo + self.cell <= box[d + axis] + 1e-12)
            shape = [1] * d
            shape[axis] = -1
            ok &= fits.reshape(shape)
        return ok

    def overlap(self, box: tuple[float, ...]) -> np.ndarray:
        """Per cell, the fraction of its area / volume that lies inside ``box`` (mins then maxs).

        >>> Grid.covering((0, 0, 1, 0.45), 0.1).overlap((0, 0, 1, 0.45))[0].round(6).tolist()
        [1.0, 1.0, 1.0, 1.0, 0.5]
        """
        d = self.dimension
        out = np.ones(self.shape)
        for axis in range(d):
            lo = self.origin[axis] + self.cell * np.arange(self.shape[axis])
            inside = np.minimum(lo + self.cell, box[d + axis]) - np.maximum(lo, box[axis])
            shape = [1] * d
            shape[axis] = -1
            out = out * (np.clip(inside, 0.0, self.cell) / self.cell).reshape(shape)
        return out


def unknown_fraction(outer: np.ndarray, inner: np.ndarray, grid: Grid,
                     box: tuple[float, ...]) -> float:
    """The share of ``box`` (the ROI) in P⁺ but not in P⁻, in [0, 1].

    Cells reaching past the ROI count only with their part inside it, so a
    P⁺ that fills the whole grid gives exactly 1.

    >>> g = Grid.covering((0, 0, 1, 0.45), 0.1)
    >>> full, empty = np.ones(g.shape, bool), np.zeros(g.shape, bool)
    >>> unknown_fraction(full, empty, g, (0, 0, 1, 0.45))
    1.0
    """
    d = grid.dimension
    measure = float(np.prod([box[d + i] - box[i] for i in range(d)]))
    part = float(grid.overlap(box)[outer & ~inner].sum()) * grid.cell ** d
    return min(max(part / measure, 0.0), 1.0)


@dataclass(frozen=True)
class GridSet:
    """A set of cells of ``grid`` (boolean ``mask`` of the grid's shape)."""

    grid: Grid
    mask: np.ndarray

    @property
    def measure(self) -> float:
        """Area (m², 2D) or volume (m³, 3D) of the union of the cells."""
        return float(self.mask.sum()) * self.grid.cell ** self.grid.dimension

    def polygons(self) -> BaseGeometry:
        """The union of the cells as a shapely geometry (2D grids)."""
        return mask_polygons(self.mask, self.grid.origin, self.grid.cell)

    def mesh(self) -> trimesh.Trimesh:
        """The boundary of the union of the cells as a trimesh (3D grids, well-composed masks)."""
        return voxel_mesh(self.mask, self.grid.origin, self.grid.cell)


@numba.njit(cache=True)
def cell_span(lo, hi, origin, cell, n):
    """(first, last): the cells of a row of ``n`` (size ``cell`` from ``origin``) that meet
    [lo, hi], clamped to the row (first > last: none). For the kernels' bounding boxes.

    >>> cell_span(0.25, 0.75, 0.0, 0.5, 4), cell_span(-9.0, 0.1, 0.0, 0.5, 4)
    ((0, 1), (0, 0))
    """
    return max(math.floor((lo - origin) / cell), 0), min(math.floor((hi - origin) / cell), n - 1)


def grid_polygons(cells: GridSet, roi: tuple[float, ...]) -> BaseGeometry:
    """The union of a 2D grid set's cells (corners shared exactly), clipped to ``roi``.

    >>> from scan2cage.perception.grid import Grid
    >>> g = Grid(origin=np.array([0.1234567, 0.3]), cell=0.0024, shape=(50, 3))
    >>> grid_polygons(GridSet(g, np.ones((50, 3), bool)), (0, 0, 1, 1)).geom_type
    'Polygon'
    """
    return cells.polygons().intersection(shapely.box(*roi))


def mask_polygons(mask: np.ndarray, origin: np.ndarray, cell: float) -> BaseGeometry:
    """The exact union of the true cells of a 2D ``mask`` (axis 0 = x, axis 1 = y) as polygons.

    The cells are united in integer grid coordinates (exact) and only then mapped to
    metres, so every corner has one floating-point value: neighbouring cells cannot
    leave the 1e-17 m slits that uniting boxes with separately rounded corners does.

    >>> mask_polygons(np.array([[True, True], [False, True]]), np.zeros(2), 1.0).area
    3.0
    """
    m = np.asarray(mask, dtype=np.int8)
    if not m.any():
        return shapely.Polygon()
    d = np.diff(np.pad(m, ((0, 0), (1, 1))), axis=1)  # runs along y for each x column
    col, start = np.nonzero(d == 1)
    _, end = np.nonzero(d == -1)
    exact = shapely.simplify(shapely.union_all(shapely.box(col, start, col + 1, end)), 0.0)
    origin = np.asarray(origin, dtype=float)
    return shapely.transform(exact, lambda ij: origin + float(cell) * ij)


def _critical(m: np.ndarray) -> np.ndarray:
    """False cells to flip to true so that the critical configurations of ``m`` disappear.

    Edge-critical: four cells around a grid edge, true on one diagonal only
    (flip both false cells). Vertex-critical (3D): a 2×2×2 block whose only
    true cells are two opposite corners (flip the three cells next to one of
    them) or whose only false cells are (flip both). Flipping several cells
    guarantees one of them lies inside the grid when the block touches the
    padding.
    """
    fix = np.zeros_like(m)
    nd = m.ndim

    def block(offsets):
        return tuple(slice(o, m.shape[i] - 1 + o) if o is not None else slice(None)
                     for i, o in enumerate(offsets))

    for a, b in itertools.combinations(range(nd), 2):
        def sl(da, db, a=a, b=b):
            off = [None] * nd
            off[a], off[b] = da, db
            return block(off)
        p00, p01, p10, p11 = m[sl(0, 0)], m[sl(0, 1)], m[sl(1, 0)], m[sl(1, 1)]
        diag = (p00 & p11 & ~p01 & ~p10) | (p01 & p10 & ~p00 & ~p11)
        for da, db in ((0, 0), (0, 1), (1, 0), (1, 1)):
            fix[sl(da, db)] |= diag
    if nd == 3:
        cs = {c: m[block(c)] for c in itertools.product((0, 1), repeat=3)}
        count = sum(v.astype(np.int8) for v in cs.values())
        for c in itertools.product((0, 1), repeat=3):
            opp = tuple(1 - x for x in c)
            pair_true = cs[c] & cs[opp] & (count == 2)
            pair_false = ~cs[c] & ~cs[opp] & (count == 6)
            for ax in range(3):
                nb = list(c)
                nb[ax] = 1 - nb[ax]
                fix[block(nb)] |= pair_true
            fix[block(c)] |= pair_false
    return fix & ~m


def well_composed(mask: np.ndarray, *, grow: bool) -> tuple[np.ndarray, int]:
    """``mask`` with no cells touching only along an edge or at a vertex, and the cells changed.

    ``grow=True`` only adds cells (use for P⁺), ``grow=False`` only removes
    them (use for P⁻), so the result stays a sound bound either way. Cells
    outside the grid count as false.

    >>> m = np.zeros((2, 2, 2), bool); m[0, 0, 0] = m[1, 1, 0] = True
    >>> well_composed(m, grow=True)[1] > 0
    True
    """
    m = np.pad(np.asarray(mask, dtype=bool), 1)
    inner = tuple(slice(1, -1) for _ in range(m.ndim))
    if not grow:
        m = ~m  # removing true cells = adding cells to the complement
    border = np.ones(m.shape, dtype=bool)
    border[inner] = False
    pad_value = not grow
    changed = 0
    while True:
        fix = _critical(m) & ~border
        n = int(fix.sum())
        if n == 0:
            break
        m |= fix
        m[border] = pad_value
        changed += n
    if not grow:
        m = ~m
    return m[inner].copy(), changed


def voxel_mesh(mask: np.ndarray, origin: np.ndarray, cell: float) -> trimesh.Trimesh:
    """The boundary faces of the union of true voxels, vertices merged, outward normals.

    Closed and 2-manifold when ``mask`` is well-composed (see :func:`well_composed`).

    >>> float(voxel_mesh(np.ones((2, 1, 1), bool), np.zeros(3), 0.5).volume)
    0.25
    """
    m = np.pad(np.asarray(mask, dtype=bool), 1)
    nx, ny, nz = m.shape
    faces = []
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(0, m.shape[axis] - 1)
        hi[axis] = slice(1, m.shape[axis])
        a, b = m[tuple(lo)], m[tuple(hi)]
        for sign, sel in ((1, a & ~b), (-1, ~a & b)):  # outward normal +axis or -axis
            idx = np.argwhere(sel)
            if len(idx) == 0:
                continue
            base = idx.copy()
            base[:, axis] += 1  # the face lies on lattice plane index+1
            u, v = [ax for ax in range(3) if ax != axis]
            corners = []
            for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                c = base.copy()
                c[:, u] += du
                c[:, v] += dv
                corners.append(c)
            quad = np.stack(corners, axis=1)  # (n, 4, 3), anticlockwise about +axis if cyclic
            cyclic = (u, v) in ((0, 1), (1, 2), (2, 0))
            if (sign > 0) != cyclic:
                quad = quad[:, ::-1]
            faces.append(quad)
    if not faces:
        return trimesh.Trimesh()
    quads = np.concatenate(faces)
    lin = np.ravel_multi_index(quads.reshape(-1, 3).T, (nx + 1, ny + 1, nz + 1))
    uniq, inv = np.unique(lin, return_inverse=True)
    verts = np.stack(np.unravel_index(uniq, (nx + 1, ny + 1, nz + 1)), axis=1)
    verts = np.asarray(origin, dtype=float) + (verts - 1) * cell
    q = inv.reshape(-1, 4)
    tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return trimesh.Trimesh(vertices=verts, faces=tris, process=False)


#: How far (in voxels) a vertex of a voxel mesh read from a file may lie off the lattice.
_ON_LATTICE = 1e-3


def voxel_mask(mesh: trimesh.Trimesh, grid: Grid, source: str = "mesh") -> np.ndarray:
    """The voxels of ``grid`` whose union ``mesh`` bounds: the inverse of :func:`voxel_mesh`.

    Exact, no rounding either way: every face must be half of a unit square of the grid's
    lattice (as ``voxel_mesh`` writes them), the inside is read by parity along z, and the
    result's boundary squares must be the mesh's, else :class:`InvalidInput`. Vertices
    within ``_ON_LATTICE`` voxels of a lattice point are read as on it: ``bounds`` writes
    its PLY meshes with float32 vertices (trimesh), 1.5e-5 voxels of 4 mm off at 1 m.

    >>> m = np.zeros((3, 2, 2), bool); m[0, 0, 0] = m[2, 1, 1] = True
    >>> g = Grid(np.array([0.1, 0.0, -0.2]), 0.5, m.shape)
    >>> bool((voxel_mask(voxel_mesh(m, g.origin, g.cell), g) == m).all())
    True
    """
    shape = np.asarray(grid.shape, dtype=np.int64)
    if len(mesh.faces) == 0:
        return np.zeros(grid.shape, dtype=bool)
    lat = (np.asarray(mesh.vertices, dtype=float) - grid.origin) / grid.cell
    idx = np.rint(lat)
    if not np.all(np.abs(lat - idx) <= _ON_LATTICE):
        raise InvalidInput(f"{source}: its vertices are not on the voxel grid (origin "
                           f"{grid.origin.tolist()}, voxel {grid.cell} m) the bounds were "
                           f"carved on")
    tri = idx.astype(np.int64)[np.asarray(mesh.faces, dtype=np.int64)]
    lo, ext = tri.min(axis=1), np.ptp(tri, axis=1)
    if not np.all(np.sort(ext, axis=1) == [0, 1, 1]):
        raise InvalidInput(f"{source}: not a voxel mesh (a face is not half of one voxel's "
                           f"side)")
    axis = np.argmin(ext, axis=1)
    limit = np.where(np.arange(3)[None, :] == axis[:, None], shape[None, :], shape[None, :] - 1)
    if np.any(lo < 0) or np.any(lo > limit):
        raise InvalidInput(f"{source}: reaches outside the voxel grid of shape {grid.shape}")
    keys = _square_keys(axis, lo, shape)
    squares, first, count = np.unique(keys, return_index=True, return_counts=True)
    off = tri - lo[:, None, :]  # each corner's offset in its square: 0 or 1 per axis
    first_axis, second_axis = np.where(axis == 0, 1, 0), np.where(axis == 2, 1, 2)
    bit = np.left_shift(1, np.take_along_axis(off, first_axis[:, None, None], 2)[..., 0]
                        + 2 * np.take_along_axis(off, second_axis[:, None, None], 2)[..., 0])
    corners = np.zeros(len(squares), dtype=np.int64)
    np.bitwise_or.at(corners, np.searchsorted(squares, keys), np.bitwise_or.reduce(bit, axis=1))
    if np.any(count != 2) or np.any(corners != 15):
        raise InvalidInput(f"{source}: not a voxel mesh (a voxel's side is not two triangles "
                           f"covering it)")
    z = lo[first][axis[first] == 2]  # each square once (a square is two triangles)
    count = np.zeros((shape[0], shape[1], shape[2] + 1), dtype=np.int64)
    np.add.at(count, (z[:, 0], z[:, 1], z[:, 2]), 1)
    mask = np.cumsum(count, axis=2)[:, :, :-1] % 2 == 1
    boundary = []
    for a in range(3):
        pad = [(0, 0)] * 3
        pad[a] = (1, 1)
        at = np.argwhere(np.diff(np.pad(mask, pad).astype(np.int8), axis=a) != 0)
        boundary.append(_square_keys(np.full(len(at), a), at, shape))
    if not np.array_equal(np.unique(np.concatenate(boundary)), squares):
        raise InvalidInput(f"{source}: not the closed boundary of a union of voxels of the "
                           f"bounds' grid")
    return mask


def _square_keys(axis: np.ndarray, lo: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """One integer per lattice unit square (normal ``axis``, lowest corner ``lo``)."""
    n = shape + 1
    return ((axis * n[0] + lo[:, 0]) * n[1] + lo[:, 1]) * n[2] + lo[:, 2]
