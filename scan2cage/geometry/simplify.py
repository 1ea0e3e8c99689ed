"""3D shape families from meshes: CoACD convex pieces, made sound in the right direction.

CoACD splits a mesh into nearly convex parts; their hulls neither contain the
mesh exactly (CoACD works in rounded, normalised coordinates: gaps of ~1e-4
of the size were seen) nor lie inside it (a hull bridges every concavity of
its part). So:

Both bounds start from each part's hull cut down to at most ``max_facets``
planes: the hull's bounding box, then the hull planes that cut off most
(``circumscribed``; it contains the part).

* **P⁺** (outer): those polyhedra, every plane moved out by the margin.
  Containment of the mesh is then *proved*: the working box minus the
  pieces is cut into convex leftovers, and for each leftover C the exact
  hull of mesh ∩ C is found (``containment.solid_hull_points``); when no
  single piece holds it, the piece it costs least volume to grow moves
  planes out to take it (or the gap becomes a piece of its own), until no
  leftover holds mesh outside one piece.
* **P⁻** (inner): while a mesh triangle meets the polyhedron grown by the
  margin, the triangle reaching deepest is cut off, by moving one of the
  polyhedron's planes in or by the triangle's own plane (facets allowing),
  whichever keeps most of the solid (judged on random anchor points, which
  only steer). It ends with no triangle near it and its centroid inside: a
  proof that it lies in the mesh (``containment.polyhedron_in_solid``).
  A piece needs that clearance only from the mesh's own surface, not at
  CoACD's cuts, which lie inside the solid; yet a part stops at its cut,
  and the cut sits off the true joint (by ~1e-3 of the size at a bar's joint
  to a head): the pieces of two neighbouring parts could leave a slit there,
  and a point finger passed through the object. So facets then move back out
  where nothing stops them (``reach_across_cuts``): planes the surface never
  stops go, and across each slit between neighbours a piece reaches into
  the other until they meet, each move proved like the pieces themselves.
  The widest slit still left between neighbouring pieces inside the mesh is
  reported (``containment.largest_gap``; 0 when they all meet).

For an exactly known shape (one mesh), P⁻ and P⁺ are the inner and outer
simplifications of the same mesh: the family brackets the shape between
convex pieces inside and outside it, and ``ShapeFamily.exact`` is False.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from importlib.metadata import version
from pathlib import Path

import manifold3d
import numpy as np
import trimesh

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.containment import (
    clip_triangles,
    largest_gap,
    polyhedron_in_solid,
    slits,
    solid_hull_points,
    triangles_meeting,
    winding_numbers,
)
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.mesh import clean_mesh, read_mesh
from scan2cage.geometry.polytope import ConvexPolytope, nearest_points
from scan2cage.geometry.simplify_options import SimplifyOptions
from scan2cage.tolerances import REL_TOL

__all__ = [
    "SimplifyOptions",
    "check_nested",
    "circumscribed",
    "coacd_parts",
    "family_from_meshes",
    "inner_pieces",
    "load_mesh_family",
    "outer_pieces",
    "reach_across_cuts",
    "union_volume",
]



def _import_coacd():
    """coacd, imported only when needed and always after pycolmap.

    Loaded first, coacd makes every later pycolmap image read crash the process (SIGSEGV in
    libstdc++'s codecvt, pycolmap 4.2 + coacd 1.0.14); pycolmap loaded first is fine. A
    batch worker may run a 3D (CoACD) log and then a colour (pycolmap) log.
    """
    import pycolmap  # noqa: F401, I001  (first: load order, see above)
    import coacd

    return coacd


def coacd_parts(mesh: trimesh.Trimesh, opts: SimplifyOptions) -> tuple[list[np.ndarray], float]:
    """CoACD's parts of a clean solid (their vertices) and the seconds it took.

    The mesh is already manifold, so CoACD's remeshing pre-process is off. A large mesh is
    simplified first (``SimplifyOptions.coacd_input_tolerance``); the parts only steer.
    CoACD can hang or crash in its triangulation on some inputs (seen: the mug samples'
    C⁻, an endless CDT ``intersectedTriangle`` on the exact mesh, a segfault on the same
    scene's colour log with the mesh rounded to float32), so it runs in a child process
    for at most ``COACD_TIMEOUT_S``: first on the mesh rounded to float32, then on the
    exact mesh; when both fail the caller gets InvalidGeometry (``run`` then cages a slice).

    >>> sphere = trimesh.creation.icosphere(4)  # 5120 triangles
    >>> opts = SimplifyOptions(coacd_input_faces=1000, coacd_input_tolerance=0.01)
    >>> len(_coacd_input(sphere, opts)[1]) < 5120
    True
    >>> len(coacd_parts(sphere, SimplifyOptions(max_convex_hull=1))[0])
    1
    """
    start = time.perf_counter()
    kwargs = {"threshold": opts.threshold, "max_convex_hull": opts.max_convex_hull,
              "seed": opts.seed, "preprocess_mode": "off", "resolution": opts.resolution,
              "mcts_iterations": opts.mcts_iterations}
    failures = []
    for rounded in (True, False):
        vertices = np.asarray(mesh.vertices, dtype=np.float32 if rounded else float)
        v, f = _coacd_input(trimesh.Trimesh(vertices.astype(float), mesh.faces, process=False),
                            opts)
        parts, why = _coacd_in_child(v, f, kwargs)
        if parts is not None:
            return parts, time.perf_counter() - start
        failures.append(f"{'rounded' if rounded else 'exact'} mesh: {why}")
    raise InvalidGeometry(f"CoACD failed on a mesh of {len(mesh.faces)} triangles ("
                          + "; ".join(failures) + ")")


#: Longest a CoACD run may take before it is stopped (seconds): 3× the slowest call seen on
#: the sample (95 s, two busy cores); a hang then costs at most two of these (both attempts).
COACD_TIMEOUT_S = 300.0


def _coacd_child(conn, vertices: np.ndarray, faces: np.ndarray, kwargs: dict) -> None:
    coacd = _import_coacd()
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(vertices, faces), **kwargs)
    conn.send([np.asarray(v, dtype=float) for v, _ in parts])
    conn.close()


def _coacd_in_child(vertices: np.ndarray, faces: np.ndarray,
                    kwargs: dict) -> tuple[list[np.ndarray] | None, str]:
    """CoACD's parts from a spawned process, or (None, why) if it crashed or timed out."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_coacd_child, args=(send, vertices, faces, kwargs))
    child.start()
    send.close()
    try:
        if receive.poll(COACD_TIMEOUT_S):
            try:
                return receive.recv(), ""
            except EOFError:
                pass
        else:
            return None, f"no result after {COACD_TIMEOUT_S:g} s"
        child.join(5)
        return None, f"the CoACD process died (exit code {child.exitcode})"
    finally:
        if child.is_alive():
            child.kill()
        child.join()
        receive.close()


def _coacd_input(mesh: trimesh.Trimesh, opts: SimplifyOptions) -> tuple[np.ndarray, np.ndarray]:
    """The mesh CoACD sees: ``mesh``, or for a large one a manifold3d simplification."""
    vertices, faces = np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces)
    if opts.coacd_input_tolerance <= 0 or len(faces) <= opts.coacd_input_faces:
        return vertices, faces
    solid = manifold3d.Manifold(manifold3d.Mesh64(
        vert_properties=np.ascontiguousarray(vertices),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint64)))
    simple = solid.simplify(opts.coacd_input_tolerance * float(np.max(mesh.extents))).to_mesh()
    if len(simple.tri_verts) < 4:
        return vertices, faces
    return (np.asarray(simple.vert_properties[:, :3], dtype=float),
            np.asarray(simple.tri_verts, dtype=np.int64))


