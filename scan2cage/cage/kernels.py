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

_MAX_REFINE = 64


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
    """Project c onto polytope p; write it into ``x``, the active normals into ``M``.

    Returns how many rows of ``M`` are active. See ``_project_active``.
    """
    eta = c.shape[0]
    return _project_active(c, p, tab, x, M, np.empty(eta), np.empty(eta, dtype=np.int64))


@njit(cache=True)
def _project_active(c, p, tab, x, M, rhs, act):
    """Project c onto polytope p (primal active set from an interior point).

    Fills ``x`` with the projection and the first m rows of ``M``/``rhs``/``act``
    with the active constraints (normal, offset, row id; id −1 is the facet's
    equality); returns m. The result is always feasible; it is the exact
    projection unless the iteration cap is hit (degenerate input), which the
    caller's certified bound absorbs.
    """
    h_off, A, b, has_eq, eq_normal, eq_offset, _v_off, _V, center = tab
    eta = c.shape[0]
    x[:] = center[p]
    act[:] = -2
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
        if step2 <= tiny * tiny or m == eta:
            # at the minimiser of the current face (a vertex when m = η): check multipliers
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
def _pinv_solve(H, r):
    """Least-norm solution of H z = r for symmetric positive semidefinite H (pseudo-inverse)."""
    w, V = np.linalg.eigh(H)
    top = max(w[-1], 0.0)
    z = np.zeros(r.shape[0])
    for i in range(w.shape[0]):
        if w[i] > 1e-12 * top and w[i] > 0.0:
            coef = 0.0
            for k in range(r.shape[0]):
                coef += V[k, i] * r[k]
            for k in range(r.shape[0]):
                z[k] += coef / w[i] * V[k, i]
    return z


@njit(cache=True)
def _minimise(elem, tab, c, X):
    """Minimise f(c) = Σ_k dist(c, W_k)² by active set over its quadratic pieces.

    On the current pieces (each projection's active face) f is quadratic; a
    Newton step to the piece's minimiser is cut at the first breakpoint, where a
    projection gains a constraint (ratio test on feasibility) or loses one (its
    multiplier reaches zero), like a primal active-set QP. Writes the final
    projections into X and returns c.
    """
    h_off, A, b = tab[0], tab[1], tab[2]
    phi = elem.shape[0]
    eta = c.shape[0]
    Ms = np.zeros((phi, eta, eta))
    rhss = np.zeros((phi, eta))
    acts = np.full((phi, eta), -2, dtype=np.int64)
    ms = np.zeros(phi, dtype=np.int64)
    lam = np.zeros((phi, eta))
    dp = np.empty((phi, eta))
    dlam = np.zeros((phi, eta))
    zero = np.zeros(eta)
    unit = np.zeros(eta)
    col = np.empty(eta)
    scratch = np.empty(eta)
    budget = 8
    for k in range(phi):
        ms[k] = _project_active(c, elem[k], tab, X[k], Ms[k], rhss[k], acts[k])
        budget += 2 * (h_off[elem[k] + 1] - h_off[elem[k]])
    size = 0.0
    for k in range(eta):
        size = max(size, abs(c[k]))
    tiny = 1e-15 * (size + 1.0)
    for _ in range(budget):
        g = np.zeros(eta)
        H = np.zeros((eta, eta))
        for k in range(phi):
            _affine_projection(c, Ms[k], rhss[k], ms[k], X[k], lam[k])
            for r in range(eta):
                g[r] += c[r] - X[k, r]
            for r in range(eta):
                unit[:] = 0.0
                unit[r] = 1.0
                _affine_projection(unit, Ms[k], zero, ms[k], col, scratch)
                for q in range(eta):
                    H[q, r] += unit[q] - col[q]
        delta = _pinv_solve(H, -g)
        dnorm = np.sqrt(np.sum(delta * delta))
        if dnorm <= tiny:
            break
        best_t = 1.0
        ev_k, ev_add, ev_row = -1, False, -1
        for k in range(phi):
            _affine_projection(delta, Ms[k], zero, ms[k], dp[k], dlam[k])
            p = elem[k]
            for i in range(h_off[p], h_off[p + 1]):
                active = False
                for r in range(ms[k]):
                    if acts[k, r] == i:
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
            for r in range(ms[k]):
                if acts[k, r] >= 0 and dlam[k, r] < -1e-13 * dnorm:
                    t = max(-lam[k, r] / dlam[k, r], 0.0)
                    if t < best_t:
                        best_t, ev_k, ev_add, ev_row = t, k, False, r
        for q in range(eta):
            c[q] += best_t * delta[q]
        if ev_k < 0:
            break
        m = ms[ev_k]
        if ev_add:
            if m == eta:
                break
            Ms[ev_k, m, :] = A[ev_row]
            rhss[ev_k, m] = b[ev_row]
            acts[ev_k, m] = ev_row
            ms[ev_k] = m + 1
        else:
            last = m - 1
            Ms[ev_k, ev_row, :] = Ms[ev_k, last, :]
            rhss[ev_k, ev_row] = rhss[ev_k, last]
            acts[ev_k, ev_row] = acts[ev_k, last]
            ms[ev_k] = last
    M = np.empty((eta, eta))
    for k in range(phi):
        project(c, elem[k], tab, X[k], M)
    return c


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

    ``X_out`` (φ×η) receives the feasible formation whose dispersion is the
    upper bound. If the active-set pass leaves a gap (degenerate input),
    averaged projections — a gradient step that never increases f — continue
    from the best point until the certificate closes or the budget ends.
    """
    phi = elem.shape[0]
    center = tab[8]
    eta = center.shape[1]
    c = np.zeros(eta)
    for j in range(phi):
        c += center[elem[j]]
    c /= phi
    X = np.empty((phi, eta))
    c = _minimise(elem, tab, c, X)
    best_ub = np.inf
    best_lb = 0.0
    M = np.empty((eta, eta))
    for it in range(_MAX_REFINE + 1):
        ub, lb = _certificate(elem, tab, X)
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
    return phi * best_lb, phi * best_ub


@njit(cache=True)
def pairwise_batch(elems, tab, atol, rtol, lb_out, ub_out, X_out):
    """``pairwise_element`` for every row of ``elems`` (N×φ)."""
    for i in range(elems.shape[0]):
        lb, ub = pairwise_element(elems[i], tab, atol, rtol, X_out[i])
        lb_out[i] = lb
        ub_out[i] = ub
