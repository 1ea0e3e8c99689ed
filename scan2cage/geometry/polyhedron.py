"""Bounded convex polyhedra in R³ as facet planes plus vertices, cut by planes.

The 3D simplification and cell complex work by repeatedly splitting convex
regions by planes (a BSP), so a region keeps its planes ``n·x <= c`` (unit
``n``; the planes are exact, taken from the pieces they came from) and its
vertices (recomputed at each split from the edges the plane crosses). Every
decision is made to an absolute tolerance ``tol`` the caller derives from the
scene's size: a vertex within ``tol`` of a plane lies on it.

:class:`Polyhedron` holds what a
:class:`~scan2cage.geometry.polytope.ConvexPolytope` holds (3D only, under the
names ``normals``/``offsets``); the pieces leave this module as ConvexPolytopes
(:func:`to_convex_polytope`), the type families and cells carry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.polytope import ConvexPolytope, hull_inequalities

__all__ = [
    "Polyhedron",
    "box_polyhedron",
    "clip_polyhedron",
    "face_polygon",
    "hull_polyhedron",
    "nearest_points",
    "polyhedron_volume",
    "split_polyhedron",
    "subtract_polyhedron",
    "to_convex_polytope",
]


@dataclass(frozen=True)
class Polyhedron:
    """A bounded, full-dimensional convex polyhedron: ``normals @ x <= offsets`` and its vertices.

    Every plane is a facet (it holds at least three vertices); vertices are distinct.
    """

    normals: np.ndarray  # (F, 3) unit
    offsets: np.ndarray  # (F,)
    vertices: np.ndarray  # (V, 3)

    def centroid(self) -> np.ndarray:
        """The mean of the vertices: an interior point."""
        return self.vertices.mean(axis=0)


def box_polyhedron(lo: np.ndarray, hi: np.ndarray) -> Polyhedron:
    """The axis-aligned box [lo, hi].

    >>> box_polyhedron(np.zeros(3), np.ones(3)).vertices.shape
    (8, 3)
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    eye = np.eye(3)
    normals = np.vstack([eye, -eye])
    offsets = np.concatenate([hi, -lo])
    corners = np.array([[(hi if (k >> i) & 1 else lo)[i] for i in range(3)] for k in range(8)])
    return Polyhedron(normals, offsets, corners)


def hull_polyhedron(points: np.ndarray) -> Polyhedron:
    """The convex hull of ``points`` (coplanar Qhull facets merged).

    >>> len(hull_polyhedron(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])).offsets)
    4
    """
    points = np.asarray(points, dtype=float)
    try:
        verts = points[ConvexHull(points).vertices]
    except (QhullError, ValueError) as exc:
        raise InvalidGeometry(f"the convex hull of {len(points)} points in R³ is flat") from exc
    normals, offsets = hull_inequalities(verts)
    return Polyhedron(normals, offsets, verts)


def to_convex_polytope(poly: Polyhedron) -> ConvexPolytope:
    """The same polyhedron as the solver's ``ConvexPolytope`` (no hull recomputed)."""
    return ConvexPolytope(poly.vertices.copy(), poly.normals.copy(), poly.offsets.copy())


def _dedup(points: np.ndarray, tol: float) -> np.ndarray:
    close = np.abs(points[:, None, :] - points[None, :, :]).max(axis=2) <= tol
    return points[~np.tril(close, -1).any(axis=1)]


def _facets_only(normals: np.ndarray, offsets: np.ndarray, verts: np.ndarray, tol: float):
    """Drop planes that hold fewer than three vertices (redundant or touching in an edge)."""
    incident = np.abs(verts @ normals.T - offsets) <= tol
    keep = incident.sum(axis=0) >= 3
    return normals[keep], offsets[keep]


def split_polyhedron(
    poly: Polyhedron, normal: np.ndarray, offset: float, tol: float
) -> tuple[Polyhedron | None, Polyhedron | None]:
    """The parts of ``poly`` below (``normal·x <= offset``) and above the plane.

    A side is None when no vertex lies more than ``tol`` on it, so neither part
    is thinner than ``tol``.

    >>> below, above = split_polyhedron(box_polyhedron(np.zeros(3), np.ones(3)),
    ...                                 np.array([1.0, 0, 0]), 0.25, 1e-9)
    >>> round(polyhedron_volume(below, 1e-9), 6), round(polyhedron_volume(above, 1e-9), 6)
    (0.25, 0.75)
    """
    verts = poly.vertices
    d = verts @ normal - offset
    if d.max() <= tol:
        return poly, None
    if d.min() >= -tol:
        return None, poly
    incident = (np.abs(verts @ poly.normals.T - poly.offsets) <= tol).astype(np.int32)
    shared = incident @ incident.T
    ia, ib = np.nonzero(np.triu(shared >= 2, 1))  # vertex pairs on two common facets: edges
    cross = (d[ia] < -tol) & (d[ib] > tol) | (d[ia] > tol) & (d[ib] < -tol)
    ia, ib = ia[cross], ib[cross]
    t = d[ia] / (d[ia] - d[ib])
    cut = verts[ia] + t[:, None] * (verts[ib] - verts[ia])
    on = np.abs(d) <= tol
    parts = []
    for side, sign in ((d < -tol) | on, 1.0), ((d > tol) | on, -1.0):
        new_verts = _dedup(np.vstack([verts[side], cut]), tol)
        normals = np.vstack([poly.normals, sign * normal])
        offsets = np.append(poly.offsets, sign * offset)
        normals, offsets = _facets_only(normals, offsets, new_verts, tol)
        parts.append(Polyhedron(normals, offsets, new_verts))
    return parts[0], parts[1]