def _working_box(mesh: trimesh.Trimesh) -> tuple[ConvexPolytope, float]:
    lo, hi = mesh.bounds
    scale = float(np.max(hi - lo))
    return ConvexPolytope.box(lo - 0.05 * scale, hi + 0.05 * scale), scale


def _grown(base: ConvexPolytope, by: np.ndarray, box: ConvexPolytope, tol: float) -> ConvexPolytope:
    grown = box.clip(base.A, base.b + by, tol)
    assert grown is not None  # it contains base, which is full-dimensional
    return grown


def circumscribed(hull: ConvexPolytope, max_facets: int, detail: float, box: ConvexPolytope,
                  tol: float) -> ConvexPolytope:
    """A polyhedron ⊇ ``hull`` with at most ``max_facets`` planes, all of them the hull's or
    a bounding box's: from the box, repeatedly cut off the vertex farthest outside the hull
    by the hull plane it violates most, while that is more than ``detail``. The box is the
    axis-aligned one (pieces then share planes, which keeps cells few) unless starting from
    the minimum-volume oriented box ends 5% smaller.

    >>> ball = ConvexPolytope.from_points(trimesh.creation.icosphere(2).vertices)
    >>> room = ConvexPolytope.box(np.full(3, -2.0), np.full(3, 2.0))
    >>> len(ball.b), len(circumscribed(ball, 12, 0.0, room, 1e-9).b)
    (320, 12)
    """
    frame, _ = trimesh.bounds.oriented_bounds(hull.vertices)
    best, best_volume = None, np.inf
    for axes in (np.eye(3), frame[:3, :3] / np.linalg.norm(frame[:3, :3], axis=1, keepdims=True)):
        normals = np.vstack([axes, -axes])
        poly = box.clip(normals, (hull.vertices @ normals.T).max(axis=0), tol)
        while poly is not None and len(poly.b) < max_facets:
            excess = poly.vertices @ hull.A.T - hull.b
            v, f = np.unravel_index(np.argmax(excess), excess.shape)
            if excess[v, f] <= max(detail, tol):
                break
            poly, _ = poly.split(hull.A[f], hull.b[f], tol)
        assert poly is not None  # every cut keeps the hull
        if (volume := poly.volume(tol)) < 0.95 * best_volume:
            best, best_volume = poly, volume
    return best


