"""Maximal dispersion d* by lazy bottleneck Dijkstra over the implicit roadmap.

d*(C) = min over edges (C, C′) of max(d*(C′), d(C ∩ C′)), from the collapsed
vertices W_i^φ at 0 (the paper's step 4; docs/design.md, 'Collapsed is
escaped' and 'One finger at a time'). Edges are one finger crossing one facet
(or one pinch contact, ``contacts.py``).
An edge enters the edge heap keyed by max(d*(u), its cheap lower bound) and is
solved only when that key is below every unfinished vertex's key — edges whose
bound cannot improve their target are never solved (docs/design.md, 'Bounds
prune'). The search is resumable: ``advance`` stops when edges must be
solved and hands them out as a batch, ``relax`` takes their certified lower
bounds, so any QP backend can drive it; ``run_pairwise`` drives it with the
compiled pairwise kernel without leaving compiled code.

``graph`` is a :class:`Roadmap`; ``counters`` an int64 array indexed by the
``SETTLED`` … ``CEILING`` constants below.
"""

from __future__ import annotations

import heapq
from typing import NamedTuple

import numpy as np
from numba import njit, prange
from numba.typed import List

from scan2cage.cage.kernels import PolytopeArrays, pairwise_element
from scan2cage.cage.roadmap import index_of

__all__ = [
    "CEILING",
    "N_COUNTERS",
    "PRUNED_TARGET",
    "QUEUED",
    "SETTLED",
    "SKIPPED",
    "SOLVED",
    "Roadmap",
    "Search",
    "advance",
    "max_moves",
    "moves",
    "new_search",
    "relax",
    "run_pairwise",
    "vertex_bound",
]

BATCH = 256
# counters: vertices settled, edges queued, edges skipped by their bound (ceiling included),
# edges solved, edges to pruned vertices, edges skipped because their bound reaches the ceiling
SETTLED, QUEUED, SKIPPED, SOLVED, PRUNED_TARGET, CEILING = range(6)
N_COUNTERS = 6


class Roadmap(NamedTuple):
    """The implicit roadmap the search walks (``roadmap.py`` for the vertex ranks)."""

    verts: np.ndarray  # (N, φ) alive vertices, sorted by rank
    ranks: np.ndarray  # (N,)
    dense: bool  # no vertex pruned: a rank is an index
    n_cells: int
    binom: np.ndarray  # binomial_table(n_cells, φ)
    symmetric: bool  # vertices are multisets
    cf_off: np.ndarray  # (n+1,) offsets into cell_facets
    cell_facets: np.ndarray  # crossings (facets, pinch contacts) incident to each cell
    facet_cells: np.ndarray  # (m, 2) the two cells of each crossing
    Dcc: np.ndarray  # (n, n) certified squared cell–cell distances
    Dfc: np.ndarray  # (m, n) certified squared crossing–cell distances
    W: np.ndarray  # (φ, φ) dispersion weights
    ceiling: float


@njit(cache=True)
def _new_heaps():
    vheap = List()
    vheap.append((0.0, np.int64(0)))
    vheap.pop()
    eheap = List()
    eheap.append((0.0, np.int64(0), np.int64(0), np.int64(0), np.int64(0)))
    eheap.pop()
    return vheap, eheap


@njit(cache=True)
def vertex_bound(t, W, Dcc):
    """Cheap lower bound Σ_{j<k} w_jk dist(W_j, W_k)² of a vertex."""
    s = 0.0
    for a in range(t.shape[0]):
        for b in range(a + 1, t.shape[0]):
            s += W[a, b] * Dcc[t[a], t[b]]
    return s


@njit(cache=True)
def _edge_bound(t, j, f, W, Dcc, Dfc):
    s = 0.0
    phi = t.shape[0]
    for a in range(phi):
        if a == j:
            continue
        s += W[a, j] * Dfc[f, t[a]]
        for b in range(a + 1, phi):
            if b != j:
                s += W[a, b] * Dcc[t[a], t[b]]
    return s


@njit(cache=True)
def neighbour(t, j, b, symmetric):
    """The tuple t with finger j moved to cell b (re-sorted for multisets)."""
    nt = t.copy()
    nt[j] = b
    if symmetric:
        # one entry changed: bubble it into place
        k = j
        while k > 0 and nt[k - 1] > nt[k]:
            nt[k - 1], nt[k] = nt[k], nt[k - 1]
            k -= 1
        while k < nt.shape[0] - 1 and nt[k + 1] < nt[k]:
            nt[k + 1], nt[k] = nt[k], nt[k + 1]
            k += 1
    return nt


