"""The 3D cell complex: the box minus P⁻ cut into convex cells along P⁻ and P⁺ facets.

A binary space partition (an autopartition): a region is split by the plane
of a piece facet that cuts it, using only pieces whose interior meets the
region, until the region lies in a P⁻ piece (dropped) or meets no P⁻ piece
and lies in a P⁺ piece or meets none (a cell, labelled inside or outside
P⁺). So each cell is wholly inside or outside P⁺ and no cell enters P⁻. The
plane chosen is the one that cuts the fewest other pieces. Neighbouring cells
with the same label whose union is convex are then merged (the solver's work
grows as cells^φ). Shared facets are the intersections of opposite,
coincident cell facets. Geometric decisions are made to ``REL_TOL`` × the
box's size.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from scan2cage.cage.complex import CellComplex
from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.family import BOX_MARGIN, ShapeFamily
from scan2cage.geometry.polytope import ConvexPolytope
from scan2cage.tolerances import REL_TOL

__all__ = ["REL_TOL", "build_spatial_complex", "shared_facets"]

# contacts thinner than this × the tolerance are rounding: lower-dimensional
_MIN_WIDTH = 1e-3
_IN, _OUT = -1, -2


def build_spatial_complex(family: ShapeFamily, margin: float = BOX_MARGIN, *,
                          merge: bool = True) -> CellComplex:
    """Convex cells of box \\ P⁻ for a 3D family (see module docstring).

    ``margin`` × P⁺'s longest side pads the box (any margin > 0 gives the same d*).

    >>> cube = (ConvexPolytope.from_points(np.array([[x, y, z] for x in (0, 1)
    ...                                              for y in (0, 1) for z in (0, 1.0)])),)
    >>> cx = build_spatial_complex(ShapeFamily(3, cube, cube))
    >>> cx.n_cells, cx.n_facets, bool(cx.inside_outer.any())
    (6, 12, False)
    """
    if family.dimension != 3:
        raise InvalidGeometry(f"the spatial complex needs a 3D family, got {family.dimension}D")
    box = family.padded_box(margin)
    tol = REL_TOL * float(np.max(box[1] - box[0]))
    cells, inside = _partition(ConvexPolytope.box(box[0], box[1]), list(family.inner),
                               list(family.outer), tol)
    if merge:
        cells, inside = _merge(cells, inside, tol)
    facet_cells, facet_vertices = shared_facets(cells, tol)
    return CellComplex(3, tuple(cells), np.array(inside, dtype=bool),
                       facet_cells, facet_vertices, box, family.scale)


def _relation(region: ConvexPolytope, piece: ConvexPolytope, tol: float) -> int | np.ndarray:
    """_OUT (interiors disjoint), _IN (region inside piece) or the piece planes cutting it."""
    side = region.vertices @ piece.A.T - piece.b
    lo, hi = side.min(axis=0), side.max(axis=0)
    if (lo >= -tol).any():
        return _OUT
    if (hi <= tol).all():
        return _IN
    if ((piece.vertices @ region.A.T - region.b).min(axis=0) >= -tol).any():
        return _OUT
    return np.nonzero(hi > tol)[0]


def _partition(box: ConvexPolytope, inner: list[ConvexPolytope], outer: list[ConvexPolytope],
               tol: float) -> tuple[list[ConvexPolytope], list[bool]]:
    """BSP leaves outside P⁻ and whether each is inside P⁺ (module docstring)."""
    areas = {id(p): np.array([_facet_area(p, f, tol) for f in range(len(p.b))])
             for p in inner + outer}
    cells: list[ConvexPolytope] = []
    inside: list[bool] = []
    # (region, live P⁻ pieces, live P⁺ pieces, region known to be inside P⁺)
    stack = [(box, list(range(len(inner))), list(range(len(outer))), False)]
    while stack:
        region, inner_ids, outer_ids, in_outer = stack.pop()
        inner_live, inner_cuts = _live(region, inner, inner_ids, tol)
        if inner_live is None:
            continue  # inside a P⁻ piece
        outer_live, outer_cuts = ([], []) if in_outer else _live(region, outer, outer_ids, tol)
        if outer_live is None:
            in_outer, outer_live, outer_cuts = True, [], []
        if not inner_cuts and not outer_cuts:
            cells.append(region)
            inside.append(in_outer)
            continue
        # settle P⁺ first: P⁻ planes then only cut regions already inside P⁺
        others = [q for q, _ in inner_cuts] if outer_cuts else []
        normal, offset = _choose_plane(outer_cuts or inner_cuts, others, areas, tol)
        for half in region.split(normal, offset, tol):
            if half is not None:
                stack.append((half, inner_live, outer_live, in_outer))
    return cells, inside


def _facet_area(poly: ConvexPolytope, f: int, tol: float) -> float:
    ring = poly.face_polygon(f, tol)
    return float(np.linalg.norm(np.cross(ring - ring[0], np.roll(ring, -1, axis=0) - ring[0])
                                .sum(axis=0)) / 2)


def _live(region: ConvexPolytope, pieces: list[ConvexPolytope], ids: list[int], tol: float):
    """The pieces whose interior meets ``region`` and their planes that cut it, or
    (None, None) when ``region`` lies inside one of them."""
    live, cuts = [], []
    for i in ids:
        rel = _relation(region, pieces[i], tol)
        if isinstance(rel, int):
            if rel == _IN:
                return None, None
            continue
        live.append(i)
        cuts.append((pieces[i], rel))
    return live, cuts


def _choose_plane(cuts: list[tuple[ConvexPolytope, np.ndarray]], others: list[ConvexPolytope],
                  areas: dict[int, np.ndarray], tol: float) -> tuple[np.ndarray, float]:
    """The cutting plane that splits the fewest other live pieces (``others`` count too),
    the largest facet among those."""
    normals = np.vstack([piece.A[f] for piece, f in cuts])
    offsets = np.concatenate([piece.b[f] for piece, f in cuts])
    area = np.concatenate([areas[id(piece)][f] for piece, f in cuts])
    owner = np.repeat(np.arange(len(cuts)), [len(f) for _, f in cuts])
    split = np.zeros(len(offsets), dtype=np.int64)
    for k, q in enumerate([q for q, _ in cuts] + others):
        d = q.vertices @ normals.T - offsets
        split += ((d.min(axis=0) < -tol) & (d.max(axis=0) > tol) & (owner != k))
    best = np.lexsort((-area, split))[0]
    return normals[best], float(offsets[best])


def _merge(cells: list[ConvexPolytope], inside: list[bool], tol: float
           ) -> tuple[list[ConvexPolytope], list[bool]]:
    """Greedily merge neighbouring cells with the same label whose union is convex."""
    pairs, _ = shared_facets(cells, tol)
    neighbours: dict[int, set[int]] = {i: set() for i in range(len(cells))}
    for a, b in pairs:
        neighbours[int(a)].add(int(b))
        neighbours[int(b)].add(int(a))
    alive = dict(enumerate(cells))
    volume = {i: c.volume(tol) for i, c in alive.items()}
    changed = True
    while changed:
        changed = False
        for a in sorted(alive, key=lambda i: -volume[i]):
            if a not in alive:
                continue
            for b in sorted(neighbours[a], key=lambda i: -volume[i]):
                if inside[b] != inside[a]:
                    continue
                union = _convex_union(alive[a], alive[b], volume[a] + volume[b], tol)
                if union is None:
                    continue
                alive[a], volume[a] = union, volume[a] + volume[b]
                del alive[b]
                for c in neighbours.pop(b):
                    neighbours[c].discard(b)
                    if c != a:
                        neighbours[c].add(a)
                        neighbours[a].add(c)
                neighbours[a].discard(a)
                changed = True
    keep = sorted(alive)
    return [alive[i] for i in keep], [inside[i] for i in keep]


def _convex_union(p: ConvexPolytope, q: ConvexPolytope, volume: float,
                  tol: float) -> ConvexPolytope | None:
    """p ∪ q as one polytope when it is convex, else None.

    Q, the intersection of the planes of p and q that hold for both, contains p ∪ q; the
    union is convex iff Q's part on p's side of their common plane lies in p and the rest
    in q (convex parts: their vertices decide).
    """
    points = np.vstack([p.vertices, q.vertices])
    try:
        if ConvexHull(points).volume > volume * (1 + 1e-6):
            return None  # clearly not convex
    except QhullError:
        return None
    common = np.nonzero((np.abs(p.A[:, None] + q.A[None]).max(axis=2) < 1e-9)
                        & (np.abs(p.b[:, None] + q.b[None]) <= tol))[0]
    if len(common) == 0:
        return None
    normals = np.vstack([p.A, q.A])
    offsets = np.concatenate([p.b, q.b])
    valid = (points @ normals.T - offsets).max(axis=0) <= tol
    pad = 1e3 * tol
    region: ConvexPolytope | None = ConvexPolytope.box(points.min(axis=0) - pad,
                                                       points.max(axis=0) + pad)
    for n, c in zip(normals[valid], offsets[valid], strict=True):
        region, _ = region.split(n, float(c), tol)
        if region is None:
            return None
    if (np.abs(region.vertices[:, None, :] - (points.min(axis=0) - pad)) <= tol).any() or (
            np.abs(region.vertices[:, None, :] - (points.max(axis=0) + pad)) <= tol).any():
        return None  # Q reaches the padding box: unbounded by the valid planes
    f = common[0]
    below, above = region.split(p.A[f], float(p.b[f]), tol)
    for part, cell in ((below, p), (above, q)):
        if part is None or (part.vertices @ cell.A.T - cell.b).max() > 10 * tol:
            return None
    return region


def shared_facets(cells: list[ConvexPolytope],
                  tol: float) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Pairs of cells (a < b) that share a facet of positive area, and that facet's vertices.

    >>> halves = [ConvexPolytope.box([0, 0, 0], [1, 1, 1]),
    ...           ConvexPolytope.box([1, 0, 0], [2, 1, 1]),
    ...           ConvexPolytope.box([0, 0, 1], [1, 1, 2])]
    >>> pairs, polygons = shared_facets(halves, 1e-9)
    >>> pairs.tolist(), [len(p) for p in polygons]
    ([[0, 1], [0, 2]], [4, 4])

    Two convex cells with disjoint interiors touch in positive area only within a plane
    that carries a facet of each, with opposite normals; the shared polygon is the
    intersection of those two facets.
    """
    lo = np.array([c.vertices.min(axis=0) for c in cells])
    hi = np.array([c.vertices.max(axis=0) for c in cells])
    overlap = np.all((lo[:, None] <= hi[None] + tol) & (lo[None] <= hi[:, None] + tol), axis=2)
    ia, ib = np.nonzero(np.triu(overlap, 1))
    pairs, polygons = [], []
    for a, b in zip(ia.tolist(), ib.tolist(), strict=True):
        poly = _shared_polygon(cells[a], cells[b], tol)
        if poly is not None:
            pairs.append((a, b))
            polygons.append(poly)
    return np.array(pairs, dtype=np.int64).reshape(-1, 2), tuple(polygons)