def outer_pieces(
    mesh: trimesh.Trimesh, parts: list[np.ndarray], opts: SimplifyOptions
) -> tuple[list[ConvexPolytope], dict]:
    """Convex pieces whose union provably contains the solid ``mesh`` (module docstring).

    Every plane is moved out by the margin; to close a gap, the planes of the piece it
    costs least volume to grow move out by at most ``max_grow`` more; a wider gap is
    bisected (slivers along several pieces come apart) and what still needs more is
    taken by growing up to 50 × ``max_grow``; a gap farther from every piece gets a
    piece of its own.

    >>> cube = trimesh.creation.box()  # [-0.5, 0.5]³
    >>> pieces, stats = outer_pieces(cube, [0.97 * cube.vertices], SimplifyOptions())
    >>> len(pieces), stats["gap_pieces_added"], round(union_volume(pieces), 4)
    (1, 0, 1.0)
    >>> pieces, stats = outer_pieces(cube, [], SimplifyOptions())  # no part: one gap
    >>> len(pieces), stats["gap_pieces_added"], round(union_volume(pieces), 4)
    (1, 1, 1.0)
    """
    box, scale = _working_box(mesh)
    tol, grow, detail = REL_TOL * scale, opts.margin * scale, opts.detail * scale
    max_grow = opts.max_grow * scale
    tris = np.asarray(mesh.triangles)
    bases: list[ConvexPolytope] = []
    for verts in parts:
        try:
            bases.append(circumscribed(ConvexPolytope.from_points(verts), opts.max_facets,
                                       detail, box, tol))
        except InvalidGeometry:
            continue  # a flat part: whatever it should cover is found as a gap below
    moved = [np.full(len(base.b), grow) for base in bases]
    areas = [_facet_areas(b, tol) for b in bases]
    added = 0
    rounds = 0
    while rounds < 20:
        rounds += 1
        pieces = [_grown(b, m, box, tol) for b, m in zip(bases, moved, strict=True)]
        gaps = [g for c in _leftovers(box, pieces, tol)
                for g in _gaps(tris, c, bases, moved, tol, max_grow)]
        if not gaps:
            break
        for pts in gaps:
            fit = (_cheapest_growth(pts, bases, moved, areas, grow, max_grow)
                   or _cheapest_growth(pts, bases, moved, areas, grow, 50 * max_grow))
            if fit is not None:
                moved[fit[0]] = fit[1]
                continue
            cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            spread = (pts[:, None, :] + grow * cube[None]).reshape(-1, 3)
            bases.append(circumscribed(ConvexPolytope.from_points(spread), opts.max_facets,
                                       detail, box, tol))
            moved.append(np.full(len(bases[-1].b), grow))
            areas.append(_facet_areas(bases[-1], tol))
            added += 1
    else:  # never seen; the hull of the whole mesh always contains it
        bases = [circumscribed(ConvexPolytope.from_points(mesh.vertices), opts.max_facets,
                               detail, box, tol)]
        moved = [np.full(len(bases[0].b), grow)]
    # coverage above was decided to tol: one more tol makes it exact
    pieces = [_grown(b, m + tol, box, tol) for b, m in zip(bases, moved, strict=True)]
    stats = {"pieces": len(pieces), "facets": [len(p.b) for p in pieces],
             "gap_pieces_added": added, "coverage_rounds": rounds,
             "largest_growth": float(max(m.max() for m in moved) / scale)}
    return pieces, stats


