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
    lo = np.array([c.vertices.min(axis=0) for c in cx.cells]).reshape(-1, cx.dimension)
    hi = np.array([c.vertices.max(axis=0) for c in cx.cells]).reshape(-1, cx.dimension)
    adjacent: dict[int, set[int]] = defaultdict(set)
    for a, b in np.asarray(cx.facet_cells).reshape(-1, 2).tolist():
        adjacent[a].add(b)
        adjacent[b].add(a)
    out: list[Contact] = []
    for a, b in _overlapping_boxes(lo, hi, tol):
        if b in adjacent[a]:
            continue
        points = _contact_points(cx.cells[a], cx.cells[b], tol)
        if len(points) == 0:
            continue
        if _joined_around(a, b, points, cx.cells, lo, hi, adjacent, tol):
            continue
        out.append(_contact(a, b, points, tol))
    return out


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


def _contact_points(p: ConvexPolytope, q: ConvexPolytope, tol: float) -> np.ndarray:
    """The vertices of p ∩ q for convex p, q with disjoint interiors (empty if apart)."""
    parts = [p.vertices[q.contains(p.vertices, tol)], q.vertices[p.contains(q.vertices, tol)]]
    if p.dimension == 3 and not _separated_by_a_face(p, q, tol):
        parts.append(_edge_crossings(p, q, tol))
    points = np.concatenate(parts)
    if len(points) == 0:
        return points
    keys = np.round(points / max(tol, 1e-300)).astype(np.int64)
    return points[np.unique(keys, axis=0, return_index=True)[1]]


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


def _joined_around(a: int, b: int, points: np.ndarray, cells: tuple[ConvexPolytope, ...],
                   lo: np.ndarray, hi: np.ndarray, adjacent: dict[int, set[int]],
                   tol: float) -> bool:
    """Are a and b connected through cells containing the contact, by facets (which then
    contain it too: a facet is its two cells' intersection)?"""
    p_lo, p_hi = points.min(axis=0), points.max(axis=0)
    near = np.flatnonzero(((lo <= p_lo + tol) & (hi >= p_hi - tol)).all(axis=1))
    around = {int(c) for c in near if cells[c].contains(points, tol).all()}
    seen, stack = {a}, [a]
    while stack:
        c = stack.pop()
        for d in adjacent[c]:
            if d == b:
                return True
            if d in around and d not in seen:
                seen.add(d)
                stack.append(d)
    return False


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
