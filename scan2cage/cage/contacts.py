"""Pinches: cells that meet only in a lower-dimensional face no chain of facets goes around.

The roadmap's edges cross shared facets. Two cells that touch in a point (or, in
3D, a segment) are still joined when the cells containing that contact are
connected through facets containing it: a finger can stay on the contact while
it changes cells, so those facet edges are never worse than crossing the
contact directly. Where obstacle pieces touch at a corner or an edge nothing
goes around (a pinch), and a finger passing through the contact (touching the
object is allowed) has no edge. Each such pair gets the contact itself as an
extra crossing, so the search sees every way out (docs/design.md, 'One finger
at a time').

A contact is found as the convex hull of the vertices of one cell lying in the
other and, in 3D, of the points where an edge of one crosses an edge of the
other: for two convex polytopes with disjoint interiors those are all the
vertices of their intersection. Nearness is decided to ``CONTACT_REL_TOL`` ×
the box's size; a looser test only finds more contacts (more ways out, lower
d*: the safe side).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from scan2cage.cage.complex import CellComplex
from scan2cage.geometry.polytope import ConvexPolytope, hull_inequalities

__all__ = ["CONTACT_REL_TOL", "Contact", "pinch_contacts"]

CONTACT_REL_TOL = 1e-8


@dataclass(frozen=True)
class Contact:
    """The lower-dimensional intersection of cells a < b, as an H- and V-polytope.

    Points satisfy ``eq_normal · x = eq_offset`` and ``A x <= b`` (the other normals of the
    complement as ± pairs, then the hull inside the affine hull); ``vertices`` span it.
    """

    cells: tuple[int, int]
    vertices: np.ndarray  # (k, η)
    A: np.ndarray
    b: np.ndarray
    eq_normal: np.ndarray | None
    eq_offset: float


def pinch_contacts(cx: CellComplex) -> list[Contact]:
    """Every pair of cells meeting in a pinch (see module docstring), with its contact."""
    tol = CONTACT_REL_TOL * float(np.max(cx.box[1] - cx.box[0]))
    cells = _PaddedCells(cx.cells)
    adjacent: dict[int, set[int]] = defaultdict(set)
    for a, b in np.asarray(cx.facet_cells).reshape(-1, 2).tolist():
        adjacent[a].add(b)
        adjacent[b].add(a)
    pairs = [(a, b) for a, b in _overlapping_boxes(cells.lo, cells.hi, tol)
             if b not in adjacent[a]]
    joined: dict[bytes, np.ndarray] = {}  # contact → component label of each cell around it
    out: list[Contact] = []
    for (a, b), points in zip(pairs, cells.contact_points(pairs, tol), strict=True):
        if len(points) == 0:
            continue
        key = np.round(points / tol).astype(np.int64).tobytes()
        if key not in joined:
            joined[key] = _components_around(points, cells, adjacent, tol)
        label = joined[key]
        if label[a] >= 0 and label[a] == label[b]:
            continue
        out.append(_contact(a, b, points, tol))
    return out


class _PaddedCells:
    """Every cell's vertices and inequalities in padded arrays, for tests over many at once."""

    def __init__(self, cells: tuple[ConvexPolytope, ...]) -> None:
        self.cells = cells
        n, eta = len(cells), cells[0].dimension
        nv = max(len(c.vertices) for c in cells)
        nr = max(len(c.b) for c in cells)
        self.V = np.zeros((n, nv, eta))
        self.has_v = np.zeros((n, nv), dtype=bool)
        self.A = np.zeros((n, nr, eta))
        self.b = np.ones((n, nr))  # padding rows 0 · x <= 1 hold everywhere
        for i, c in enumerate(cells):
            self.V[i, : len(c.vertices)] = c.vertices
            self.V[i, len(c.vertices):] = c.vertices[0]
            self.has_v[i, : len(c.vertices)] = True
            self.A[i, : len(c.b)] = c.A
            self.b[i, : len(c.b)] = c.b
        self.lo = self.V.min(axis=1)
        self.hi = self.V.max(axis=1)

    def inside(self, cell_ids: np.ndarray, points: np.ndarray, tol: float) -> np.ndarray:
        """(len(cell_ids), k): does cell i hold point k (within tol)?"""
        slack = np.einsum("crd,kd->ckr", self.A[cell_ids], points) - self.b[cell_ids][:, None]
        return (slack <= tol).all(axis=2)

    def contact_points(self, pairs: list[tuple[int, int]], tol: float,
                       chunk: int = 4096) -> list[np.ndarray]:
        """For each pair, the vertices of its two cells' intersection (empty when apart): the
        vertices of one inside the other and, in 3D, where their edges cross (module doc)."""
        out: list[np.ndarray] = []
        for start in range(0, len(pairs), chunk):
            pa, pb = np.array(pairs[start: start + chunk], dtype=np.int64).reshape(-1, 2).T
            a_in_b = self._vertices_inside(pa, pb, tol)
            b_in_a = self._vertices_inside(pb, pa, tol)
            touch = a_in_b.any(axis=1) | b_in_a.any(axis=1)
            for k, (a, b) in enumerate(zip(pa, pb, strict=True)):
                p, q = self.cells[a], self.cells[b]
                crossing = p.dimension == 3 and not _separated_by_a_face(p, q, tol)
                if not (touch[k] or crossing):
                    out.append(np.zeros((0, p.dimension)))  # apart (2D: no vertex in the other)
                    continue
                parts = [self.V[a][a_in_b[k]], self.V[b][b_in_a[k]]]
                if crossing:
                    parts.append(_edge_crossings(p, q, tol))
                out.append(_unique_points(np.concatenate(parts), tol))
        return out

    def _vertices_inside(self, of: np.ndarray, within: np.ndarray, tol: float) -> np.ndarray:
        slack = np.einsum("prd,pvd->pvr", self.A[within], self.V[of]) - self.b[within][:, None]
        return (slack <= tol).all(axis=2) & self.has_v[of]