def _gaps(tris: np.ndarray, leftover: ConvexPolytope, bases: list[ConvexPolytope],
          moved: list[np.ndarray], tol: float, max_grow: float, depth: int = 6) -> list[np.ndarray]:
    """Point sets whose hulls cover mesh ∩ ``leftover`` not yet inside one piece.

    A set no piece can take by growing at most ``max_grow`` but whose every point is near
    some piece (slivers along several pieces, say) is bisected, up to ``depth`` times; a
    set with a point far from every piece is returned whole, to become a piece of its own.
    """
    pts = solid_hull_points(tris, leftover)
    if len(pts) == 0:
        return []
    # excess[i, p]: how far point p lies outside piece i
    excess = np.array([(pts @ base.A.T - base.b - m).max(axis=1)
                       for base, m in zip(bases, moved, strict=True)]).reshape(-1, len(pts))
    if len(bases) and excess.max(axis=1).min() <= tol:
        return []
    if (depth == 0 or not len(bases) or excess.max(axis=1).min() <= max_grow
            or excess.min(axis=0).max() > 50 * max_grow):
        return [pts]
    axis = int(np.argmax(np.ptp(pts, axis=0)))
    middle = 0.5 * (pts[:, axis].min() + pts[:, axis].max())
    halves = leftover.split(np.eye(3)[axis], middle, tol)
    return [g for h in halves if h is not None
            for g in _gaps(tris, h, bases, moved, tol, max_grow, depth - 1)]


def _cheapest_growth(pts: np.ndarray, bases: list[ConvexPolytope], moved: list[np.ndarray],
                     areas: list[np.ndarray], grow: float, max_grow: float
                     ) -> tuple[int, np.ndarray] | None:
    """Among the pieces whose planes can take ``pts`` by moving out at most ``max_grow``,
    the one that adds least volume (≈ facet area × distance moved), with its new shifts."""
    best = None
    for i, (base, m, a) in enumerate(zip(bases, moved, areas, strict=True)):
        want = np.maximum(m, (pts @ base.A.T - base.b).max(axis=0) + grow)
        cost = float(a @ (want - m))
        if (want - m).max() <= max_grow and (best is None or cost < best[0]):
            best = (cost, i, want)
    return None if best is None else (best[1], best[2])


def _facet_areas(poly: ConvexPolytope, tol: float) -> np.ndarray:
    areas = []
    for f in range(len(poly.b)):
        ring = poly.face_polygon(f, tol)
        areas.append(np.linalg.norm(np.cross(ring - ring[0], np.roll(ring, -1, axis=0) - ring[0])
                                    .sum(axis=0)) / 2)
    return np.array(areas)


def _leftovers(region: ConvexPolytope, pieces: list[ConvexPolytope],
               tol: float) -> list[ConvexPolytope]:
    """``region`` minus the union of ``pieces``, as convex pieces."""
    rest = [region]
    for piece in pieces:
        rest = [q for r in rest for q in r.subtract(piece, tol)]
    return rest


