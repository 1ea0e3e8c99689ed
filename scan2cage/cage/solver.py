"""Caging sets of a shape family from its cell complex (the paper's §IV, steps 2–5).

1. cheap bounds: squared distances between cells and between facets and cells;
2. vertices: φ-tuples of cells (multisets for interchangeable fingers), minus
   those whose cheap bound reaches the ceiling D;
3. d*_{P⁻} of every vertex by lazy bottleneck Dijkstra (``propagate``), every
   edge value a certified lower bound;
4. caging vertices: no finger in P⁺ and a least-dispersion formation whose
   dispersion (a feasible point's, an upper bound) is below d* − tolerance;
5. caging sets: caging vertices joined through an edge whose feasible
   formation stays below both d* − tolerance (the paper's step 5 rule, with
   upper bounds so no two distinct caging sets are ever merged).
"""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np
from numba import njit
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from scan2cage.cage.cagemap import CageMap, CagingSet
from scan2cage.cage.complex import CellComplex
from scan2cage.cage.dispersion import Dispersion
from scan2cage.cage.kernels import pairwise_batch, table_arrays
from scan2cage.cage.options import SolverOptions
from scan2cage.cage.osqp_qp import OsqpBackend
from scan2cage.cage.propagate import (
    CEILING,
    PRUNED_TARGET,
    QUEUED,
    SETTLED,
    SKIPPED,
    SOLVED,
    Roadmap,
    max_moves,
    moves,
    new_search,
    vertex_bound,
)
from scan2cage.cage.roadmap import binomial_table, enumerate_vertices, vertex_count
from scan2cage.cage.table import PolytopeTable, pack_complex
from scan2cage.errors import InvalidInput

__all__ = ["SolverOptions", "solve"]


