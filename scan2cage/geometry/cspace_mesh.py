"""A family of convex pieces grown by a ball finger's radius: inscribed and circumscribed.

A ball finger of radius r centred at x touches a shape P iff x ∈ P ⊕ B(r).
For a union of convex pieces, (∪ Pᵢ) ⊕ B(r) = ∪ (Pᵢ ⊕ B(r)), and each
Pᵢ ⊕ B(r) is convex but round, so it is bracketed by polytopes with few
facets (the solver's time grows with facets):

* outer (circumscribed): the H-polytope {x : n·x ≤ h_P(n) + r} over the
  piece's facet normals and further unit normals n. h_P + r is the support
  function of P ⊕ B(r), so every such halfspace contains it. Normals are
  added greedily (as in the sandwich algorithms for approximating convex
  bodies): the halfspace through the nearest point of P that cuts the
  vertex farthest from P ⊕ B(r), until that vertex is within ``tolerance`` × r
  or one more facet would exceed ``max_facets``.
* inner (inscribed): the same normals at a smaller offset,
  {x : n·x ≤ h_P(n) + s}, with s ≤ r such that every vertex lies within r of
  P (tried first: s = r / (1 + the outer gap), shrunk while a vertex is
  farther). A polytope whose vertices lie in the convex set P ⊕ B(r) lies in
  it; and it contains P (s ≥ 0).

The gaps reported are Hausdorff distances to P ⊕ B(r) as fractions of r:
exact for the outer piece (the farthest point of a polytope from a convex
set is a vertex), estimated on 4,000 directions for the inner one (the
largest h_{P⊕B(r)} − h_inner). Measured on a box: 32 facets give 0.13 r
(outer) and 0.11 r (inner); 12 facets 0.73 r and 0.42 r.
Every construction keeps a margin of 1e-9 × (size + r) on the safe side, so
float rounding cannot cross it.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope, hull_inequalities

__all__ = ["DilatedPiece", "cspace_family_from_meshes", "dilate_family", "dilate_piece"]

_REL_MARGIN = 1e-9


def _fibonacci(n: int) -> np.ndarray:
    """``n`` unit vectors spread evenly over the sphere."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + math.sqrt(5)) * k
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


_GAP_DIRECTIONS = _fibonacci(4000)


def _vertices(a: np.ndarray, b: np.ndarray, inside: np.ndarray) -> np.ndarray:
    try:
        hs = HalfspaceIntersection(np.c_[a, -b], inside)
    except QhullError as exc:
        raise InvalidGeometry("the grown piece's halfspaces do not bound a polytope") from exc
    pts = hs.intersections
    return pts[ConvexHull(pts).vertices]


