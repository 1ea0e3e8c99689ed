"""Compiled kernels: projection onto a polytope and the η-dimensional pairwise QP.

For the pairwise dispersion Σ_{j<k} ‖x_j − x_k‖² the least dispersion over
W_1 × … × W_φ equals φ · min_c Σ_k dist(c, W_k)² (DESIGN.md fact 5). The
inner function is convex and piecewise quadratic in c ∈ R^η; we minimise it
with semismooth Newton steps (falling back to the averaged-projection step,
which never increases it) and certify every result with a dual bound: for
λ_k = 2(x̄ − x_k), any x_k,

    min Σ_k dist(c, W_k)² ≥ −Σ_k [σ_{W_k}(λ_k) + ‖λ_k‖²/4]     (Σ_k λ_k = 0)

where σ is the support function (a max over the polytope's vertices). The
bound is exact at the optimum, so the lower bound that feeds d* is certified
whatever the iteration did (DESIGN.md fact 8).

``tab`` is the tuple ``table_arrays(PolytopeTable)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from scan2cage.cage.table import PolytopeTable

__all__ = ["pairwise_batch", "pairwise_element", "project", "table_arrays"]

_MAX_NEWTON = 60


def table_arrays(t: PolytopeTable) -> tuple:
    """The arrays of ``t`` in the order the kernels unpack them."""
    return (t.h_off, t.A, t.b, t.has_eq, t.eq_normal, t.eq_offset, t.v_off, t.V, t.center)


@njit(cache=True)
def _solve_small(G, r, m):
    """Solve the m×m system G z = r in place by Gaussian elimination with partial pivoting."""
    G = G[:m, :m].copy()
    z = r[:m].copy()
    for col in range(m):
        piv = col
        for row in range(col + 1, m):
            if abs(G[row, col]) > abs(G[piv, col]):
                piv = row
        if piv != col:
            for k in range(m):
                G[col, k], G[piv, k] = G[piv, k], G[col, k]
            z[col], z[piv] = z[piv], z[col]
        d = G[col, col]
        if d == 0.0:
            d = 1e-300
        for row in range(col + 1, m):
            f = G[row, col] / d
            if f != 0.0:
                for k in range(col, m):
                    G[row, k] -= f * G[col, k]
                z[row] -= f * z[col]
    for col in range(m - 1, -1, -1):
        s = z[col]
        for k in range(col + 1, m):
            s -= G[col, k] * z[k]
        d = G[col, col]
        z[col] = s / (d if d != 0.0 else 1e-300)
    return z


@njit(cache=True)
def _affine_projection(c, M, rhs, m, y, lam):
    """y = projection of c onto {x : M[:m] x = rhs[:m]}; lam its multipliers (c − y = Mᵀ lam)."""
    eta = c.shape[0]
    if m == 0:
        y[:] = c
        return
    G = np.empty((m, m))
    r = np.empty(m)
    for i in range(m):
        s = -rhs[i]
        for k in range(eta):
            s += M[i, k] * c[k]
        r[i] = s
        for j in range(m):
            g = 0.0
            for k in range(eta):
                g += M[i, k] * M[j, k]
            G[i, j] = g
    z = _solve_small(G, r, m)
    for k in range(eta):
        s = c[k]
        for i in range(m):
            s -= M[i, k] * z[i]
        y[k] = s
    for i in range(m):
        lam[i] = z[i]


@njit(cache=True)
def project(c, p, tab, x, M):
    """Project c onto polytope p (primal active set from an interior point).

    Writes the projection into ``x`` and the active constraint normals into
    the first rows of ``M``; returns how many rows are active. The result is
    always feasible; it is the exact projection unless the iteration cap is hit
    (degenerate input), which the certified bound of the caller absorbs.
    """
    h_off, A, b, has_eq, eq_normal, eq_offset, _v_off, _V, center = tab
    eta = c.shape[0]
    x[:] = center[p]
    rhs = np.empty(eta)
    act = np.full(eta, -2, dtype=np.int64)
    lam = np.zeros(eta)
    y = np.empty(eta)
    m = 0
    if has_eq[p]:
        M[0, :] = eq_normal[p]
        rhs[0] = eq_offset[p]
        act[0] = -1
        m = 1
    size = 0.0
    for k in range(eta):
        size = max(size, abs(c[k]), abs(x[k]))
    tiny = 1e-14 * (size + 1e-300)
    lo, hi = h_off[p], h_off[p + 1]
    for _ in range(4 * (hi - lo) + 8):
        _affine_projection(c, M, rhs, m, y, lam)
        step2 = 0.0
        for k in range(eta):
            step2 += (y[k] - x[k]) ** 2
        if step2 <= tiny * tiny:
            worst = -1
            dist = np.sqrt(np.sum((c - x) ** 2))
            wval = -1e-12 * (dist + tiny)
            for r in range(m):
                if act[r] >= 0 and lam[r] < wval:
                    wval = lam[r]
                    worst = r
            if worst < 0:
                break
            m -= 1
            M[worst, :] = M[m, :]
            rhs[worst] = rhs[m]
            act[worst] = act[m]
            continue
        alpha = 1.0
        block = -1
        step_norm = np.sqrt(step2)
        for i in range(lo, hi):
            active = False
            for r in range(m):
                if act[r] == i:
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
            if m == eta:
                break
            M[m, :] = A[block]
            rhs[m] = b[block]
            act[m] = block
            m += 1
    return m


@njit(cache=True)
def _support(p, direction, tab):
    """σ_p(direction) = max over the vertices of polytope p of direction · v."""
    v_off, V = tab[6], tab[7]
    best = -np.inf
    for i in range(v_off[p], v_off[p + 1]):
        s = 0.0
        for k in range(direction.shape[0]):
            s += direction[k] * V[i, k]
        best = max(best, s)
    return best


@njit(cache=True)
def _evaluate(c, elem, tab, X, H, g):
    """Project c onto each polytope of elem; fill X, Newton matrix H and gradient g; return f."""
    phi = elem.shape[0]
    eta = c.shape[0]
    M = np.empty((eta, eta))
    H[:, :] = 0.0
    g[:] = 0.0
    f = 0.0
    for j in range(phi):
        m = project(c, elem[j], tab, X[j], M)
        for k in range(eta):
            d = c[k] - X[j, k]
            g[k] += d
            f += d * d
        if m > 0:
            # orthogonal projector onto span(M[:m]) = Mᵀ (M Mᵀ)⁻¹ M, column by column
            G = np.empty((m, m))
            for a in range(m):
                for bb in range(m):
                    s = 0.0
                    for k in range(eta):
                        s += M[a, k] * M[bb, k]
                    G[a, bb] = s
            for k in range(eta):
                z = _solve_small(G, M[:m, k].copy(), m)
                for r in range(eta):
                    s = 0.0
                    for a in range(m):
                        s += M[a, r] * z[a]
                    H[r, k] += s
    return f


@njit(cache=True)
def _certificate(elem, tab, X):
    """(upper, lower) bounds on min Σ_k dist(c, W_k)² from feasible points X (see module doc)."""
    phi, eta = X.shape
    xbar = np.zeros(eta)
    for j in range(phi):
        xbar += X[j]
    xbar /= phi
    ub = 0.0
    lb = 0.0
    lam = np.empty(eta)
    for j in range(phi):
        d2 = 0.0
        for k in range(eta):
            lam[k] = 2.0 * (xbar[k] - X[j, k])
            d2 += (xbar[k] - X[j, k]) ** 2
        ub += d2
        lb -= _support(elem[j], lam, tab) + d2
    return ub, lb


@njit(cache=True)
def pairwise_element(elem, tab, atol, rtol, X_out):
    """Least pairwise dispersion over the polytopes ``elem``: returns (lower, upper) bounds.

    ``X_out`` (φ×η) receives the feasible formation whose dispersion is the upper bound.
    """
    phi = elem.shape[0]
    center = tab[8]
    eta = center.shape[1]
    c = np.zeros(eta)
    for j in range(phi):
        c += center[elem[j]]
    c /= phi
    X = np.empty((phi, eta))
    H = np.empty((eta, eta))
    g = np.empty(eta)
    f = _evaluate(c, elem, tab, X, H, g)
    best_ub = np.inf
    best_lb = 0.0
    for _ in range(_MAX_NEWTON):
        ub, lb = _certificate(elem, tab, X)
        if ub < best_ub:
            best_ub = ub
            X_out[:, :] = X
        best_lb = max(best_lb, lb)
        if best_ub - best_lb <= atol + rtol * best_ub:
            break
        # semismooth Newton step on the current quadratic piece
        trace = 0.0
        for k in range(eta):
            trace += H[k, k]
        Hr = H.copy()
        for k in range(eta):
            Hr[k, k] += 1e-12 * (trace + 1.0)
        delta = _solve_small(Hr, -g, eta)
        c_new = c + delta
        X_new = np.empty((phi, eta))
        H_new = np.empty((eta, eta))
        g_new = np.empty(eta)
        f_new = _evaluate(c_new, elem, tab, X_new, H_new, g_new)
        if not f_new < f:
            # averaged projections: a gradient step of length 1/L, never increases f
            c_new = np.zeros(eta)
            for j in range(phi):
                c_new += X[j]
            c_new /= phi
            f_new = _evaluate(c_new, elem, tab, X_new, H_new, g_new)
        c, X, H, g, f = c_new, X_new, H_new, g_new, f_new
    return phi * best_lb, phi * best_ub


@njit(cache=True)
def pairwise_batch(elems, tab, atol, rtol, lb_out, ub_out, X_out):
    """``pairwise_element`` for every row of ``elems`` (N×φ)."""
    for i in range(elems.shape[0]):
        lb, ub = pairwise_element(elems[i], tab, atol, rtol, X_out[i])
        lb_out[i] = lb
        ub_out[i] = ub