def inner_pieces(
    mesh: trimesh.Trimesh, parts: list[np.ndarray], opts: SimplifyOptions
) -> tuple[list[ConvexPolytope], dict]:
    """Convex pieces each provably inside the solid ``mesh`` (module docstring), keeping the
    margin as clearance from the surface.

    >>> cube = trimesh.creation.box()  # [-0.5, 0.5]³; one part twice its size
    >>> pieces, _ = inner_pieces(cube, [2 * cube.vertices], SimplifyOptions())
    >>> round(union_volume(pieces), 4)
    1.0
    """
    box, scale = _working_box(mesh)
    tol, clearance, detail = REL_TOL * scale, opts.margin * scale, opts.detail * scale
    tris = np.asarray(mesh.triangles)
    rng = np.random.default_rng(opts.seed)
    pieces, cuts, dropped = [], 0, 0
    for verts in parts:
        try:
            piece: ConvexPolytope | None = circumscribed(
                ConvexPolytope.from_points(verts), opts.max_facets, detail, box, tol)
        except InvalidGeometry:
            continue
        anchors = _anchors(tris, piece, rng)
        # the piece only shrinks: triangles beyond the bounding box of it grown (twice the
        # clearance) do not meet it (only the cuts use this subset: if one did, the proof
        # below, which sees every triangle, would drop the piece, never pass it)
        grown = _grown(piece, np.full(len(piece.b), 2 * clearance), box, tol).vertices
        lo, hi = grown.min(axis=0) - tol, grown.max(axis=0) + tol
        near = np.flatnonzero(((tris.max(axis=1) >= lo) & (tris.min(axis=1) <= hi)).all(axis=1))
        while piece is not None:
            bad = near[triangles_meeting(tris[near], piece, clearance)]
            if len(bad) == 0:
                break
            piece = _exclude(piece, tris[bad], mesh.face_normals[bad], anchors, clearance,
                             opts.max_facets, tol)
            cuts += 1
        if piece is None or not polyhedron_in_solid(tris, piece, clearance):
            dropped += 1
            continue
        pieces.append(piece)
    if not pieces:
        raise InvalidGeometry("no convex piece fits inside the inner mesh; try a smaller CoACD "
                              "threshold or more pieces")
    pieces, moves = reach_across_cuts(pieces, tris, box, clearance, tol)
    gap, between = largest_gap(tris, pieces, tol)
    return pieces, {"pieces": len(pieces), "facets": [len(p.b) for p in pieces],
                    "cuts": cuts, "facets_pushed_out": moves, "parts_dropped": dropped,
                    "largest_gap": gap, "largest_gap_between": between}


def _room(piece: ConvexPolytope, f: int, tris: np.ndarray, lowest: np.ndarray, box: ConvexPolytope,
          clearance: float, tol: float) -> tuple[float, ConvexPolytope, bool]:
    """How far facet f of ``piece`` (clear of the triangles by ``clearance``) may move out:
    its farthest offset, the piece without it, and whether the surface never stops it.

    With the other planes fixed, the plane may go to 2 × ``clearance`` short of the nearest
    point, along its normal, of the triangles clipped to the other planes moved out by
    ``clearance``: then no triangle meets the grown piece grown by ``clearance``. ``lowest``
    (t, F): each triangle's lowest value along each of the piece's normals (cheap rejection).
    """
    others = np.arange(len(piece.b)) != f
    normals, offsets = piece.A[others], piece.b[others]
    near = np.flatnonzero(~(lowest[:, others] > offsets + clearance).any(axis=1))
    pts, counts = clip_triangles(tris[near], normals, offsets + clearance)
    inside = np.arange(pts.shape[1])[None, :] < counts[:, None]
    reach = np.where(inside, pts @ piece.A[f], np.inf).min(initial=np.inf) - 2 * clearance
    room = box.clip(normals, offsets, tol)
    assert room is not None  # it contains the piece
    free = float((room.vertices @ piece.A[f]).max())
    return min(reach, free), room, reach >= free


def _lowest(tris: np.ndarray, piece: ConvexPolytope) -> np.ndarray:
    return np.einsum("tvk,fk->tvf", tris, piece.A).min(axis=1)