@njit(cache=True)
def _seed(graph, dstar, vheap):
    """d* = 0 at every collapsed vertex W_i^φ (all fingers in one cell).

    Fingers in cells that only touch reach a collapsed vertex through the facets around
    the contact or, at a pinch, through the contact itself (``contacts.py``), both
    crossed as edges: no other source is needed.
    """
    ranks, dense, n_cells, binom, symmetric = (graph.ranks, graph.dense, graph.n_cells,
                                              graph.binom, graph.symmetric)
    phi = graph.verts.shape[1]
    t = np.zeros(phi, dtype=np.int64)
    for i in range(n_cells):
        t[:] = i
        v = index_of(t, symmetric, n_cells, binom, ranks, dense)
        if v >= 0:
            dstar[v] = 0.0
            heapq.heappush(vheap, (0.0, np.int64(v)))


@njit(cache=True)
def max_moves(graph):
    """The most edges out of one vertex: φ fingers times the most crossings of one cell."""
    deg = 0
    for a in range(graph.n_cells):
        deg = max(deg, graph.cf_off[a + 1] - graph.cf_off[a])
    return graph.verts.shape[1] * deg


@njit(cache=True)
def moves(graph, t, out):
    """The edges out of vertex t, one finger crossing one facet or pinch contact; returns n.

    Row i < n of ``out`` (``max_moves(graph)`` rows of 3) is (finger j, crossing f, index of
    the vertex reached, −1 when it was pruned). Of interchangeable fingers in one cell only
    the first moves.
    """
    ranks, dense, n_cells, binom, symmetric = (graph.ranks, graph.dense, graph.n_cells,
                                              graph.binom, graph.symmetric)
    cf_off, cell_facets, facet_cells = graph.cf_off, graph.cell_facets, graph.facet_cells
    n = 0
    for j in range(t.shape[0]):
        if symmetric and j > 0 and t[j] == t[j - 1]:
            continue
        a = t[j]
        for q in range(cf_off[a], cf_off[a + 1]):
            f = cell_facets[q]
            b = facet_cells[f, 0] if facet_cells[f, 1] == a else facet_cells[f, 1]
            out[n, 0] = j
            out[n, 1] = f
            out[n, 2] = index_of(neighbour(t, j, b, symmetric), symmetric, n_cells, binom, ranks,
                                 dense)
            n += 1
    return n


@njit(cache=True)
def _expand(v, graph, dstar, final, eheap, lazy, counters, out):
    """Queue the edges out of the settled vertex v that can still improve their target."""
    Dcc, Dfc, W, ceiling = graph.Dcc, graph.Dfc, graph.W, graph.ceiling
    t = graph.verts[v]
    for i in range(moves(graph, t, out)):
        j, f, w = out[i, 0], out[i, 1], out[i, 2]
        if w < 0:
            counters[PRUNED_TARGET] += 1  # the target was pruned: its bound reaches the ceiling
            continue
        if final[w]:
            continue
        key = dstar[v]
        if lazy:
            key = max(key, _edge_bound(t, j, f, W, Dcc, Dfc))
        if key >= dstar[w] or key >= ceiling:
            counters[SKIPPED] += 1
            if key >= ceiling:
                counters[CEILING] += 1
            continue
        heapq.heappush(eheap, (key, np.int64(v), j, f, w))
        counters[QUEUED] += 1