def _overlapping_boxes(lo: np.ndarray, hi: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Pairs a < b whose bounding boxes overlap within tol (sweep along the first axis)."""
    order = np.argsort(lo[:, 0], kind="stable")
    start = lo[order, 0]
    ends = np.searchsorted(start, hi[order, 0] + tol, side="right")
    pairs = []
    for k, i in enumerate(order):
        others = order[k + 1: ends[k]]
        if len(others) == 0:
            continue
        ok = ((lo[others] <= hi[i] + tol) & (hi[others] >= lo[i] - tol)).all(axis=1)
        for j in others[ok]:
            pairs.append((int(min(i, j)), int(max(i, j))))
    return pairs


def _unique_points(points: np.ndarray, tol: float) -> np.ndarray:
    if len(points) == 0:
        return points
    keys = np.round(points / max(tol, 1e-300)).astype(np.int64)
    return points[np.sort(np.unique(keys, axis=0, return_index=True)[1])]


def _separated_by_a_face(p: ConvexPolytope, q: ConvexPolytope, tol: float) -> bool:
    return bool(((q.vertices @ p.A.T - p.b).min(axis=0) > tol).any()
                or ((p.vertices @ q.A.T - q.b).min(axis=0) > tol).any())


def _edges(p: ConvexPolytope, tol: float) -> np.ndarray:
    """(k, 2, 3) segments between vertices sharing two facet planes (edges, or parts of one)."""
    tight = (np.abs(p.vertices @ p.A.T - p.b) <= tol).astype(np.int64)
    common = tight @ tight.T
    i, j = np.nonzero(np.triu(common >= 2, 1))
    return np.stack([p.vertices[i], p.vertices[j]], axis=1)


def _edge_crossings(p: ConvexPolytope, q: ConvexPolytope, tol: float) -> np.ndarray:
    """Points where an edge of p passes within tol of an edge of q (non-parallel edges)."""
    ep, eq = _edges(p, tol), _edges(q, tol)
    if len(ep) == 0 or len(eq) == 0:
        return np.zeros((0, 3))
    p0, d1 = ep[:, None, 0], (ep[:, 1] - ep[:, 0])[:, None]
    q0, d2 = eq[None, :, 0], (eq[:, 1] - eq[:, 0])[None]
    r = p0 - q0
    a, e = (d1 * d1).sum(-1), (d2 * d2).sum(-1)
    b, c, f = (d1 * d2).sum(-1), (d1 * r).sum(-1), (d2 * r).sum(-1)
    den = a * e - b * b
    crossing = den > 1e-12 * a * e  # parallel edges meet only where a vertex lies in the other
    den = np.where(crossing, den, 1.0)
    s = (b * f - c * e) / den
    t = (a * f - b * c) / den
    x, y = p0 + s[..., None] * d1, q0 + t[..., None] * d2
    slack_s, slack_t = tol / np.sqrt(a), tol / np.sqrt(e)
    near = (crossing & (s >= -slack_s) & (s <= 1 + slack_s) & (t >= -slack_t)
            & (t <= 1 + slack_t) & (np.linalg.norm(x - y, axis=-1) <= tol))
    return (0.5 * (x + y))[near]


def _components_around(points: np.ndarray, cells: _PaddedCells,
                       adjacent: dict[int, set[int]], tol: float) -> np.ndarray:
    """For each cell, which component of the cells containing the contact it is in (−1: it
    does not contain it), components joined by facets (which then contain the contact too:
    a facet is its two cells' intersection)."""
    p_lo, p_hi = points.min(axis=0), points.max(axis=0)
    near = np.flatnonzero(((cells.lo <= p_lo + tol) & (cells.hi >= p_hi - tol)).all(axis=1))
    around = near[cells.inside(near, points, tol).all(axis=1)]
    holds = np.zeros(len(cells.cells), dtype=bool)
    holds[around] = True
    label = np.full(len(cells.cells), -1, dtype=np.int64)
    for c in around:
        if label[c] >= 0:
            continue
        label[c] = c
        stack = [int(c)]
        while stack:
            for d in adjacent[stack.pop()]:
                if holds[d] and label[d] < 0:
                    label[d] = c
                    stack.append(d)
    return label


def _contact(a: int, b: int, points: np.ndarray, tol: float) -> Contact:
    """The polytope spanned by ``points`` in its own affine hull (see ``Contact``)."""
    eta = points.shape[1]
    centre = points.mean(axis=0)
    _, sv, vt = np.linalg.svd(points - centre)
    k = int(np.sum(sv > 10 * tol)) if len(sv) else 0
    along, across = vt[:k], vt[k:]
    rows_a: list[np.ndarray] = []
    rows_b: list[np.ndarray] = []
    eq_normal, eq_offset = None, 0.0
    if len(across):
        eq_normal, eq_offset = across[0], float(across[0] @ centre)
        for n in across[1:]:
            rows_a += [n, -n]
            rows_b += [float(n @ centre), -float(n @ centre)]
    if k:
        local = (points - centre) @ along.T
        a_local, b_local = hull_inequalities(local)
        lifted = a_local @ along
        rows_a += list(lifted)
        rows_b += list(b_local + lifted @ centre)
    A = np.array(rows_a, dtype=float).reshape(-1, eta)
    return Contact((a, b), points, A, np.array(rows_b, dtype=float), eq_normal, eq_offset)
