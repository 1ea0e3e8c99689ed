"""Exact relations between a closed triangle mesh and convex polyhedra.

Two facts make containment provable without sampling:

* a convex polyhedron K lies inside the solid M bounded by a closed mesh iff
  no mesh triangle meets the interior of K and one interior point of K is in
  M (the interior of K is connected and does not cross ∂M);
* for a convex C, every extreme point of M ∩ C is a vertex of a mesh triangle
  clipped to C or a vertex of C inside M, so the hull of those points is
  exactly hull(M ∩ C);
* a segment from a point of M that crosses no triangle lies in M, so the
  gap between two pieces inside M is measured along their nearest points.

Triangles are clipped against the planes of K with Sutherland–Hodgman (numba);
points are located by their winding number, which stays near 0 or 1 unless a
point is within rounding of the surface.
"""

from __future__ import annotations

import numba
import numpy as np

from scan2cage.geometry.polytope import ConvexPolytope, nearest_points

__all__ = [
    "clip_triangles",
    "largest_gap",
    "polyhedron_in_solid",
    "slits",
    "solid_hull_points",
    "triangles_meeting",
    "winding_numbers",
]


def winding_numbers(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Winding number of each point w.r.t. the closed, outward-oriented triangles (t, 3, 3).

    1 inside, 0 outside (Van Oosterom–Strackee solid angles, summed).

    >>> import trimesh
    >>> cube = trimesh.creation.box()
    >>> np.round(winding_numbers(cube.triangles, np.array([[0, 0, 0], [2, 0, 0.0]])), 6)
    array([1., 0.])
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    return _winding_kernel(np.ascontiguousarray(triangles, dtype=float),
                           np.ascontiguousarray(points))


@numba.njit(cache=True, parallel=True)
def _winding_kernel(tris, points):  # pragma: no cover - compiled
    out = np.empty(points.shape[0])
    for p in numba.prange(points.shape[0]):
        total = 0.0
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        for t in range(tris.shape[0]):
            ax, ay, az = tris[t, 0, 0] - px, tris[t, 0, 1] - py, tris[t, 0, 2] - pz
            bx, by, bz = tris[t, 1, 0] - px, tris[t, 1, 1] - py, tris[t, 1, 2] - pz
            cx, cy, cz = tris[t, 2, 0] - px, tris[t, 2, 1] - py, tris[t, 2, 2] - pz
            la = np.sqrt(ax * ax + ay * ay + az * az)
            lb = np.sqrt(bx * bx + by * by + bz * bz)
            lc = np.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
            den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
                   + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
            total += np.arctan2(det, den)
        out[p] = total / (2.0 * np.pi)
    return out


@numba.njit(cache=True)
def _clip_kernel(tris, normals, offsets):  # pragma: no cover - compiled
    n, m = tris.shape[0], normals.shape[0]
    cap = 3 + m
    out = np.zeros((n, cap, 3))
    counts = np.zeros(n, dtype=np.int64)
    cur = np.zeros((cap, 3))
    nxt = np.zeros((cap, 3))
    for t in range(n):
        k = 3
        for i in range(3):
            cur[i] = tris[t, i]
        for p in range(m):
            if k == 0:
                break
            nk = 0
            for i in range(k):
                a = cur[i]
                b = cur[(i + 1) % k]
                da = normals[p, 0] * a[0] + normals[p, 1] * a[1] + normals[p, 2] * a[2] - offsets[p]
                db = normals[p, 0] * b[0] + normals[p, 1] * b[1] + normals[p, 2] * b[2] - offsets[p]
                if da <= 0.0:
                    nxt[nk] = a
                    nk += 1
                if (da < 0.0 < db) or (db < 0.0 < da):
                    s = da / (da - db)
                    nxt[nk] = a + s * (b - a)
                    nk += 1
            k = nk
            for i in range(k):
                cur[i] = nxt[i]
        counts[t] = k
        for i in range(k):
            out[t, i] = cur[i]
    return out, counts


def clip_triangles(
    triangles: np.ndarray, normals: np.ndarray, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle ∩ {normals @ x <= offsets}: polygon vertices (t, 3 + m, 3) and their counts.

    >>> pts, k = clip_triangles(np.array([[[0, 0, 0], [2, 0, 0], [0, 2, 0.0]]]),
    ...                         np.array([[1.0, 0, 0]]), np.array([1.0]))
    >>> int(k[0])
    4
    """
    tris = np.ascontiguousarray(triangles, dtype=float).reshape(-1, 3, 3)
    return _clip_kernel(tris, np.ascontiguousarray(normals, dtype=float),
                        np.ascontiguousarray(offsets, dtype=float))


def triangles_meeting(triangles: np.ndarray, poly: ConvexPolytope, grow: float) -> np.ndarray:
    """Indices of the triangles that meet ``poly`` grown by ``grow`` (its planes moved out).

    Cheap rejections first (a triangle wholly beyond one plane), then exact clipping.

    >>> tris = np.array([[[0.5, 0.5, 2], [3, 0.5, 2], [0.5, 3, 2.0]],    # above the box
    ...                  [[0.5, 0.5, 0.5], [3, 0.5, 0.5], [0.5, 3, 0.5]]])  # through it
    >>> triangles_meeting(tris, ConvexPolytope.box(np.zeros(3), np.ones(3)), 0.0).tolist()
    [1]
    """
    offsets = poly.b + grow
    side = np.einsum("tvk,fk->tvf", triangles, poly.A) - offsets  # (t, 3, F)
    candidates = np.nonzero(~(side.min(axis=1) > 0).any(axis=1))[0]
    if len(candidates) == 0:
        return candidates
    _, counts = clip_triangles(triangles[candidates], poly.A, offsets)
    return candidates[counts > 0]


def polyhedron_in_solid(triangles: np.ndarray, poly: ConvexPolytope, margin: float) -> bool:
    """Proof that ``poly`` lies in the solid: no triangle meets it grown by ``margin``, and its
    centroid is inside. ``margin`` (≫ rounding) keeps the answer robust.

    >>> import trimesh
    >>> cube = np.asarray(trimesh.creation.box().triangles)  # [-0.5, 0.5]³
    >>> polyhedron_in_solid(cube, ConvexPolytope.box(np.full(3, -0.4), np.full(3, 0.4)), 1e-6)
    True
    >>> polyhedron_in_solid(cube, ConvexPolytope.box(np.full(3, -0.4), np.full(3, 0.6)), 1e-6)
    False
    """
    if len(triangles_meeting(triangles, poly, margin)):
        return False
    return bool(winding_numbers(triangles, poly.centroid()[None])[0] > 0.5)


def solid_hull_points(triangles: np.ndarray, poly: ConvexPolytope) -> np.ndarray:
    """Points whose convex hull is hull(solid ∩ poly): clipped triangle vertices and the
    vertices of ``poly`` inside the solid (see module docstring). Empty when they do not meet.

    A vertex counts as inside unless its winding number is clearly 0, so rounding only
    ever adds points (a larger hull).

    >>> import trimesh
    >>> cube = np.asarray(trimesh.creation.box().triangles)  # [-0.5, 0.5]³
    >>> pts = solid_hull_points(cube, ConvexPolytope.box(np.zeros(3), np.ones(3)))
    >>> pts.min(axis=0).tolist(), pts.max(axis=0).tolist()
    ([0.0, 0.0, 0.0], [0.5, 0.5, 0.5])
    """
    side = np.einsum("tvk,fk->tvf", triangles, poly.A) - poly.b
    candidates = np.nonzero(~(side.min(axis=1) > 0).any(axis=1))[0]
    pts, counts = clip_triangles(triangles[candidates], poly.A, poly.b)
    mask = np.arange(pts.shape[1])[None, :] < counts[:, None]
    clipped = pts[mask]
    inside = poly.vertices[winding_numbers(triangles, poly.vertices) > 0.25]
    return np.vstack([clipped, inside])


def _segment_crosses(triangles: np.ndarray, p: np.ndarray, q: np.ndarray) -> bool:
    """True when the closed segment pq meets a triangle (edges and vertices included)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    u, w = p - a, q - a
    n = np.cross(b - a, c - a)
    su, sw = np.einsum("tk,tk->t", u, n), np.einsum("tk,tk->t", w, n)
    hit = (su * sw <= 0) & (su != sw)
    if not hit.any():
        return False
    t = su[hit] / (su[hit] - sw[hit])
    x = p + t[:, None] * (q - p)
    a, b, c, n = a[hit], b[hit], c[hit], n[hit]
    inside = [np.einsum("tk,tk->t", np.cross(e1 - e0, x - e0), n) >= 0
              for e0, e1 in ((a, b), (b, c), (c, a))]
    return bool((inside[0] & inside[1] & inside[2]).any())


def _segment_enters(poly: ConvexPolytope, p: np.ndarray, q: np.ndarray, tol: float) -> bool:
    """True when the segment pq runs through ``poly`` for longer than ``tol``."""
    d, s = q - p, poly.b - poly.A @ p
    rate = poly.A @ d
    lo, hi = 0.0, 1.0
    for r, slack in zip(rate, s, strict=True):
        if abs(r) <= 1e-300:
            if slack < 0:
                return False
        elif r > 0:
            hi = min(hi, slack / r)
        else:
            lo = max(lo, slack / r)
    return (hi - lo) * float(np.linalg.norm(d)) > tol


def slits(triangles: np.ndarray, pieces: list[ConvexPolytope], tol: float
          ) -> list[tuple[float, int, int, np.ndarray, np.ndarray]]:
    """Every slit between neighbouring pieces inside the solid: (width, i, j, p, q) with p, q
    nearest points of pieces i < j, widest first.

    Two pieces count as neighbours inside the solid when the segment between their
    nearest points (one such pair, when faces are parallel) crosses no triangle (so it
    runs inside the solid) and no third piece (else that piece lies between them); they
    leave a slit when they are farther apart than ``tol``. A point finger passes a slit
    of any width.
    """
    out = []
    for i in range(len(pieces)):
        for j in range(i + 1, len(pieces)):
            dist, p, q = nearest_points(pieces[i].vertices, pieces[j].vertices, tol)
            if dist == 0.0 or _segment_crosses(triangles, p, q):
                continue
            if not any(_segment_enters(pieces[k], p, q, tol) for k in range(len(pieces))
                       if k not in (i, j)):
                out.append((dist, i, j, p, q))
    return sorted(out, key=lambda s: -s[0])


def largest_gap(triangles: np.ndarray, pieces: list[ConvexPolytope], tol: float
                ) -> tuple[float, tuple[int, int] | None]:
    """The widest slit between neighbouring pieces inside the solid (``slits``) and the
    pieces' indices; 0 and None when every neighbour meets its neighbours.

    >>> import trimesh
    >>> slab = np.asarray(trimesh.creation.box((3.0, 1, 1)).triangles)  # x ∈ [−1.5, 1.5]
    >>> left = ConvexPolytope.box([-1.4, -0.4, -0.4], [-0.1, 0.4, 0.4])
    >>> right = ConvexPolytope.box([0.1, -0.4, -0.4], [1.4, 0.4, 0.4])
    >>> gap, pair = largest_gap(slab, [left, right], 1e-9)
    >>> round(gap, 12), pair
    (0.2, (0, 1))
    >>> largest_gap(slab, [left, ConvexPolytope.box([-0.2, -0.4, -0.4], [1.4, 0.4, 0.4])], 1e-9)
    (0.0, None)
    """
    found = slits(triangles, pieces, tol)
    return (found[0][0], found[0][1:3]) if found else (0.0, None)