def clip_polyhedron(
    poly: Polyhedron, normals: np.ndarray, offsets: np.ndarray, tol: float
) -> Polyhedron | None:
    """``poly`` ∩ {normals @ x <= offsets}, or None when that is thinner than ``tol``."""
    for n, c in zip(normals, offsets, strict=True):
        poly, _ = split_polyhedron(poly, n, float(c), tol)
        if poly is None:
            return None
    return poly


def subtract_polyhedron(poly: Polyhedron, cutter: Polyhedron, tol: float) -> list[Polyhedron]:
    """``poly`` minus the interior of the convex ``cutter``: convex pieces, disjoint interiors.

    >>> pieces = subtract_polyhedron(box_polyhedron(np.zeros(3), np.ones(3)),
    ...                              box_polyhedron(np.full(3, 0.5), np.full(3, 2.0)), 1e-9)
    >>> len(pieces), round(sum(polyhedron_volume(p, 1e-9) for p in pieces), 6)
    (3, 0.875)
    """
    if _separated(poly, cutter, tol):
        return [poly]
    out: list[Polyhedron] = []
    rest: Polyhedron | None = poly
    for n, c in zip(cutter.normals, cutter.offsets, strict=True):
        rest, above = split_polyhedron(rest, n, float(c), tol)
        if above is not None:
            out.append(above)
        if rest is None:
            break
    return out


def _separated(a: Polyhedron, b: Polyhedron, tol: float) -> bool:
    """True when a facet plane of one has the other wholly on its far side."""
    if ((b.vertices @ a.normals.T - a.offsets).min(axis=0) >= -tol).any():
        return True
    return bool(((a.vertices @ b.normals.T - b.offsets).min(axis=0) >= -tol).any())


def face_polygon(poly: Polyhedron, face: int, tol: float) -> np.ndarray:
    """The vertices on facet ``face``, in counter-clockwise order seen from outside."""
    n = poly.normals[face]
    pts = poly.vertices[np.abs(poly.vertices @ n - poly.offsets[face]) <= tol]
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    rel = pts - pts.mean(axis=0)
    return pts[np.argsort(np.arctan2(rel @ w, rel @ u))]


def polyhedron_volume(poly: Polyhedron, tol: float) -> float:
    """Volume (Qhull; for a sliver Qhull rejects, pyramids from the centroid over the facets)."""
    try:
        return float(ConvexHull(poly.vertices).volume)
    except QhullError:
        pass
    centre = poly.centroid()
    total = 0.0
    for f in range(len(poly.offsets)):
        ring = face_polygon(poly, f, tol)
        area_vec = np.cross(ring - ring[0], np.roll(ring, -1, axis=0) - ring[0]).sum(axis=0) / 2
        total += abs(area_vec @ poly.normals[f]) * (poly.offsets[f] - poly.normals[f] @ centre) / 3
    return float(total)


def nearest_points(a: np.ndarray, b: np.ndarray,
                   tol: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Distance between the convex hulls of the point sets ``a`` and ``b`` (any dimension),
    with a nearest point of each: Wolfe's minimum-norm-point algorithm on the differences
    ``a_i − b_j`` (their hull is hull(a) ⊖ hull(b)), to ``tol`` (a length; 0 within it).

    >>> unit = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1.0)])
    >>> d, p, q = nearest_points(unit, unit + [3.0, 0.5, 0.0], 1e-12)
    >>> round(d, 12), np.round(p, 12).tolist(), np.round(q, 12).tolist()
    (2.0, [1.0, 0.5, 0.0], [3.0, 0.5, 0.0])
    >>> nearest_points(unit, unit + 0.5, 1e-12)[0]  # overlapping
    0.0
    """
    ia, ib = np.divmod(np.arange(len(a) * len(b)), len(b))
    diff = a[ia] - b[ib]
    support = [int(np.argmin(np.einsum("ij,ij->i", diff, diff)))]
    weights = np.ones(1)
    x = diff[support[0]]
    for _ in range(10 * len(diff)):  # Wolfe: finitely many steps; a cap for rounding
        norm = float(np.linalg.norm(x))
        j = int(np.argmin(diff @ x))
        # every point of the hull lies beyond the plane through diff[j] normal to x
        if norm <= tol or norm - float(diff[j] @ x) / norm <= 1e-3 * tol or j in support:
            break
        kept_support, kept_weights = support, weights
        support, weights = [*support, j], np.append(weights, 0.0)
        for _ in range(len(support)):  # the affine hull's nearest point, or a step towards it
            pts = diff[support]
            k = len(support)
            kkt = np.ones((k + 1, k + 1))
            kkt[:k, :k], kkt[k, k] = pts @ pts.T, 0.0
            mu = np.linalg.lstsq(kkt, np.r_[np.zeros(k), 1.0], rcond=None)[0][:k]
            if (mu > 1e-12).all():
                weights = mu
                break
            out = (mu <= 1e-12) & (weights > mu)
            theta = float(np.min(weights[out] / (weights[out] - mu[out]), initial=1.0))
            weights = weights + theta * (mu - weights)
            keep = weights > 1e-12
            support = [s for s, kept in zip(support, keep, strict=True) if kept]
            weights = weights[keep] / weights[keep].sum()
        x_new = weights @ diff[support]
        if np.linalg.norm(x_new) >= norm:  # rounding: no progress
            support, weights = kept_support, kept_weights
            break
        x = x_new
    dist = float(np.linalg.norm(x))
    p, q = weights @ a[ia[support]], weights @ b[ib[support]]
    return (0.0 if dist <= tol else dist), p, q
