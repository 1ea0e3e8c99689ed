"""Roadmap vertices: φ-tuples of cells, as sorted multisets when fingers are interchangeable.

A vertex is stored as its cell tuple and its rank (combinatorial number
system for multisets, mixed radix for ordered tuples), so neighbours are found
by editing one finger's cell and ranking the result — no edge list is stored.
Vertices whose cheap lower bound Σ w_jk dist(W_j, W_k)² reaches the ceiling D
are never created (docs/design.md, 'Bounds prune').
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from scan2cage.errors import InvalidInput

__all__ = ["binomial_table", "enumerate_vertices", "index_of", "rank_of", "vertex_count"]


def vertex_count(n_cells: int, fingers: int, symmetric: bool) -> int:
    """Number of vertices before pruning: C(n+φ−1, φ) multisets or n^φ tuples."""
    return math.comb(n_cells + fingers - 1, fingers) if symmetric else n_cells**fingers


def binomial_table(n_cells: int, fingers: int) -> np.ndarray:
    """binom[a, k] = C(a, k) for a < n+φ, k ≤ φ (int64), saturated at the int64 maximum.

    Ranking reads only C(t + k, k + 1) with t < n, at most C(n + φ − 1, φ) (the vertex
    count, which must fit): the saturated entries (many fingers in few cells) are never read.

    >>> int(binomial_table(4, 100)[103, 100]), int(binomial_table(4, 100)[103, 51]) == 2**63 - 1
    (176851, True)
    """
    top = int(np.iinfo(np.int64).max)
    out = np.zeros((n_cells + fingers + 1, fingers + 1), dtype=np.int64)
    for a in range(out.shape[0]):
        for k in range(fingers + 1):
            out[a, k] = min(math.comb(a, k), top)
    return out


@njit(cache=True)
def rank_of(t, symmetric, n_cells, binom):
    """Rank of a cell tuple (sorted for multisets)."""
    r = 0
    if symmetric:
        for k in range(t.shape[0]):
            r += binom[t[k] + k, k + 1]
    else:
        m = 1
        for k in range(t.shape[0]):
            r += t[k] * m
            m *= n_cells
    return r


@njit(cache=True)
def _partial_bound(t, k, W, Dcc):
    s = 0.0
    for a in range(k):
        s += W[a, k] * Dcc[t[a], t[k]]
    return s


@njit(cache=True)
def _walk(n, phi, symmetric, W, Dcc, ceiling, out, write):
    """Depth-first walk over tuples, pruning partial tuples whose bound reaches the ceiling."""
    t = np.zeros(phi, dtype=np.int64)
    partial = np.zeros(phi + 1)
    count = 0
    k = 0
    t[0] = -1
    while k >= 0:
        t[k] += 1
        if t[k] >= n:
            k -= 1
            continue
        partial[k + 1] = partial[k] + _partial_bound(t, k, W, Dcc)
        if partial[k + 1] >= ceiling:
            continue
        if k == phi - 1:
            if write:
                out[count, :] = t
            count += 1
        else:
            k += 1
            t[k] = t[k - 1] - 1 if symmetric else -1
    return count


def enumerate_vertices(
    n_cells: int, fingers: int, symmetric: bool, W: np.ndarray, Dcc: np.ndarray, ceiling: float
) -> tuple[np.ndarray, np.ndarray]:
    """Alive vertices (N, φ) and their ranks, sorted by rank.

    Ranks are int64: a roadmap of 2⁶³ vertices or more (before pruning) is refused, as
    ranking it would wrap around and mix vertices up.
    """
    total = vertex_count(n_cells, fingers, symmetric)
    if total > np.iinfo(np.int64).max:
        raise InvalidInput(f"{fingers} fingers in {n_cells} cells make a roadmap of {total:.3g} "
                           f"vertices, too many to index (2⁶³); give fewer fingers")
    count = _walk(n_cells, fingers, symmetric, W, Dcc, ceiling, np.zeros((1, fingers), np.int64),
                  False)
    verts = np.zeros((count, fingers), dtype=np.int64)
    _walk(n_cells, fingers, symmetric, W, Dcc, ceiling, verts, True)
    binom = binomial_table(n_cells, fingers)
    ranks = _ranks(verts, symmetric, n_cells, binom)
    order = np.argsort(ranks, kind="stable")
    return verts[order], ranks[order]


@njit(cache=True)
def _ranks(verts, symmetric, n_cells, binom):
    out = np.empty(verts.shape[0], dtype=np.int64)
    for i in range(verts.shape[0]):
        out[i] = rank_of(verts[i], symmetric, n_cells, binom)
    return out


@njit(cache=True)
def index_of(t, symmetric, n_cells, binom, ranks, dense):
    """Index of tuple t among the alive vertices, or −1 if it was pruned."""
    r = rank_of(t, symmetric, n_cells, binom)
    if dense:
        return r
    i = np.searchsorted(ranks, r)
    if i < ranks.shape[0] and ranks[i] == r:
        return i
    return -1