def _shared_polygon(p: ConvexPolytope, q: ConvexPolytope, tol: float) -> np.ndarray | None:
    """p's facet on a plane q has facing the other way, clipped exactly to q (None if no area).

    The polygon handed to the solver must lie in both closed cells, so the clip keeps no
    point outside q's planes (only rounding). The area test must accept every contact that
    either cell could have across a facet: BSP cells are only guaranteed to be thicker than
    ``tol``, so a genuine contact can be a sliver a few ``tol`` wide (the mug's complex has
    one 2.3 ``tol`` wide). So a contact counts unless it is thinner than rounding
    (``_MIN_WIDTH`` × ``tol``); an edge contact listed by rounding only adds a roadmap edge
    through a real path, which can lower d* but never raise it.
    """
    opposite = np.abs(p.A[:, None] + q.A[None]).max(axis=2) < 1e-9
    opposite &= np.abs(p.b[:, None] + q.b[None]) <= tol
    for fa, fb in zip(*np.nonzero(opposite), strict=True):
        others = np.arange(len(q.b)) != fb
        ring = _clip_ring(p.face_polygon(fa, tol), q.A[others], q.b[others])
        ring = _dedup_ring(ring, _MIN_WIDTH * tol)
        if len(ring) < 3:
            continue
        area = np.linalg.norm(np.cross(ring - ring[0], np.roll(ring, -1, axis=0) - ring[0])
                              .sum(axis=0)) / 2
        diameter = np.linalg.norm(ring[:, None] - ring[None], axis=2).max()
        if area > _MIN_WIDTH * tol * diameter:  # width > _MIN_WIDTH·tol (within a factor 2)
            return ring
    return None


def _clip_ring(ring: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """A convex polygon (ordered 3D points) clipped to {normals @ x <= offsets}
    (Sutherland–Hodgman, exact: no point is kept outside a plane)."""
    for n, c in zip(normals, offsets, strict=True):
        if len(ring) == 0:
            return ring
        d = ring @ n - c
        if d.max() <= 0:
            continue
        out = []
        for i in range(len(ring)):
            j = (i + 1) % len(ring)
            if d[i] <= 0:
                out.append(ring[i])
            if (d[i] < 0 < d[j]) or (d[j] < 0 < d[i]):
                t = d[i] / (d[i] - d[j])
                out.append(ring[i] + t * (ring[j] - ring[i]))
        ring = np.array(out).reshape(-1, 3)
    return ring


def _dedup_ring(ring: np.ndarray, tol: float) -> np.ndarray:
    """Drop ring points within ``tol`` of the previous kept point (and of the first)."""
    if len(ring) == 0:
        return ring
    keep = [ring[0]]
    for p in ring[1:]:
        if np.abs(p - keep[-1]).max() > tol:
            keep.append(p)
    if len(keep) > 1 and np.abs(keep[-1] - keep[0]).max() <= tol:
        keep.pop()
    return np.array(keep)