def _loosen(pieces: list[ConvexPolytope], i: int, tris: np.ndarray, box: ConvexPolytope,
            clearance: float, tol: float) -> tuple[ConvexPolytope, int]:
    """Piece i with each plane the surface never stops (``_room``: a hull plane inside the
    solid that only costs volume) moved out until its section lies in another piece, or
    dropped when none holds it; and how many planes moved. A move whose gain lies mostly
    in other pieces is not made: overlaps cost cells and gain no volume."""
    piece, moves, f = pieces[i], 0, 0
    others = pieces[:i] + pieces[i + 1:]
    lowest = _lowest(tris, piece)
    while f < len(piece.b) and len(piece.b) > 4:
        target, room, free = _room(piece, f, tris, lowest, box, clearance, tol)
        normal, offset = piece.A[f], float(piece.b[f])
        covered = [] if not free else [
            c for other in others
            if (c := _first_covered(room, normal, offset, target, other, tol)) is not None]
        grown = room if not covered else box.clip(piece.A, np.where(
            np.arange(len(piece.b)) == f, min(covered), piece.b), tol)
        assert grown is not None  # it contains the piece
        gain = grown.split(normal, offset, tol)[1] if free else None
        if gain is None or (sum(r.volume(tol) for r in _leftovers(gain, others, tol))
                            < 0.5 * gain.volume(tol)):
            f += 1
            continue
        moves += 1
        if len(grown.b) == len(piece.b):
            f += 1
        else:  # the plane went
            lowest = _lowest(tris, grown)
        piece = grown
    return piece, moves


def _first_covered(room: ConvexPolytope, normal: np.ndarray, lo: float, hi: float,
                   other: ConvexPolytope, tol: float) -> float | None:
    """The least offset o in [lo, hi] at which the section of ``room`` by the plane
    ``normal·x = o`` lies in ``other``, or None. The sections outside ``other``'s plane g
    are those at the heights of room ∩ {g violated}, an interval: o is the first height
    no interval holds."""
    spans = []
    for n, c in zip(other.A, other.b, strict=True):
        _, beyond = room.split(n, float(c), tol)
        if beyond is not None:
            heights = beyond.vertices @ normal
            spans.append((float(heights.min()), float(heights.max())))
    o = lo
    for start, stop in sorted(spans):
        if start > o:
            break
        o = max(o, stop)
    return o if o <= hi else None


def reach_across_cuts(pieces: list[ConvexPolytope], tris: np.ndarray, box: ConvexPolytope,
                      clearance: float, tol: float) -> tuple[list[ConvexPolytope], int]:
    """``pieces`` (each inside the solid of ``tris`` and clear of its triangles by
    ``clearance``) grown where they need no clearance, and how many facets moved.

    A facet moves out only within its room (``_room``): never into the surface's
    clearance. First each plane the surface never stops goes (``_loosen``). Then, for
    each slit between neighbours (``containment.slits``), the facets of one piece that
    face the other's nearest point move out until their section lies in the other piece
    — the two then meet along a whole section of the thinner one, not at a point — or
    as far as the surface allows; then those of the other, if a slit is left. The moves
    are kept only when the two then meet: a narrower slit lets a point finger through all
    the same, and a grown piece costs cells. Three rounds at most.

    Why a grown piece stays inside the solid: it grows by a region that no triangle meets
    and that touches the piece, which is inside; so all of it is inside. Each grown piece
    is proved again (``containment.polyhedron_in_solid``); one failing stays as it was.

    >>> tris = np.asarray(trimesh.creation.box((3.0, 1, 1)).triangles)  # x ∈ [−1.5, 1.5]
    >>> room = ConvexPolytope.box(np.full(3, -2.0), np.full(3, 2.0))
    >>> left = ConvexPolytope.box([-1.4, -0.4, -0.4], [-0.1, 0.4, 0.4])
    >>> right = ConvexPolytope.box([0.1, -0.45, -0.45], [1.4, 0.45, 0.45])  # the thicker one
    >>> (left, right), moves = reach_across_cuts([left, right], tris, room, 1e-6, 1e-9)
    >>> round(float(left.vertices[:, 0].max()), 12), right.vertices[:, 0].min().item(), moves
    (0.1, 0.1, 1)
    """
    pieces, moves = list(pieces), 0
    for i in range(len(pieces)):
        piece, count = _loosen(pieces, i, tris, box, clearance, tol)
        if count and polyhedron_in_solid(tris, piece, clearance):
            pieces[i], moves = piece, moves + count
    for _ in range(3):
        closed = False
        for _, i, j, _, _ in slits(tris, pieces, tol):
            trial, count = {i: pieces[i], j: pieces[j]}, 0
            for a, b in ((i, j), (j, i)):
                dist, _, towards = nearest_points(trial[a].vertices, trial[b].vertices, tol)
                if dist == 0.0:
                    break
                trial[a], n = _reach_towards(trial[a], trial[b], towards, tris, box,
                                             clearance, tol)
                count += n
            # a narrower slit lets a point finger through all the same: closed, or left
            if (nearest_points(trial[i].vertices, trial[j].vertices, tol)[0] == 0.0
                    and all(polyhedron_in_solid(tris, trial[k], clearance)
                            for k in (i, j) if trial[k] is not pieces[k])):
                pieces[i], pieces[j], moves, closed = trial[i], trial[j], moves + count, True
        if not closed:
            break
    return pieces, moves