class _Elements:
    """Solves elements (tuples of polytope ids) with the chosen backend, counting QPs."""

    def __init__(self, table: PolytopeTable, dispersion: Dispersion, fast: bool, scale: float,
                 qp_rel_gap: float, Dcc: np.ndarray, Dfc: np.ndarray) -> None:
        self.tab = table_arrays(table)
        self.n_cells = table.n_cells
        self.W = dispersion.weights
        self.fast = fast
        self.atol = 1e-13 * scale * scale
        self.rtol = qp_rel_gap
        self.Dcc, self.Dfc = Dcc, Dfc
        self.osqp = None if fast else OsqpBackend(table, dispersion.weights)
        self.count = 0

    def solve(self, elems: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, phi = elems.shape
        self.count += n
        if self.fast:
            lb, ub = np.empty(n), np.empty(n)
            X = np.empty((n, phi, self.tab.center.shape[1]))
            pairwise_batch(elems, self.tab, self.atol, self.rtol, lb, ub, X)
            return lb, ub, X
        fallback = _cheap_bounds(elems, self.n_cells, self.W, self.Dcc, self.Dfc)
        return self.osqp.solve(elems, fallback)

    def lower_bounds(self, elems: np.ndarray) -> np.ndarray:
        return self.solve(elems)[0]


@njit(cache=True)
def _cheap_bounds(elems, n_cells, W, Dcc, Dfc):
    out = np.zeros(elems.shape[0])
    for i in range(elems.shape[0]):
        e = elems[i]
        s = 0.0
        for a in range(e.shape[0]):
            for b in range(a + 1, e.shape[0]):
                p, q = e[a], e[b]
                if p >= n_cells:
                    s += W[a, b] * Dfc[p - n_cells, q]
                elif q >= n_cells:
                    s += W[a, b] * Dfc[q - n_cells, p]
                else:
                    s += W[a, b] * Dcc[p, q]
        out[i] = s
    return out


def _distance_tables(table: PolytopeTable, atol: float, exact_facets: bool = True
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Certified lower bounds of squared distances cell–cell and facet–cell.

    Without ``exact_facets`` a facet's distance to a cell is bounded by its two cells'
    (the facet lies in both), no QP solved: for φ = 2 the m × n facet–cell QPs would
    cost as much as solving every edge of the roadmap.
    """
    n, m = table.n_cells, table.n_polytopes - table.n_cells
    tab = table_arrays(table)
    iu = np.triu_indices(n, 1)
    pairs = np.stack(iu, axis=1).astype(np.int64)
    fc = np.stack(np.meshgrid(np.arange(n, n + m), np.arange(n), indexing="ij"),
                  axis=-1).reshape(-1, 2).astype(np.int64)
    if not exact_facets:
        fc = fc[:0]
    elems = np.concatenate([pairs, fc])
    lb, ub = np.empty(len(elems)), np.empty(len(elems))
    pairwise_batch(elems, tab, atol, 1e-10, lb, ub, np.empty((len(elems), 2, table.dimension)))
    Dcc = np.zeros((n, n))
    Dcc[iu] = lb[: len(pairs)]
    Dcc = Dcc + Dcc.T
    if not exact_facets:
        Dfc = np.maximum(Dcc[table.facet_cells[:, 0]], Dcc[table.facet_cells[:, 1]])
    else:
        Dfc = lb[len(pairs):].reshape(m, n) if m else np.zeros((0, n))
    return Dcc, np.ascontiguousarray(Dfc)


@njit(cache=True)
def _vertex_bounds(verts, W, Dcc):
    out = np.empty(verts.shape[0])
    for i in range(verts.shape[0]):
        out[i] = vertex_bound(verts[i], W, Dcc)
    return out


@njit(cache=True)
def _caging_edges(graph, caging):
    """Edges (u, w, element) between caging vertices, u < w, one finger crossing one facet."""
    verts, n_cells = graph.verts, graph.n_cells
    phi = verts.shape[1]
    buf = np.empty((max_moves(graph), 3), dtype=np.int64)
    us, ws, elems = [], [], []
    for u in range(verts.shape[0]):
        if not caging[u]:
            continue
        t = verts[u]
        for i in range(moves(graph, t, buf)):
            j, f, w = buf[i, 0], buf[i, 1], buf[i, 2]
            if w > u and caging[w]:
                e = t.copy()
                e[j] = n_cells + f
                us.append(u)
                ws.append(w)
                elems.append(e)
    out = np.empty((len(elems), phi), dtype=np.int64)
    for i in range(len(elems)):
        out[i] = elems[i]
    return np.array(us, dtype=np.int64), np.array(ws, dtype=np.int64), out


def solve(
    cx: CellComplex,
    dispersion: Dispersion,
    ceiling: float | None = None,
    options: SolverOptions | None = None,
) -> CageMap:
    """Every caging set of the family whose cell complex is ``cx``.

    Exact below ``ceiling`` (a dispersion the fingers never exceed): vertices
    and edges at or above it are never built, and d* values reaching it are
    reported as "at least the ceiling".
    """
    options = options or SolverOptions()
    if options.method not in ("auto", "fast", "osqp"):
        raise InvalidInput(f"unknown solver method {options.method!r}")
    if ceiling is not None and not ceiling > 0:
        raise InvalidInput(f"the dispersion ceiling must be positive, got {ceiling}")
    if options.method == "fast" and not dispersion.is_pairwise:
        raise InvalidInput(f"the fast path solves only the pairwise dispersion, not "
                           f"{dispersion.name!r}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    phi, n = dispersion.fingers, cx.n_cells
    ceil = np.inf if ceiling is None else float(ceiling)
    scale = cx.scale
    tol = options.rel_tol * scale * scale
    table = pack_complex(cx)  # in input coordinates: the cage map locates points with it
    timings["pack_s"] = time.perf_counter() - t0
    centre = cx.box.mean(axis=0)
    work = table.translated(-centre)  # the kernels' copy, centred (PolytopeTable.translated)
    fast = dispersion.is_pairwise and options.method != "osqp"
    symmetric = dispersion.symmetric
    W = np.ascontiguousarray(dispersion.weights)
    Dcc, Dfc = _distance_tables(work, 1e-13 * scale * scale, exact_facets=phi >= 3)
    timings["bounds_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    verts, ranks = enumerate_vertices(n, phi, symmetric, W, Dcc, ceil)
    total = vertex_count(n, phi, symmetric)
    dense = len(verts) == total
    binom = binomial_table(n, phi)
    graph = Roadmap(verts, ranks, dense, n, binom, symmetric, table.cell_facet_off,
                    table.cell_facets, table.facet_cells, Dcc, Dfc, W, ceil)
    timings["vertices_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    elements = _Elements(work, dispersion, fast, scale, options.qp_rel_gap, Dcc, Dfc)
    search = new_search(graph, lazy=options.lazy)
    if fast:
        search.run_pairwise(elements.tab, elements.atol, elements.rtol)
        elements.count += int(search.counters[SOLVED])
    else:
        search.run(elements.lower_bounds)
    dstar = search.dstar
    timings["propagation_s"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    dstar_eff = np.minimum(dstar, ceil)
    valid = ~cx.inside_outer[verts].any(axis=1)
    reached = np.isfinite(dstar_eff)
    free = dstar_eff <= tol  # d* ≈ 0: the formation escapes without spreading
    bounded = _vertex_bounds(verts, W, Dcc) < dstar_eff - tol
    candidates = np.flatnonzero(valid & reached & bounded)
    _, v_ub, v_X = elements.solve(verts[candidates])
    is_caging = v_ub < dstar_eff[candidates] - tol
    caging_ids = candidates[is_caging]
    ub_of = np.full(len(verts), np.inf)
    ub_of[caging_ids] = v_ub[is_caging]
    rep_of = {int(v): v_X[i] + centre
              for i, v in zip(np.flatnonzero(is_caging), caging_ids, strict=True)}
    mask = np.zeros(len(verts), dtype=np.bool_)
    mask[caging_ids] = True
    us, ws, e_elems = _caging_edges(graph, mask)
    limit = np.minimum(dstar_eff[us], dstar_eff[ws]) - tol
    cheap = _cheap_bounds(e_elems, n, W, Dcc, Dfc)
    try_join = np.flatnonzero(cheap < limit)
    join = np.zeros(len(us), dtype=bool)
    rejected = {  # vertices that are not caging, by the first reason that rules them out
        "finger_in_outer": int((~valid).sum()),
        "unreached": int((valid & ~reached).sum()),
        "escapes_at_zero": int((valid & reached & free).sum()),
        "cell_distance_bound": int((valid & reached & ~free & ~bounded).sum()),
        "least_dispersion": int(len(candidates) - len(caging_ids)),
    }
    if len(try_join):
        e_ub = elements.solve(e_elems[try_join])[1]
        join[try_join] = np.maximum(np.maximum(ub_of[us[try_join]], ub_of[ws[try_join]]), e_ub) \
            < limit[try_join]
    sets = _group(caging_ids, us[join], ws[join], len(verts), dstar_eff, ub_of, rep_of, ceil)
    set_of_vertex = np.full(len(verts), -1, dtype=np.int64)
    for s, members in sets:
        set_of_vertex[members] = s.id
    timings["caging_sets_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0

    c = search.counters
    stats = {
        "cells": n,
        "cells_inside_outer": int(cx.inside_outer.sum()),
        "facets": cx.n_facets,
        "pinch_contacts": table.n_contacts,
        "vertices_total": total,
        "vertices": len(verts),
        "vertices_pruned_by_ceiling": total - len(verts),
        "pruned": _pruned(n, phi, symmetric, total, len(verts), c, rejected, ceiling,
                          len(us), len(try_join)),
        "edges_total": _edge_count(n, phi, len(table.facet_cells), symmetric),
        "edges_queued": int(c[QUEUED]),
        "edges_skipped_by_bound": int(c[SKIPPED]),
        "edges_solved": int(c[SOLVED]),
        "vertices_settled": int(c[SETTLED]),
        "caging_vertex_candidates": len(candidates),
        "caging_vertices": len(caging_ids),
        "qp_solved": elements.count + len(Dcc) * (len(Dcc) - 1) // 2
        + (Dfc.size if phi >= 3 else 0),
        "qp_unsolved_fell_back": 0 if fast else elements.osqp.unsolved,
        "method": "fast" if fast else "osqp",
        "symmetric_vertices": symmetric,
        **{k: round(v, 6) for k, v in timings.items()},
    }
    return CageMap(
        dimension=cx.dimension,
        dispersion=dispersion,
        box=cx.box.copy(),
        cell_A=table.A[: table.h_off[n]].copy(),
        cell_b=table.b[: table.h_off[n]].copy(),
        cell_off=table.h_off[: n + 1].copy(),
        inside_outer=cx.inside_outer.copy(),
        symmetric=symmetric,
        vertices=verts,
        ranks=ranks,
        dstar=dstar,
        set_of_vertex=set_of_vertex,
        ceiling=ceil,
        tolerance=tol,
        scale=scale,
        caging_sets=tuple(s for s, _ in sets),
        stats=stats,
        parameters={**asdict(options), "ceiling": ceiling, "tolerance_abs": tol,
                    "scale": scale},
    )


def _pruned(n: int, phi: int, symmetric: bool, total: int, alive: int, counters: np.ndarray,
            rejected: dict[str, int], ceiling: float | None, caging_edges: int,
            caging_edges_solved: int) -> dict[str, object]:
    """Which work was left out and why (counts; ``stats["pruned"]``).

    * ``vertices``: roadmap vertices never built — ``symmetry``: ordered tuples folded into
      multisets (docs/design.md, 'Symmetry'); ``ceiling``: their pairwise cell-distance bound
      Σ w_jk dist(W_j, W_k)² reaches the dispersion ceiling (docs/design.md, 'Bounds prune').
    * ``edges``: one-finger edges never solved — ``pruned_target``: towards a vertex pruned
      by the ceiling; ``lower_bound``: max(d*(u), cheap bound) cannot improve the target
      (lazy evaluation); ``ceiling``: that key reaches the ceiling (a subset of
      ``lower_bound``, as the key counted there).
    * ``not_caging``: built vertices ruled out as caging, each by the first of
      ``finger_in_outer`` (a finger in P⁺: not valid for the family), ``unreached`` (no
      d* below the ceiling), ``escapes_at_zero`` (d* ≈ 0), ``cell_distance_bound`` (the
      cell-distance bound is already ≥ d* − tolerance, no QP solved) and
      ``least_dispersion`` (its solved least dispersion is ≥ d* − tolerance).
    * ``caging_edges``: edges between caging vertices (step 5) and how many of them the
      cell-distance bound settled without a QP.
    """
    ordered = vertex_count(n, phi, symmetric=False)
    return {
        "vertices": {"symmetry": ordered - total if symmetric else 0,
                     "ceiling": total - alive,
                     "ceiling_applied": ceiling is not None},
        "edges": {"pruned_target": int(counters[PRUNED_TARGET]),
                  "lower_bound": int(counters[SKIPPED]),
                  "ceiling": int(counters[CEILING])},
        "not_caging": rejected,
        "caging_edges": {"total": caging_edges,
                         "settled_by_bound": caging_edges - caging_edges_solved},
    }


def _edge_count(n: int, phi: int, m: int, symmetric: bool) -> int:
    """One-finger edges of the full roadmap: (rest of the fingers) × crossings (facets and
    pinch contacts)."""
    return vertex_count(n, phi - 1, symmetric) * m * (1 if symmetric else phi)


def _group(caging_ids, us, ws, n_vertices, dstar_eff, ub_of, rep_of, ceil):
    """Caging sets from the joined edges, ordered by margin (largest first)."""
    if len(caging_ids) == 0:
        return []
    adj = coo_matrix((np.ones(len(us)), (us, ws)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(adj, directed=False)
    groups: dict[int, list[int]] = {}
    for v in caging_ids:
        groups.setdefault(int(labels[v]), []).append(int(v))
    found = []
    for members in groups.values():
        members_arr = np.array(members)
        rep = int(members_arr[np.argmin(ub_of[members_arr])])
        dmax = float(np.min(dstar_eff[members_arr]))
        found.append((dmax - float(ub_of[rep]), dmax, float(ub_of[rep]), rep, members_arr))
    found.sort(key=lambda r: -r[0])
    return [
        (CagingSet(i, dmax, dmin, rep_of[rep], len(members), at_least=bool(dmax >= ceil)),
         members)
        for i, (_margin, dmax, dmin, rep, members) in enumerate(found)
    ]
