"""Convex polytopes in R^η, held in both representations.

The solver needs inequalities (to locate points, to project) and vertices (to
evaluate support functions for certified lower bounds), so a polytope keeps
both, computed once from its vertices.

:class:`ConvexPolytope` is the type every family, cell and solver input holds.
The 3D BSP code (simplification, the 3D cell complex) works on
:class:`~scan2cage.geometry.polyhedron.Polyhedron`, the same two representations
under other names (``normals``/``offsets`` for ``A``/``b``) whose planes are kept
exact through the cuts and whose "every plane is a facet" holds to the caller's
tolerance; :func:`~scan2cage.geometry.polyhedron.to_convex_polytope` hands one over
without a hull recomputed. They are one concept: merging them is a rename of those
fields across ``geometry/simplify.py``, ``cells/spatial.py``,
``geometry/containment.py`` and ``geometry/cspace_mesh.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from scan2cage.errors import InvalidGeometry

__all__ = ["ConvexPolytope", "hull_inequalities"]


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
    """A bounded, full-dimensional convex polytope: vertices and ``A x <= b`` with unit rows."""

    vertices: np.ndarray
    A: np.ndarray
    b: np.ndarray

    @classmethod
    def from_points(cls, points: np.ndarray) -> ConvexPolytope:
        """Convex hull of ``points`` (shape (k, η)).

        >>> square = ConvexPolytope.from_points(np.array([[0, 0], [2, 0], [0, 2], [0.5, 0.5]]))
        >>> square.vertices.shape
        (3, 2)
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

    @property
    def dimension(self) -> int:
        return int(self.vertices.shape[1])

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Boolean mask of ``points`` (shape (k, η)) inside the closed polytope, within ``tol``."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all(points @ self.A.T <= self.b + tol, axis=1)

    def volume(self) -> float:
        """Area in 2D, volume in 3D."""
        if self.dimension == 1:
            return float(np.ptp(self.vertices))
        return float(ConvexHull(self.vertices).volume)