def _reach_towards(piece: ConvexPolytope, other: ConvexPolytope, towards: np.ndarray,
                   tris: np.ndarray, box: ConvexPolytope, clearance: float,
                   tol: float) -> tuple[ConvexPolytope, int]:
    """``piece`` with each facet whose plane has the point ``towards`` beyond it moved out
    until its section lies in ``other``, or as far as the surface allows."""
    facing = [n for n, c in zip(piece.A, piece.b, strict=True) if n @ towards > c + tol]
    moves = 0
    for normal in facing:
        f = np.flatnonzero((piece.A == normal).all(axis=1))
        if len(f) == 0:
            continue  # dropped by an earlier move
        f = int(f[0])
        target, room, _ = _room(piece, f, tris, _lowest(tris, piece), box, clearance, tol)
        covered = _first_covered(room, normal, float(piece.b[f]), target, other, tol)
        target = target if covered is None else covered
        if target <= piece.b[f] + tol:
            continue
        grown = box.clip(piece.A, np.where(np.arange(len(piece.b)) == f, target, piece.b),
                         tol)
        assert grown is not None  # it contains the piece
        piece, moves = grown, moves + 1
    return piece, moves


def _anchors(tris: np.ndarray, piece: ConvexPolytope, rng: np.random.Generator,
             count: int = 400) -> np.ndarray:
    """Random points of ``piece`` inside the solid: they steer the cuts (never the proof)."""
    lo, hi = piece.vertices.min(axis=0), piece.vertices.max(axis=0)
    pts = rng.uniform(lo, hi, size=(count, 3))
    pts = pts[np.all(pts @ piece.A.T <= piece.b, axis=1)]
    return pts[winding_numbers(tris, pts) > 0.5]


def _exclude(piece: ConvexPolytope, bad: np.ndarray, bad_normals: np.ndarray, anchors: np.ndarray,
             clearance: float, max_facets: int, tol: float) -> ConvexPolytope | None:
    """``piece`` cut so that the triangle of ``bad`` that reaches deepest into it no longer
    meets it grown by ``clearance``: by moving one of its planes in, or by that triangle's
    own plane while facets are left, whichever keeps most anchors (then most volume)."""
    pts, counts = clip_triangles(bad, piece.A, piece.b + clearance)
    inside = np.arange(pts.shape[1])[None, :] < counts[:, None]
    reach = np.where(inside[:, :, None], np.einsum("tvk,fk->tvf", pts, piece.A), np.inf)
    needed = reach.min(axis=1) - 2 * clearance  # (triangles, planes): offsets that exclude it
    t = int(np.argmax((piece.b[None] - needed).min(axis=1)))
    options = list(zip(piece.A, needed[t], strict=True))
    if len(piece.b) < max_facets:
        options.append((bad_normals[t], float(bad_normals[t] @ bad[t, 0]) - 2 * clearance))
    best, best_score = None, (-1, -1.0)
    for normal, offset in options:
        below, _ = piece.split(normal, float(offset), tol)
        if below is None:
            continue
        kept = int(np.all(anchors @ below.A.T <= below.b, axis=1).sum())
        score = (kept, below.volume(tol))
        if score > best_score:
            best, best_score = below, score
    return best


def union_volume(pieces: list[ConvexPolytope]) -> float:
    """Volume of the union of convex pieces (manifold3d booleans; for reports and tests).

    >>> round(union_volume([ConvexPolytope.box(np.zeros(3), np.ones(3)),
    ...                     ConvexPolytope.box(np.full(3, 0.5), np.full(3, 1.5))]), 6)
    1.875
    """
    hulls = [manifold3d.Manifold.hull_points(np.ascontiguousarray(p.vertices)) for p in pieces]
    return float(manifold3d.Manifold.batch_boolean(hulls, manifold3d.OpType.Add).volume())


