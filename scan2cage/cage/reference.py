"""The paper's algorithm transcribed plainly: the reference the fast solver is checked against.

Ordered finger tuples (no symmetry), every vertex and every edge solved with
OSQP (no laziness, no fast path), d* by a plain bottleneck Dijkstra. Edges are
either one finger crossing one facet (as the fast solver) or, with
``all_edges=True``, every pair of vertices whose product sets intersect at all
(several fingers at once, cells touching at a point) — the paper's
E = {C ∩ C′ ≠ ∅}, used to check docs/design.md, 'One finger at a time'. Meant
for small complexes.
"""

from __future__ import annotations

import heapq
import itertools
import time

import numpy as np
import osqp
import scipy.sparse as sp

from scan2cage.cage.complex import CellComplex
from scan2cage.cage.dispersion import Dispersion
from scan2cage.tolerances import REL_TOL

__all__ = ["reference_dstar"]


def _qp_value(cons: list[tuple[np.ndarray, np.ndarray]], weights: np.ndarray, eta: int) -> float:
    """min d(x) with finger k in {x : A_k x <= b_k} (OSQP objective, checked solved)."""
    phi = len(cons)
    lap = np.diag(weights.sum(axis=1)) - weights
    P = sp.triu(sp.csc_matrix(2.0 * np.kron(lap, np.eye(eta)))).tocsc()
    blocks = [sp.csc_matrix(A) for A, _ in cons]
    A = sp.block_diag(blocks, format="csc")
    u = np.concatenate([b for _, b in cons])
    solver = osqp.OSQP()
    solver.setup(P, np.zeros(phi * eta), A, np.full(len(u), -np.inf), u, verbose=False,
                 eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=50000)
    res = solver.solve(raise_error=False)
    if res.info.status_val != 1:
        for extra in ({"adaptive_rho": False}, {"scaling": 0}):
            solver = osqp.OSQP()
            solver.setup(P, np.zeros(phi * eta), A, np.full(len(u), -np.inf), u, verbose=False,
                         eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=50000, **extra)
            res = solver.solve(raise_error=False)
            if res.info.status_val == 1:
                break
        else:
            raise RuntimeError("reference QP unsolved")
    x = res.x.reshape(phi, eta)
    return float(np.sum(x * (lap @ x)))


def _touching(cx: CellComplex, tol: float) -> list[set[int]]:
    """For each cell, the cells it intersects (itself included), by vertex containment."""
    out = [{i} for i in range(cx.n_cells)]
    for i, j in itertools.combinations(range(cx.n_cells), 2):
        a, b = cx.cells[i], cx.cells[j]
        if a.contains(b.vertices, tol).any() or b.contains(a.vertices, tol).any():
            out[i].add(j)
            out[j].add(i)
    return out


def reference_dstar(
    cx: CellComplex, dispersion: Dispersion, all_edges: bool = False
) -> tuple[dict[tuple[int, ...], float], dict[str, object]]:
    """d* of every ordered vertex (cell tuple) and counts/seconds of the work done."""
    t0 = time.perf_counter()
    phi, n, eta = dispersion.fingers, cx.n_cells, cx.dimension
    tol = REL_TOL * cx.scale
    W = dispersion.weights
    if all_edges:
        near = _touching(cx, tol)
    else:
        near = [{i} for i in range(n)]
        for a, b in cx.facet_cells:
            near[a].add(int(b))
            near[b].add(int(a))
    cells = [(c.A, c.b) for c in cx.cells]
    vertices = list(itertools.product(range(n), repeat=phi))
    value = {v: _qp_value([cells[c] for c in v], W, eta) for v in vertices}
    edge_values: dict[tuple, float] = {}
    for v in vertices:
        options = [sorted(near[c]) for c in v]
        for w in itertools.product(*options):
            if w <= v:
                continue
            moved = sum(a != b for a, b in zip(v, w, strict=True))
            if not all_edges and moved != 1:
                continue
            cons = [(np.vstack([cells[a][0], cells[b][0]]), np.concatenate([cells[a][1],
                                                                           cells[b][1]]))
                    if a != b else cells[a] for a, b in zip(v, w, strict=True)]
            edge_values[(v, w)] = _qp_value(cons, W, eta)
    adj: dict[tuple, list[tuple[tuple, float]]] = {v: [] for v in vertices}
    for (v, w), val in edge_values.items():
        adj[v].append((w, val))
        adj[w].append((v, val))
    dstar = {v: np.inf for v in vertices}
    heap = []
    for i in range(n):
        src = (i,) * phi
        dstar[src] = 0.0
        heap.append((0.0, src))
    heapq.heapify(heap)
    done = set()
    while heap:
        d, v = heapq.heappop(heap)
        if v in done:
            continue
        done.add(v)
        for w, val in adj[v]:
            cand = max(d, val)
            if cand < dstar[w]:
                dstar[w] = cand
                heapq.heappush(heap, (cand, w))
    stats = {"vertices": len(vertices), "edges": len(edge_values),
             "qp_solved": len(vertices) + len(edge_values), "seconds": time.perf_counter() - t0,
             "vertex_values": value}
    return dstar, stats