def _nearest_on(piece_tris: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The nearest point of the convex piece (its boundary triangles) to each outside point."""
    n, m = len(points), len(piece_tris)
    cand = trimesh.triangles.closest_point(np.tile(piece_tris, (n, 1, 1)),
                                           np.repeat(points, m, axis=0)).reshape(n, m, 3)
    d = np.linalg.norm(cand - points[:, None, :], axis=2)
    return cand[np.arange(n), np.argmin(d, axis=1)]


class DilatedPiece(NamedTuple):
    """One convex piece grown by r: ``inner`` ⊆ piece ⊕ B(r) ⊆ ``outer``, with the gaps."""

    inner: ConvexPolytope
    outer: ConvexPolytope
    inner_gap: float  # Hausdorff distance to piece ⊕ B(r) as a fraction of r (estimated)
    outer_gap: float  # the same, exact


def dilate_piece(piece: ConvexPolytope, radius: float, *, max_facets: int = 32,
                 tolerance: float = 0.05) -> DilatedPiece:
    """``piece`` ⊕ B(``radius``) bracketed by polytopes of at most ``max_facets`` facets.

    >>> cube = ConvexPolytope.from_points(np.array(np.meshgrid([0, 1], [0, 1], [0, 1]))
    ...                                   .reshape(3, -1).T.astype(float))
    >>> d = dilate_piece(cube, 0.1)
    >>> len(d.inner.A) <= 32 and len(d.outer.A) <= 32, round(d.outer_gap, 3), round(d.inner_gap, 3)
    (True, 0.128, 0.112)
    """
    if not (math.isfinite(radius) and radius > 0):
        raise InvalidInput(f"a piece grows by a radius > 0, found {radius!r}")
    verts = np.asarray(piece.vertices, dtype=float)
    tris = verts[ConvexHull(verts).simplices]
    inside = verts.mean(axis=0)
    margin = _REL_MARGIN * (float(np.ptp(verts, axis=0).max()) + radius)
    # outer: halfspaces n·x ≤ h_P(n) + r, refined at the vertex farthest from P ⊕ B(r)
    r_out = radius + margin
    a = np.asarray(piece.A, dtype=float)
    b = (verts @ a.T).max(axis=0) + r_out
    corners = _vertices(a, b, inside)
    while True:
        near = _nearest_on(tris, corners)
        excess = np.linalg.norm(corners - near, axis=1) - radius
        k = int(np.argmax(excess))
        if excess[k] <= tolerance * radius:
            break
        n = (corners[k] - near[k]) / np.linalg.norm(corners[k] - near[k])
        a_try = np.vstack([a, n])
        b_try = np.append(b, float((verts @ n).max()) + r_out)
        trial = _vertices(a_try, b_try, inside)
        if len(hull_inequalities(trial)[0]) > max_facets:
            break
        a, b, corners = a_try, b_try, trial
    outer_gap = max(float(excess.max()), 0.0) / radius
    # inner: the same normals at offset s ≤ r, every vertex within r of P
    h = (verts @ a.T).max(axis=0)
    target = radius - margin
    s = target / (1 + outer_gap)
    for _ in range(50):
        inner_corners = _vertices(a, h + s, inside)
        far = float(np.max(np.linalg.norm(inner_corners - _nearest_on(tris, inner_corners),
                                          axis=1)))
        if far <= target:
            break
        s *= target / far * (1 - 1e-6)
    else:
        inner_corners = verts  # the piece itself
    inner = ConvexPolytope.from_points(inner_corners)
    d = _GAP_DIRECTIONS
    inner_gap = float(np.max((verts @ d.T).max(axis=0) + radius
                             - (inner.vertices @ d.T).max(axis=0))) / radius
    return DilatedPiece(inner, ConvexPolytope.from_points(corners), max(inner_gap, 0.0),
                        outer_gap)


def dilate_family(family: ShapeFamily, radius: float, *, max_facets: int = 32,
                  tolerance: float = 0.05) -> ShapeFamily:
    """The C-space family of a ball finger of ``radius``: C⁻ ⊆ P ⊕ B(r) ⊆ C⁺ for every P
    between the family's bounds (3D).

    Inner pieces are inscribed in (inner piece ⊕ B(r)), outer pieces circumscribe
    (outer piece ⊕ B(r)); each has at most ``max_facets`` facets. ``notes`` keep the
    family's and add ``finger_radius``: the radius, the pieces' facet counts and their
    largest gap to the exact dilation as a fraction of r. ``inner_shape`` /
    ``outer_shape`` stay the undilated source meshes (the object to draw under the fingers).

    >>> from scan2cage.geometry.simplify import family_from_meshes
    >>> fam = dilate_family(family_from_meshes(trimesh.creation.box()), 0.05)
    >>> note = fam.notes["finger_radius"]
    >>> note["radius"], note["outer"]["gap_max_fraction_of_r"] < 0.25
    (0.05, True)
    """
    if family.dimension != 3:
        raise InvalidInput(f"dilate_family grows 3D families, found dimension {family.dimension}")
    if isinstance(radius, bool) or not isinstance(radius, int | float) or not math.isfinite(
            radius) or radius < 0:
        raise InvalidInput(f"finger radius must be a finite number >= 0, found {radius!r}")
    lo, hi = family.bounding_box()
    if radius > float(np.max(hi - lo)):
        raise InvalidInput(f"finger radius {radius} is larger than the shape "
                           f"(longest side {float(np.max(hi - lo)):.4g})")
    if max_facets < 6:
        raise InvalidInput(f"max_facets must be at least 6, found {max_facets}")
    if not 0 < tolerance < 1:
        raise InvalidInput(f"tolerance must be in (0, 1) (a fraction of the radius), found "
                           f"{tolerance}")
    if radius == 0:
        return family
    grown_inner = [dilate_piece(p, radius, max_facets=max_facets, tolerance=tolerance)
                   for p in family.inner]
    grown_outer = grown_inner if family.outer is family.inner else [
        dilate_piece(p, radius, max_facets=max_facets, tolerance=tolerance)
        for p in family.outer]
    inner = [(d.inner, d.inner_gap) for d in grown_inner]
    outer = [(d.outer, d.outer_gap) for d in grown_outer]

    def summary(pieces: list[tuple[ConvexPolytope, float]], how: str) -> dict[str, Any]:
        return {"pieces": len(pieces), "facets_max": max(len(p.A) for p, _ in pieces),
                "facets_total": sum(len(p.A) for p, _ in pieces),
                "gap_max_fraction_of_r": max(g for _, g in pieces), "gap": how}

    notes = {**family.notes, "finger_radius": {
        "radius": float(radius), "max_facets": max_facets, "tolerance": tolerance,
        "meaning": "pieces bracket (P ⊕ B(r)): inner inscribed, outer circumscribed; finger "
                   "centres cage the dilated family",
        "inner": summary(inner, f"estimated on {len(_GAP_DIRECTIONS)} directions"),
        "outer": summary(outer, "exact (farthest vertex)")}}
    return ShapeFamily(3, tuple(p for p, _ in inner), tuple(p for p, _ in outer),
                       family.inner_shape, family.outer_shape, notes)


def cspace_family_from_meshes(c_minus: trimesh.Trimesh, p_plus: trimesh.Trimesh, radius: float,
                              opts: Any, *, c_plus: trimesh.Trimesh | None = None,
                              steer_tolerance: float = 0.0,
                              tolerance: float = 0.05,
                              sources: tuple[str, str] = ("C⁻ mesh", "P⁺ mesh")) -> ShapeFamily:
    """The 3D C-space family of a ball finger of ``radius`` from the C⁻ mesh and P⁺'s mesh.

    * C⁻: CoACD pieces proved inside the ``c_minus`` solid (``inner_pieces``), as for any
      inner bound. CoACD's parts only steer, so it may see the mesh simplified by up to
      ``steer_tolerance`` (a fraction of its size; e.g. one voxel, where a voxel mesh's
      staircase is an artefact of the grid): the pieces are proved against ``c_minus``
      itself.
    * C⁺: CoACD pieces proved to cover the ``p_plus`` solid (``outer_pieces``), each then
      circumscribing piece ⊕ B(r) (:func:`dilate_piece`, at most ``opts.max_facets``
      facets): ∪ (Pᵢ ⊕ B(r)) = (∪ Pᵢ) ⊕ B(r) ⊇ P⁺ ⊕ B(r), exact outward, with no CoACD
      on a dilated mesh.

    Every C⁻ piece is then checked to lie in the union of the C⁺ pieces (exact). A C⁻
    reaching outside P⁺ ⊕ B(r) (voxel C⁻ is only kept inside the voxel C⁺, which rounds
    P⁺ ⊕ B(r) outwards by up to a voxel) raises InvalidGeometry — unless ``c_plus``, a
    mesh of a C⁺ ⊇ C⁻, is given: then the C⁺ pieces are CoACD pieces proved to cover it
    instead (as for any outer bound; noted under ``outer.method``).
    ``opts`` is a :class:`~scan2cage.geometry.simplify.SimplifyOptions`.
    """
    from dataclasses import asdict, replace
    from importlib.metadata import version
    from time import perf_counter

    from scan2cage.geometry.mesh import clean_mesh
    from scan2cage.geometry.simplify import (
        check_nested,
        coacd_parts,
        inner_pieces,
        outer_pieces,
        union_volume,
    )

    if not (math.isfinite(radius) and radius > 0):
        raise InvalidInput(f"a C-space family needs a finger radius > 0, found {radius!r}")
    inner_solid, inner_report = clean_mesh(c_minus, source=sources[0])
    outer_solid, outer_report = clean_mesh(p_plus, source=sources[1])
    p_plus_volume = float(outer_solid.volume)
    steer = replace(opts, coacd_input_tolerance=max(opts.coacd_input_tolerance,
                                                    min(steer_tolerance, 0.49)))
    inner_parts, inner_coacd_s = coacd_parts(inner_solid, steer)
    outer_parts, outer_coacd_s = coacd_parts(outer_solid, opts)
    start = perf_counter()
    inn, inn_stats = inner_pieces(inner_solid, inner_parts, opts)
    inner_s = perf_counter() - start
    start = perf_counter()
    base, out_stats = outer_pieces(outer_solid, outer_parts, opts)
    grown = [dilate_piece(p, radius, max_facets=opts.max_facets,
                          tolerance=tolerance) for p in base]
    outer_s = perf_counter() - start
    out = [ConvexPolytope.from_points(d.outer.vertices) for d in grown]
    lo = np.minimum(inner_solid.bounds[0], outer_solid.bounds[0] - radius)
    hi = np.maximum(inner_solid.bounds[1], outer_solid.bounds[1] + radius)
    method = "P⁺ pieces grown by r"
    try:
        check_nested(inn, out, float(np.max(hi - lo)))
        outer_polytopes = tuple(d.outer for d in grown)
    except InvalidGeometry:
        if c_plus is None:
            raise
        start = perf_counter()
        outer_solid, outer_report = clean_mesh(c_plus, source="C⁺ mesh")
        plus_parts, plus_s = coacd_parts(outer_solid, opts)
        outer_coacd_s += plus_s
        out, out_stats = outer_pieces(outer_solid, plus_parts, opts)
        outer_s += perf_counter() - start
        check_nested(inn, out, float(np.max(np.ptp(outer_solid.vertices, axis=0))))
        method = "CoACD pieces of the C⁺ mesh (C⁻ reached outside the grown P⁺ pieces)"
        outer_polytopes = tuple(out)
    inner_volume, outer_volume = union_volume(inn), union_volume(out)
    reference = float(clean_mesh(c_plus, source="C⁺ mesh")[0].volume if c_plus is not None
                      else p_plus_volume)
    notes = {
        "simplification": "C⁻: CoACD convex pieces proved inside the C⁻ mesh; C⁺: CoACD "
                          "pieces proved to cover the P⁺ mesh, each grown by the finger "
                          "radius (circumscribed, exact outward)",
        "options": asdict(opts),
        "coacd": {"version": version("coacd"), "parts_inner": len(inner_parts),
                  "parts_outer": len(outer_parts), "seconds": inner_coacd_s + outer_coacd_s,
                  "inner_seconds": inner_coacd_s, "outer_seconds": outer_coacd_s,
                  "inner_input_tolerance": steer.coacd_input_tolerance},
        "exact_shape": False,
        "inner": {**inn_stats, "mesh_volume": float(inner_solid.volume),
                  "pieces_volume": inner_volume,
                  "volume_lost": float(inner_solid.volume) - inner_volume,
                  "fraction_lost": 1 - inner_volume / float(inner_solid.volume),
                  "seconds": inner_s, "mesh": asdict(inner_report)},
        "outer": {**out_stats, "method": method, "facets": [len(p.b) for p in out],
                  "p_plus_mesh_volume": float(p_plus_volume),
                  "pieces_volume": outer_volume, "seconds": outer_s,
                  "volume_gained": outer_volume - reference,
                  "fraction_gained": outer_volume / reference - 1,
                  "gained_over": "the C⁺ mesh (voxel C⁺)" if c_plus is not None else
                                 "the P⁺ mesh (not grown)",
                  "gap_max_fraction_of_r": max(d.outer_gap for d in grown),
                  "mesh": asdict(outer_report)},
        "finger_radius": {"radius": float(radius), "max_facets": opts.max_facets,
                          "tolerance": tolerance,
                          "meaning": "C⁻ pieces inside the voxel C⁻; C⁺ pieces circumscribe "
                                     "(P⁺ pieces ⊕ B(r))"},
    }
    return ShapeFamily(3, tuple(inn), outer_polytopes,
                       inner_solid, outer_solid, notes)