def check_nested(inner: list[ConvexPolytope], outer: list[ConvexPolytope], scale: float) -> None:
    """Raise InvalidGeometry unless every inner piece lies in the union of the outer ones
    (exact: the piece minus every outer piece, to ``REL_TOL`` × ``scale``, is empty)."""
    tol = REL_TOL * scale
    for i, piece in enumerate(inner):
        rest = _leftovers(piece, outer, tol)
        if rest:
            lost = sum(r.volume(tol) for r in rest)
            where = np.round(rest[0].centroid(), 6).tolist()
            raise InvalidGeometry(f"P⁻ is not inside P⁺: {lost:.3g} of inner piece {i} lies "
                                  f"outside every outer piece (near {where}); the inner mesh "
                                  "must lie inside the outer mesh")


def family_from_meshes(
    inner: trimesh.Trimesh, outer: trimesh.Trimesh | None = None,
    opts: SimplifyOptions | None = None, *, sources: tuple[str, str] = ("inner mesh", "outer mesh"),
) -> ShapeFamily:
    """A 3D ShapeFamily from an inner and an outer mesh; with one mesh, the shape is known
    exactly and the pieces bracket it from inside and outside (module docstring).

    >>> fam = family_from_meshes(trimesh.creation.box())
    >>> len(fam.inner), len(fam.outer), fam.notes["outer"]["fraction_gained"] < 1e-4
    (1, 1, True)
    """
    opts = opts or SimplifyOptions()
    inner_solid, inner_report = clean_mesh(inner, source=sources[0])
    outer_solid, outer_report = (inner_solid, inner_report) if outer is None else clean_mesh(
        outer, source=sources[1])
    inner_parts, inner_coacd_s = coacd_parts(inner_solid, opts)
    outer_parts, outer_coacd_s = (inner_parts, 0.0) if outer is None else coacd_parts(
        outer_solid, opts)
    start = time.perf_counter()
    out, out_stats = outer_pieces(outer_solid, outer_parts, opts)
    outer_s = time.perf_counter() - start
    start = time.perf_counter()
    inn, inn_stats = inner_pieces(inner_solid, inner_parts, opts)
    inner_s = time.perf_counter() - start
    check_nested(inn, out, float(np.max(np.ptp(outer_solid.vertices, axis=0))))
    inner_volume, outer_volume = union_volume(inn), union_volume(out)
    notes = {
        "simplification": "CoACD convex pieces; P⁻ pieces proved inside the inner mesh, "
                          "P⁺ pieces proved to cover the outer mesh",
        "options": asdict(opts),
        "coacd": {"version": version("coacd"), "parts_inner": len(inner_parts),
                  "parts_outer": len(outer_parts), "seconds": inner_coacd_s + outer_coacd_s},
        "exact_shape": outer is None,
        "inner": {**inn_stats, "mesh_volume": float(inner_solid.volume),
                  "pieces_volume": inner_volume,
                  "volume_lost": float(inner_solid.volume) - inner_volume,
                  "fraction_lost": 1 - inner_volume / float(inner_solid.volume),
                  "seconds": inner_s, "mesh": asdict(inner_report)},
        "outer": {**out_stats, "mesh_volume": float(outer_solid.volume),
                  "pieces_volume": outer_volume,
                  "volume_gained": outer_volume - float(outer_solid.volume),
                  "fraction_gained": outer_volume / float(outer_solid.volume) - 1,
                  "seconds": outer_s, "mesh": asdict(outer_report)},
    }
    return ShapeFamily(3, tuple(inn), tuple(out), inner_solid, outer_solid, notes)


def load_mesh_family(
    inner_path: str | Path, outer_path: str | Path | None = None, **options
) -> ShapeFamily:
    """``family_from_meshes`` for mesh files (PLY, OBJ, STL, OFF); ``options`` are
    ``SimplifyOptions`` fields (threshold, max_convex_hull, seed, max_facets, ...)."""
    try:
        opts = SimplifyOptions(**options)
    except TypeError as exc:
        raise InvalidInput(f"unknown simplification option: {exc}") from exc
    inner = read_mesh(inner_path)
    outer = None if outer_path is None else read_mesh(outer_path)
    return family_from_meshes(inner, outer, opts, sources=(str(inner_path), str(outer_path)))
