"""Compiled kernels: projection onto a polytope and the η-dimensional pairwise QP.

For the pairwise dispersion Σ_{j<k} ‖x_j − x_k‖² the least dispersion over
W_1 × … × W_φ equals φ · min_c Σ_k dist(c, W_k)² (docs/design.md, 'The
η-dimensional QP'). The inner function is convex and piecewise quadratic in
c ∈ R^η; we minimise it by active set over its quadratic pieces and certify
every result with a dual bound: for λ_k = 2(x̄ − x_k), any x_k,

    min Σ_k dist(c, W_k)² ≥ −Σ_k [σ_{W_k}(λ_k) + ‖λ_k‖²/4]     (Σ_k λ_k = 0)

where σ is the support function (a max over the polytope's vertices). The
bound is exact at the optimum, so the lower bound that feeds d* is certified
whatever the iteration did (docs/design.md, 'Lower bounds only').

An active face is kept as its constraint rows M (m ≤ η rows), offsets r and
the inverse of the Gram matrix M Mᵀ, so projecting onto the face's affine
hull, its multipliers and its projector are a few small matrix products. All
scratch lives in a per-element workspace: the inner loops allocate nothing.

``tab`` is ``table_arrays(PolytopeTable)``, a :class:`PolytopeArrays`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from scan2cage.cage.table import PolytopeTable

__all__ = ["PolytopeArrays", "pairwise_batch", "pairwise_element", "project", "table_arrays"]

_MAX_REFINE = 64
# certified lower bounds are cut by this relative margin to absorb floating-point rounding
LB_ROUNDING = 1e-12


class PolytopeArrays(NamedTuple):
    """The arrays of a :class:`PolytopeTable` the compiled kernels read (see there)."""

    h_off: np.ndarray
    A: np.ndarray
    b: np.ndarray
    has_eq: np.ndarray
    eq_normal: np.ndarray
    eq_offset: np.ndarray
    v_off: np.ndarray
    V: np.ndarray
    center: np.ndarray


def table_arrays(t: PolytopeTable) -> PolytopeArrays:
    """The arrays of ``t`` the kernels read."""
    return PolytopeArrays(t.h_off, t.A, t.b, t.has_eq, t.eq_normal, t.eq_offset, t.v_off, t.V,
                          t.center)


@njit(cache=True)
def _gram_inverse(M, m, Gi, G):
    """Gi[:m, :m] = (M[:m] M[:m]ᵀ)⁻¹ by Gauss–Jordan with partial pivoting; G: (η, 2η) scratch."""
    eta = M.shape[1]
    for i in range(m):
        for j in range(m):
            s = 0.0
            for k in range(eta):
                s += M[i, k] * M[j, k]
            G[i, j] = s
            G[i, m + j] = 1.0 if i == j else 0.0
    for col in range(m):
        piv = col
        for row in range(col + 1, m):
            if abs(G[row, col]) > abs(G[piv, col]):
                piv = row
        if piv != col:
            for k in range(2 * m):
                G[col, k], G[piv, k] = G[piv, k], G[col, k]
        d = G[col, col]
        if d == 0.0:
            d = 1e-300
        inv = 1.0 / d
        for k in range(2 * m):
            G[col, k] *= inv
        for row in range(m):
            if row != col:
                f = G[row, col]
                if f != 0.0:
                    for k in range(2 * m):
                        G[row, k] -= f * G[col, k]
    for i in range(m):
        for j in range(m):
            Gi[i, j] = G[i, m + j]


@njit(cache=True, inline="always")
def _face_solve(c, M, r, offset, Gi, m, y, lam):
    """y = projection of c onto {x : M x = offset·r} (m rows), lam its multipliers: c − y = Mᵀ lam.

    With ``offset`` 0 it is the map's linear part: how y and lam of the face's
    projection change per unit move of the point along c.
    """
    eta = c.shape[0]
    for i in range(m):
        s = 0.0
        for j in range(m):
            w = -offset * r[j]
            for k in range(eta):
                w += M[j, k] * c[k]
            s += Gi[i, j] * w
        lam[i] = s
    for k in range(eta):
        s = c[k]
        for i in range(m):
            s -= M[i, k] * lam[i]
        y[k] = s


@njit(cache=True)
def _face_point(c, M, r, Gi, m, y, lam, res):
    """y = projection of c onto {x : M x = r} (m rows), lam its multipliers: c − y = Mᵀ lam.

    ``res`` is scratch of length η.
    """
    eta = c.shape[0]
    _face_solve(c, M, r, 1.0, Gi, m, y, lam)
    # one step of iterative refinement: nearly parallel rows make Gi ill-conditioned
    for j in range(m):
        w = -r[j]
        for k in range(eta):
            w += M[j, k] * y[k]
        res[j] = w
    for i in range(m):
        s = 0.0
        for j in range(m):
            s += Gi[i, j] * res[j]
        for k in range(eta):
            y[k] -= M[i, k] * s
        lam[i] += s


@njit(cache=True)
def _drop_row(M, r, act, m, row):
    last = m - 1
    for k in range(M.shape[1]):
        M[row, k] = M[last, k]
    r[row] = r[last]
    act[row] = act[last]


@njit(cache=True)
def _project_active(c, p, tab, x, M, r, act, Gi, y, lam, res, G):
    """Project c onto polytope p (primal active set from an interior point).

    Fills ``x`` with the projection and the first m rows of ``M``/``r``/``act``
    (id −1: the facet's equality) and ``Gi`` with the active face; returns m.
    ``y``, ``lam`` and ``res`` are scratch of length η, ``G`` of shape (η, 2η).
    The result is always feasible; it is the exact projection unless the
    iteration cap is hit (degenerate input), which the caller's certified
    bound absorbs.
    """
    h_off, A, b, center = tab.h_off, tab.A, tab.b, tab.center
    has_eq, eq_normal, eq_offset = tab.has_eq, tab.eq_normal, tab.eq_offset
    eta = c.shape[0]
    for k in range(eta):
        x[k] = center[p, k]
    m = 0
    if has_eq[p]:
        for k in range(eta):
            M[0, k] = eq_normal[p, k]
        r[0] = eq_offset[p]
        act[0] = -1
        m = 1
    _gram_inverse(M, m, Gi, G)
    size = 0.0
    for k in range(eta):
        size = max(size, abs(c[k]), abs(x[k]))
    tiny = 1e-14 * (size + 1e-300)
    lo, hi = h_off[p], h_off[p + 1]
    for _ in range(4 * (hi - lo) + 8):
        _face_point(c, M, r, Gi, m, y, lam, res)
        step2 = 0.0
        for k in range(eta):
            step2 += (y[k] - x[k]) ** 2
        if step2 <= tiny * tiny or m == eta:
            # at the minimiser of the current face (a vertex when m = η): check multipliers
            dist = 0.0
            for k in range(eta):
                dist += (c[k] - x[k]) ** 2
            worst = -1
            wval = -1e-12 * (np.sqrt(dist) + tiny)
            for row in range(m):
                if act[row] >= 0 and lam[row] < wval:
                    wval = lam[row]
                    worst = row
            if worst < 0:
                break
            _drop_row(M, r, act, m, worst)
            m -= 1
            _gram_inverse(M, m, Gi, G)
            continue
        alpha = 1.0
        block = -1
        step_norm = np.sqrt(step2)
        for i in range(lo, hi):
            active = False
            for row in range(m):
                if act[row] == i:
                    active = True
            if active:
                continue
            ap = 0.0
            ax = 0.0
            for k in range(eta):
                ap += A[i, k] * (y[k] - x[k])
                ax += A[i, k] * x[k]
            if ap > 1e-13 * step_norm:
                t = (b[i] - ax) / ap
                if t < alpha:
                    alpha = max(t, 0.0)
                    block = i
        for k in range(eta):
            x[k] += alpha * (y[k] - x[k])
        if block >= 0:
            for k in range(eta):
                M[m, k] = A[block, k]
            r[m] = b[block]
            act[m] = block
            m += 1
            _gram_inverse(M, m, Gi, G)
    return m


@njit(cache=True)
def project(c, p, tab, x, M):
    """Project c onto polytope p; write it into ``x``, the active normals into ``M``.

    Returns how many rows of ``M`` are active (see ``_project_active``).
    """
    eta = c.shape[0]
    return _project_active(c, p, tab, x, M, np.empty(eta), np.empty(eta, dtype=np.int64),
                           np.empty((eta, eta)), np.empty(eta), np.empty(eta), np.empty(eta),
                           np.empty((eta, 2 * eta)))


@njit(cache=True)
def _support(p, direction, tab):
    """σ_p(direction) = max over the vertices of polytope p of direction · v."""
    v_off, V = tab.v_off, tab.V
    best = -np.inf
    for i in range(v_off[p], v_off[p + 1]):
        s = 0.0
        for k in range(direction.shape[0]):
            s += direction[k] * V[i, k]
        best = max(best, s)
    return best


@njit(cache=True)
def _pinv_solve(H, rhs, out):
    """Least-norm solution of H z = rhs for symmetric positive semidefinite H (pseudo-inverse)."""
    w, V = np.linalg.eigh(H)
    top = max(w[-1], 0.0)
    out[:] = 0.0
    for i in range(w.shape[0]):
        if w[i] > 1e-12 * top and w[i] > 0.0:
            coef = 0.0
            for k in range(rhs.shape[0]):
                coef += V[k, i] * rhs[k]
            for k in range(rhs.shape[0]):
                out[k] += coef / w[i] * V[k, i]


@njit(cache=True)
def _minimise(elem, tab, c, X):
    """Minimise f(c) = Σ_k dist(c, W_k)² by active set over its quadratic pieces.

    On the current pieces (each projection's active face) f is quadratic; a
    Newton step to the piece's minimiser is cut at the first breakpoint, where a
    projection gains a constraint (ratio test on feasibility) or loses one (its
    multiplier reaches zero), like a primal active-set QP. Writes the final
    projections into X and returns c.
    """
    h_off, A, b = tab.h_off, tab.A, tab.b
    phi = elem.shape[0]
    eta = c.shape[0]
    Ms = np.zeros((phi, eta, eta))
    rs = np.zeros((phi, eta))
    acts = np.full((phi, eta), -2, dtype=np.int64)
    Gis = np.zeros((phi, eta, eta))
    ms = np.zeros(phi, dtype=np.int64)
    lam = np.zeros((phi, eta))
    dp = np.empty((phi, eta))
    dlam = np.zeros((phi, eta))
    y = np.empty(eta)
    scratch = np.empty(eta)
    res = np.empty(eta)
    G = np.empty((eta, 2 * eta))
    g = np.empty(eta)
    H = np.empty((eta, eta))
    delta = np.empty(eta)
    budget = 8
    for k in range(phi):
        ms[k] = _project_active(c, elem[k], tab, X[k], Ms[k], rs[k], acts[k], Gis[k], y,
                                scratch, res, G)
        budget += 2 * (h_off[elem[k] + 1] - h_off[elem[k]])
    size = 0.0
    for q in range(eta):
        size = max(size, abs(c[q]))
    tiny = 1e-15 * (size + 1.0)
    for _ in range(budget):
        g[:] = 0.0
        H[:, :] = 0.0
        for k in range(phi):
            m = ms[k]
            _face_point(c, Ms[k], rs[k], Gis[k], m, X[k], lam[k], res)
            for q in range(eta):
                g[q] += c[q] - X[k, q]
            # projector onto the face normals: Mᵀ Gi M
            for q in range(eta):
                for s in range(eta):
                    v = 0.0
                    for i in range(m):
                        for j in range(m):
                            v += Ms[k, i, q] * Gis[k, i, j] * Ms[k, j, s]
                    H[q, s] += v
        for q in range(eta):
            scratch[q] = -g[q]
        _pinv_solve(H, scratch, delta)
        dnorm = np.sqrt(np.sum(delta * delta))
        if dnorm <= tiny:
            break
        best_t = 1.0
        ev_k, ev_add, ev_row = -1, False, -1
        for k in range(phi):
            # how the projection moves along delta: the face map's linear part
            _face_solve(delta, Ms[k], rs[k], 0.0, Gis[k], ms[k], dp[k], dlam[k])
            p = elem[k]
            for i in range(h_off[p], h_off[p + 1]):
                active = False
                for row in range(ms[k]):
                    if acts[k, row] == i:
                        active = True
                if active:
                    continue
                den = 0.0
                slack = b[i]
                for q in range(eta):
                    den += A[i, q] * dp[k, q]
                    slack -= A[i, q] * X[k, q]
                if den > 1e-13 * dnorm:
                    t = max(slack / den, 0.0)
                    if t < best_t:
                        best_t, ev_k, ev_add, ev_row = t, k, True, i
            for row in range(ms[k]):
                if acts[k, row] >= 0 and dlam[k, row] < -1e-13 * dnorm:
                    t = max(-lam[k, row] / dlam[k, row], 0.0)
                    if t < best_t:
                        best_t, ev_k, ev_add, ev_row = t, k, False, row
        for q in range(eta):
            c[q] += best_t * delta[q]
        if ev_k < 0:
            break
        m = ms[ev_k]
        if ev_add:
            if m == eta:
                break
            for q in range(eta):
                Ms[ev_k, m, q] = A[ev_row, q]
            rs[ev_k, m] = b[ev_row]
            acts[ev_k, m] = ev_row
            ms[ev_k] = m + 1
        else:
            _drop_row(Ms[ev_k], rs[ev_k], acts[ev_k], m, ev_row)
            ms[ev_k] = m - 1
        _gram_inverse(Ms[ev_k], ms[ev_k], Gis[ev_k], G)
    for k in range(phi):
        _project_active(c, elem[k], tab, X[k], Ms[k], rs[k], acts[k], Gis[k], y, scratch, res,
                        G)
    return c


@njit(cache=True)
def _certificate(elem, tab, X, lam):
    """(upper, lower) bounds on min Σ_k dist(c, W_k)² from feasible points X (see module doc)."""
    phi, eta = X.shape
    ub = 0.0
    lb = 0.0
    for j in range(phi):
        d2 = 0.0
        for k in range(eta):
            xbar = 0.0
            for i in range(phi):
                xbar += X[i, k]
            xbar /= phi
            lam[k] = 2.0 * (xbar - X[j, k])
            d2 += (xbar - X[j, k]) ** 2
        ub += d2
        lb -= _support(elem[j], lam, tab) + d2
    return ub, lb


@njit(cache=True)
def pairwise_element(elem, tab, atol, rtol, X_out):
    """Least pairwise dispersion over the polytopes ``elem``: returns (lower, upper) bounds.

    ``X_out`` (φ×η) receives the feasible formation whose dispersion is the
    upper bound. If the active-set pass leaves a gap (degenerate input),
    averaged projections — a gradient step that never increases f — continue
    from the best point until the certificate closes or the budget ends.
    """
    phi = elem.shape[0]
    center = tab.center
    eta = center.shape[1]
    c = np.zeros(eta)
    for j in range(phi):
        c += center[elem[j]]
    c /= phi
    X = np.empty((phi, eta))
    lam = np.empty(eta)
    c = _minimise(elem, tab, c, X)
    best_ub = np.inf
    best_lb = 0.0
    M = np.empty((eta, eta))
    for it in range(_MAX_REFINE + 1):
        ub, lb = _certificate(elem, tab, X, lam)
        if ub < best_ub:
            best_ub = ub
            X_out[:, :] = X
        best_lb = max(best_lb, lb)
        if best_ub - best_lb <= atol + rtol * best_ub or it == _MAX_REFINE:
            break
        c[:] = 0.0
        for j in range(phi):
            c += X[j]
        c /= phi
        if it % 8 == 7:
            c = _minimise(elem, tab, c, X)
        else:
            for j in range(phi):
                project(c, elem[j], tab, X[j], M)
    return phi * best_lb * (1.0 - LB_ROUNDING), phi * best_ub


@njit(cache=True)
def pairwise_batch(elems, tab, atol, rtol, lb_out, ub_out, X_out):
    """``pairwise_element`` for every row of ``elems`` (N×φ)."""
    for i in range(elems.shape[0]):
        lb, ub = pairwise_element(elems[i], tab, atol, rtol, X_out[i])
        lb_out[i] = lb
        ub_out[i] = ub
