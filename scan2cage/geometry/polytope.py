"""Convex polytopes in R^η, held in both representations, and the 3D cuts on them.

The solver needs inequalities (to locate points, to project) and vertices (to
evaluate support functions for certified lower bounds), so a polytope keeps
both. :class:`ConvexPolytope` is the type every family, cell and solver input
holds, and the one the 3D simplification and cell complex cut.

Those work by repeatedly splitting convex regions by planes (a BSP): a region
keeps its planes ``A x <= b`` exact (taken from the pieces they came from) and
its vertices are recomputed at each split from the edges the plane crosses.
Every such decision is made to an absolute tolerance ``tol`` the caller derives
from the scene's size: a vertex within ``tol`` of a plane lies on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from scan2cage.errors import InvalidGeometry

__all__ = ["ConvexPolytope", "hull_inequalities", "nearest_points"]


def hull_inequalities(
    points: np.ndarray, *, rel_tol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """Unit-normal inequalities ``A x <= b`` of the convex hull of full-dimensional ``points``.

    Duplicate facets (Qhull splits a planar facet into simplices) are merged.

    >>> A, b = hull_inequalities(np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]]))
    >>> len(A)
    4
    """
    points = np.asarray(points, dtype=float)
    dim = points.shape[1]
    if dim == 1:
        lo, hi = points[:, 0].min(), points[:, 0].max()
        return np.array([[1.0], [-1.0]]), np.array([hi, -lo])
    try:
        hull = ConvexHull(points)
    except QhullError as exc:
        raise InvalidGeometry(
            f"convex hull of {len(points)} points in R^{dim} is degenerate"
        ) from exc
    eq = hull.equations  # normal·x + offset <= 0, unit normals
    A, b = eq[:, :dim], -eq[:, dim]
    scale = max(float(np.ptp(points, axis=0).max()), 1e-300)
    keep = _first_of_each(A, b, 1e-9, rel_tol * 1e3 * scale)
    return A[keep].copy(), b[keep].copy()


def _first_of_each(A: np.ndarray, b: np.ndarray, normal_tol: float, offset_tol: float
                   ) -> np.ndarray:
    """Indices kept by the greedy pass "keep row i unless an earlier kept row has the same
    plane (normals within ``normal_tol``, offsets within ``offset_tol``, max-norm)".

    A k-d tree over (normal, offset scaled to the normal tolerance) finds each kept row's
    equals, so a hull of F facets costs O(F log F), not O(F²) (CoACD parts of a smooth
    mesh have hulls of ~20,000 triangles).
    """
    keys = np.c_[A, b * (normal_tol / offset_tol)] if offset_tol > 0 else np.c_[A, b]
    tree = cKDTree(keys)
    removed = np.zeros(len(A), dtype=bool)
    keep: list[int] = []
    for i in range(len(A)):
        if removed[i]:
            continue
        keep.append(i)
        removed[tree.query_ball_point(keys[i], normal_tol * (1 - 1e-12), p=np.inf)] = True
    return np.array(keep, dtype=np.int64)


@dataclass(frozen=True)
class ConvexPolytope:
    """A bounded, full-dimensional convex polytope: vertices and ``A x <= b`` with unit rows.

    Every row of ``A`` is a facet and the vertices are distinct: exactly for a hull
    (:meth:`from_points`, :meth:`box`), to the cutting tolerance for the results of
    :meth:`split`, :meth:`clip` and :meth:`subtract`.
    """

    vertices: np.ndarray
    A: np.ndarray
    b: np.ndarray

    @classmethod
    def from_points(cls, points: np.ndarray) -> ConvexPolytope:
        """Convex hull of ``points`` (shape (k, η)), coplanar Qhull facets merged.

        >>> square = ConvexPolytope.from_points(np.array([[0, 0], [2, 0], [0, 2], [0.5, 0.5]]))
        >>> square.vertices.shape
        (3, 2)
        >>> len(ConvexPolytope.from_points(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0],
        ...                                          [0, 0, 1.0]])).b)
        4
        """
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or len(points) <= points.shape[1]:
            raise InvalidGeometry(f"a polytope in R^{points.shape[-1]} needs more than "
                                  f"{points.shape[-1]} points, got {len(points)}")
        if not np.isfinite(points).all():
            raise InvalidGeometry("polytope vertices must be finite numbers")
        dim = points.shape[1]
        if dim == 1:
            verts = np.array([[points[:, 0].min()], [points[:, 0].max()]])
        else:
            try:
                verts = points[ConvexHull(points).vertices]
            except QhullError as exc:
                raise InvalidGeometry(f"{len(points)} points do not span R^{dim}") from exc
        A, b = hull_inequalities(verts)
        return cls(verts, A, b)

    @classmethod
    def box(cls, lo: np.ndarray, hi: np.ndarray) -> ConvexPolytope:
        """The axis-aligned box [lo, hi] (rows of ``A``: +e_i, then −e_i).

        >>> ConvexPolytope.box(np.zeros(3), np.ones(3)).vertices.shape
        (8, 3)
        """
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        dim = len(lo)
        eye = np.eye(dim)
        corners = np.array([[(hi if (k >> i) & 1 else lo)[i] for i in range(dim)]
                            for k in range(2 ** dim)])
        return cls(corners, np.vstack([eye, -eye]), np.concatenate([hi, -lo]))

    @property
    def dimension(self) -> int:
        return int(self.vertices.shape[1])

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Boolean mask of ``points`` (shape (k, η)) inside the closed polytope, within ``tol``."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all(points @ self.A.T <= self.b + tol, axis=1)

    def centroid(self) -> np.ndarray:
        """The mean of the vertices: an interior point."""
        return self.vertices.mean(axis=0)

    def volume(self, tol: float | None = None) -> float:
        """Length in 1D, area in 2D, volume in 3D (Qhull).

        A 3D sliver Qhull rejects is measured, when ``tol`` is given, as pyramids from the
        centroid over the facets (``tol``: which vertices lie on a facet).

        >>> below, _ = ConvexPolytope.box(np.zeros(3), np.ones(3)).split(
        ...     np.array([1.0, 0, 0]), 0.25, 1e-9)
        >>> round(below.volume(1e-9), 6)
        0.25
        """
        if self.dimension == 1:
            return float(np.ptp(self.vertices))
        try:
            return float(ConvexHull(self.vertices).volume)
        except QhullError:
            if tol is None or self.dimension != 3:
                raise
        centre = self.centroid()
        total = 0.0
        for f in range(len(self.b)):
            ring = self.face_polygon(f, tol)
            area_vec = np.cross(ring - ring[0], np.roll(ring, -1, axis=0) - ring[0]).sum(axis=0) / 2
            total += abs(area_vec @ self.A[f]) * (self.b[f] - self.A[f] @ centre) / 3
        return float(total)

    def face_polygon(self, face: int, tol: float) -> np.ndarray:
        """The vertices on facet ``face`` (3D), in counter-clockwise order seen from outside."""
        _need_3d(self, "face_polygon")
        n = self.A[face]
        pts = self.vertices[np.abs(self.vertices @ n - self.b[face]) <= tol]
        u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        rel = pts - pts.mean(axis=0)
        return pts[np.argsort(np.arctan2(rel @ w, rel @ u))]

    def split(self, normal: np.ndarray, offset: float, tol: float
              ) -> tuple[ConvexPolytope | None, ConvexPolytope | None]:
        """The parts below (``normal·x <= offset``) and above the plane (3D).

        A side is None when no vertex lies more than ``tol`` on it, so neither part
        is thinner than ``tol``; the other side is then this polytope itself.

        >>> below, above = ConvexPolytope.box(np.zeros(3), np.ones(3)).split(
        ...     np.array([1.0, 0, 0]), 0.25, 1e-9)
        >>> round(below.volume(), 6), round(above.volume(), 6)
        (0.25, 0.75)
        """
        _need_3d(self, "split")
        verts = self.vertices
        d = verts @ normal - offset
        if d.max() <= tol:
            return self, None
        if d.min() >= -tol:
            return None, self
        incident = (np.abs(verts @ self.A.T - self.b) <= tol).astype(np.int32)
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
            A = np.vstack([self.A, sign * normal])
            b = np.append(self.b, sign * offset)
            A, b = _facets_only(A, b, new_verts, tol)
            parts.append(ConvexPolytope(new_verts, A, b))
        return parts[0], parts[1]

    def clip(self, A: np.ndarray, b: np.ndarray, tol: float) -> ConvexPolytope | None:
        """This polytope ∩ {A x <= b} (3D), or None when that is thinner than ``tol``."""
        poly: ConvexPolytope | None = self
        for n, c in zip(A, b, strict=True):
            poly, _ = poly.split(n, float(c), tol)
            if poly is None:
                return None
        return poly

    def subtract(self, cutter: ConvexPolytope, tol: float) -> list[ConvexPolytope]:
        """This polytope minus the interior of the convex ``cutter`` (3D): convex pieces,
        disjoint interiors.

        >>> pieces = ConvexPolytope.box(np.zeros(3), np.ones(3)).subtract(
        ...     ConvexPolytope.box(np.full(3, 0.5), np.full(3, 2.0)), 1e-9)
        >>> len(pieces), round(sum(p.volume() for p in pieces), 6)
        (3, 0.875)
        """
        if _separated(self, cutter, tol):
            return [self]
        out: list[ConvexPolytope] = []
        rest: ConvexPolytope | None = self
        for n, c in zip(cutter.A, cutter.b, strict=True):
            rest, above = rest.split(n, float(c), tol)
            if above is not None:
                out.append(above)
            if rest is None:
                break
        return out


def _need_3d(poly: ConvexPolytope, what: str) -> None:
    if poly.dimension != 3:
        raise InvalidGeometry(f"ConvexPolytope.{what} needs a 3D polytope, got "
                              f"{poly.dimension}D")


def _dedup(points: np.ndarray, tol: float) -> np.ndarray:
    close = np.abs(points[:, None, :] - points[None, :, :]).max(axis=2) <= tol
    return points[~np.tril(close, -1).any(axis=1)]


def _facets_only(A: np.ndarray, b: np.ndarray, verts: np.ndarray, tol: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Drop planes that hold fewer than three vertices (redundant or touching in an edge)."""
    incident = np.abs(verts @ A.T - b) <= tol
    keep = incident.sum(axis=0) >= 3
    return A[keep], b[keep]


def _separated(p: ConvexPolytope, q: ConvexPolytope, tol: float) -> bool:
    """True when a facet plane of one has the other wholly on its far side."""
    if ((q.vertices @ p.A.T - p.b).min(axis=0) >= -tol).any():
        return True
    return bool(((p.vertices @ q.A.T - q.b).min(axis=0) >= -tol).any())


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
