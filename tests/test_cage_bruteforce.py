"""φ = 2 against an independent brute force: a grid graph in formation space.

Each finger stands on a free grid point and moves to a neighbouring grid point
along a segment that does not enter P; the dispersion along such a move is
convex, so a grid path's worst dispersion is the largest at its nodes. The
minimax value from a formation to a collapsed one is therefore an upper bound
on the true d* that converges as the grid refines. The solver must never
exceed it (beyond tolerance) and must come within a few percent of it.
"""

import numpy as np
import pytest
import shapely
from numba import njit
from shapely.geometry import LineString
from shapes import dumbbell, star, u_shape

from scan2cage.api import cage, family_from_polygons


@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def _grid_dstar(points, nbr_off, nbr, queries):
    """Minimax path value from each query pair (i, j) to any collapsed pair (k, k)."""
    n = points.shape[0]
    values = np.empty(n * n)
    for i in range(n):
        for j in range(n):
            values[i * n + j] = np.sum((points[i] - points[j]) ** 2)
    order = np.argsort(values)
    parent = np.arange(n * n)
    escaped = np.zeros(n * n, dtype=np.bool_)
    added = np.zeros(n * n, dtype=np.bool_)
    result = np.full(queries.shape[0], np.inf)
    for u in order:
        val = values[u]
        i, j = u // n, u % n
        added[u] = True
        if i == j:
            escaped[_find(parent, u)] = True
        for finger in range(2):
            moving = i if finger == 0 else j
            for q in range(nbr_off[moving], nbr_off[moving + 1]):
                k = nbr[q]
                v = k * n + j if finger == 0 else i * n + k
                if not added[v]:
                    continue
                ru, rv = _find(parent, u), _find(parent, v)
                if ru != rv:
                    parent[ru] = rv
                    escaped[rv] = escaped[rv] or escaped[ru]
        for qi in range(queries.shape[0]):
            if result[qi] == np.inf:
                a = queries[qi, 0] * n + queries[qi, 1]
                if added[a] and escaped[_find(parent, a)]:
                    result[qi] = val
    return result


def grid_upper_bound(shape, lo, hi, h, query_points):
    """Grid minimax d* for each query (a pair of grid point indices) — an upper bound."""
    # grid coordinates rounded so that vertices on the grid are hit exactly
    xs = np.round(lo[0] + h * np.arange(round((hi[0] - lo[0]) / h) + 1), 12)
    ys = np.round(lo[1] + h * np.arange(round((hi[1] - lo[1]) / h) + 1), 12)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    free = ~shapely.contains_xy(shape, gx, gy)
    idx = -np.ones(gx.shape, dtype=np.int64)
    idx[free] = np.arange(free.sum())
    points = np.c_[gx[free], gy[free]]
    nbrs = [[] for _ in range(len(points))]
    segments, pairs = [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        for i in range(gx.shape[0]):
            for j in range(gx.shape[1]):
                i2, j2 = i + di, j + dj
                if 0 <= i2 < gx.shape[0] and 0 <= j2 < gx.shape[1] and free[i, j] and free[i2, j2]:
                    segments.append(LineString([(gx[i, j], gy[i, j]), (gx[i2, j2], gy[i2, j2])]))
                    pairs.append((idx[i, j], idx[i2, j2]))
    # a move is allowed only if the segment does not meet the interior of the shape
    blocked = shapely.relate_pattern(np.array(segments), shape, "T********")
    for (a, b), bad in zip(pairs, blocked, strict=True):
        if not bad:
            nbrs[a].append(b)
            nbrs[b].append(a)
    off = np.zeros(len(points) + 1, dtype=np.int64)
    off[1:] = np.cumsum([len(x) for x in nbrs])
    flat = np.array([k for x in nbrs for k in x], dtype=np.int64)
    snapped = []
    for pair in query_points:
        snapped.append([int(np.argmin(np.sum((points - p) ** 2, axis=1))) for p in pair])
    queries = np.array(snapped, dtype=np.int64)
    return _grid_dstar(points, off, flat, queries), points[queries]


CASES = {
    "dumbbell": (dumbbell(1.0, 0.3, 1.0), (-0.5, -0.5), (3.5, 1.5)),
    "u": (u_shape(3.0, 3.0, 1.0), (-0.5, -0.5), (3.5, 3.5)),
    "star": (star(np.array([1.0, 0.45, 1.0, 0.4, 1.0, 0.5, 1.0, 0.35])), (-1.5, -1.5), (1.5, 1.5)),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_solver_never_exceeds_the_grid_bound_and_is_close_on_a_fine_grid(name):
    shape, lo, hi = CASES[name]
    result = cage(family_from_polygons(shape), fingers=2)
    rng = np.random.default_rng(1)
    # queries: every caging representative, nudged off the boundary, plus random formations
    queries = []
    for s in result.caging_sets:
        centre = s.representative.mean(axis=0)
        queries.append(s.representative + 0.06 * (s.representative - centre)
                       / (np.linalg.norm(s.representative - centre, axis=1, keepdims=True)
                          + 1e-12))
    while len(queries) < len(result.caging_sets) + 12:
        pts = rng.uniform(lo, hi, size=(2, 2))
        if not shapely.contains_xy(shape, pts[:, 0], pts[:, 1]).any():
            queries.append(pts)
    gaps = {}
    for h in (0.1, 0.05):
        bound, snapped = grid_upper_bound(shape, np.array(lo), np.array(hi), h, queries)
        solver = np.array([result.query(q).max_dispersion for q in snapped])
        tol = 1e-9 * float(np.max(np.subtract(hi, lo))) ** 2 * 10
        assert np.all(solver <= bound + tol), (h, solver, bound)
        cages = slice(0, len(result.caging_sets))
        gaps[h] = (bound[cages] - solver[cages]) / solver[cages]
    assert result.caging_sets, "each test shape has a two-finger cage"
    # the bound converges: the fine grid is within a few percent at the cages
    assert np.all(gaps[0.05] <= 0.05), gaps
    assert np.all(gaps[0.05] <= gaps[0.1] + 1e-9)