@njit(cache=True)
def advance(graph, dstar, final, vheap, eheap, lazy, counters, b_key, b_u, b_w, b_elem):
    """Run the search until edges need values; return how many were put in the batch (0 = done).

    ``counters`` are indexed by ``SETTLED`` … ``CEILING`` (module constants).
    """
    verts, n_cells = graph.verts, graph.n_cells
    cap = b_key.shape[0]
    out = np.empty((max_moves(graph), 3), dtype=np.int64)
    while True:
        vk = vheap[0][0] if len(vheap) > 0 else np.inf
        ek = eheap[0][0] if len(eheap) > 0 else np.inf
        if vk == np.inf and ek == np.inf:
            return 0
        if vk <= ek:
            key, v = heapq.heappop(vheap)
            if final[v] or key > dstar[v]:
                continue
            final[v] = True
            counters[SETTLED] += 1
            _expand(v, graph, dstar, final, eheap, lazy, counters, out)
            continue
        n = 0
        while len(eheap) > 0 and eheap[0][0] < vk and n < cap:
            key, u, j, f, w = heapq.heappop(eheap)
            if final[w] or key >= dstar[w]:
                counters[SKIPPED] += 1
                continue
            b_key[n] = key
            b_u[n] = u
            b_w[n] = w
            b_elem[n, :] = verts[u]
            b_elem[n, j] = n_cells + f
            n += 1
        if n > 0:
            counters[SOLVED] += n
            return n


@njit(cache=True)
def relax(graph, dstar, final, vheap, n, b_key, b_w, lb):
    """Offer max(key, certified lower bound) of each solved edge to its target vertex."""
    ceiling = graph.ceiling
    for i in range(n):
        w = b_w[i]
        cand = max(b_key[i], lb[i])
        if not final[w] and cand < dstar[w] and cand < ceiling:
            dstar[w] = cand
            heapq.heappush(vheap, (cand, np.int64(w)))


@njit(cache=True, parallel=True)
def _lower_bounds(b_elem, n, tab, atol, rtol, lb):
    """Certified lower bounds of the batch's first n elements, on every thread numba has
    (the elements are independent; the search around them stays sequential)."""
    eta = tab.center.shape[1]
    for i in prange(n):
        X = np.empty((b_elem.shape[1], eta))
        lb[i] = pairwise_element(b_elem[i], tab, atol, rtol, X)[0]


@njit(cache=True)
def run_pairwise(graph, tab, atol, rtol, dstar, final, vheap, eheap, lazy, counters):
    """The whole search with the compiled pairwise kernel solving every batch."""
    phi = graph.verts.shape[1]
    b_key = np.empty(BATCH)
    b_u = np.empty(BATCH, dtype=np.int64)
    b_w = np.empty(BATCH, dtype=np.int64)
    b_elem = np.empty((BATCH, phi), dtype=np.int64)
    lb = np.empty(BATCH)
    while True:
        n = advance(graph, dstar, final, vheap, eheap, lazy, counters, b_key, b_u, b_w, b_elem)
        if n == 0:
            return
        _lower_bounds(b_elem, n, tab, atol, rtol, lb)
        relax(graph, dstar, final, vheap, n, b_key, b_w, lb)


class Search:
    """State of one propagation: d*, settled flags, heaps and counters."""

    def __init__(self, graph: Roadmap, lazy: bool) -> None:
        n_vertices = graph.verts.shape[0]
        self.graph = graph
        self.lazy = lazy
        self.dstar = np.full(n_vertices, np.inf)
        self.final = np.zeros(n_vertices, dtype=np.bool_)
        self.vheap, self.eheap = _new_heaps()
        self.counters = np.zeros(N_COUNTERS, dtype=np.int64)
        _seed(graph, self.dstar, self.vheap)

    def run(self, solve_lower_bounds) -> None:
        """Drive the search with ``solve_lower_bounds(elems (N, φ)) -> lower bounds (N,)``."""
        phi = self.graph.verts.shape[1]
        b_key = np.empty(BATCH)
        b_u = np.empty(BATCH, dtype=np.int64)
        b_w = np.empty(BATCH, dtype=np.int64)
        b_elem = np.empty((BATCH, phi), dtype=np.int64)
        while True:
            n = advance(self.graph, self.dstar, self.final, self.vheap, self.eheap, self.lazy,
                        self.counters, b_key, b_u, b_w, b_elem)
            if n == 0:
                return
            lb = np.asarray(solve_lower_bounds(b_elem[:n].copy()), dtype=float)
            relax(self.graph, self.dstar, self.final, self.vheap, n, b_key, b_w, lb)

    def run_pairwise(self, tab: PolytopeArrays, atol: float, rtol: float) -> None:
        run_pairwise(self.graph, tab, atol, rtol, self.dstar, self.final, self.vheap, self.eheap,
                     self.lazy, self.counters)


def new_search(graph: Roadmap, lazy: bool = True) -> Search:
    """A search seeded at the collapsed vertices (d* = 0)."""
    return Search(graph, lazy)
