"""An independent escape search: a randomised tree in formation space (compiled).

Fingers are points avoiding the interior of the object (a union of convex
pieces); a move is a straight segment per finger, valid if no finger's segment
enters a piece and the dispersion stays ≤ the level (dispersion is convex along
a straight move, so checking the two ends is enough). The tree grows from a
formation with random moves — towards a random formation from the nearest
node, translating the whole formation (optionally half the time along an edge
of the object: sliding along it, which in 3D threads narrow passages such as
fingers spread just wide enough to pass a dumbbell's head), moving one finger,
spreading or squeezing it about its centroid — and a second tree grows from collapsed
formations (all fingers at one free point, where dispersion 0 lets them leave);
each new node tries to walk straight to the other tree. Joining the trees, or
reaching a formation whose fingers can collapse along straight segments, means
the object escapes at that level.

Finding such a path below a reported d* disproves the cage; failing to find one
proves nothing, so tests also check that it does escape just above d*.
"""

# ruff: noqa: NPY002  (compiled code draws from numba's own generator, seeded per search)
from __future__ import annotations

import numpy as np
from numba import njit

from scan2cage.cage.dispersion import Dispersion
from scan2cage.geometry.polytope import ConvexPolytope


@njit(cache=True)
def _segment_blocked(p, q, A, b, off):
    """Does the segment p→q enter the interior of one of the packed convex pieces?"""
    eta = p.shape[0]
    for piece in range(off.shape[0] - 1):
        t0, t1 = 0.0, 1.0
        outside = False
        for i in range(off[piece], off[piece + 1]):
            num = b[i]
            den = 0.0
            for k in range(eta):
                num -= A[i, k] * p[k]
                den += A[i, k] * (q[k] - p[k])
            if den == 0.0:
                if num <= 0.0:
                    outside = True
                    break
            elif den < 0.0:
                t0 = max(t0, num / den)
            else:
                t1 = min(t1, num / den)
        if outside or t1 - t0 <= 1e-12:
            continue
        # strictly inside at the middle of the overlap?
        tm = 0.5 * (t0 + t1)
        slack = np.inf
        for i in range(off[piece], off[piece + 1]):
            s = b[i]
            for k in range(eta):
                s -= A[i, k] * (p[k] + tm * (q[k] - p[k]))
            slack = min(slack, s)
        if slack > 1e-12:
            return True
    return False


@njit(cache=True)
def _dispersion(x, W):
    s = 0.0
    for j in range(x.shape[0]):
        for k in range(j + 1, x.shape[0]):
            d = 0.0
            for q in range(x.shape[1]):
                d += (x[j, q] - x[k, q]) ** 2
            s += W[j, k] * d
    return s


@njit(cache=True)
def _move_blocked(a, b, A, bb, off):
    for j in range(a.shape[0]):
        if _segment_blocked(a[j], b[j], A, bb, off):
            return True
    return False


@njit(cache=True)
def _collapsible(x, A, b, off):
    centre = np.zeros(x.shape[1])
    for j in range(x.shape[0]):
        centre += x[j]
    centre /= x.shape[0]
    for j in range(x.shape[0]):
        if _segment_blocked(x[j], centre, A, b, off):
            return False
    return True


@njit(cache=True)
def _nearest(nodes, count, x):
    best, arg = np.inf, -1
    for c in range(count):
        d = 0.0
        for j in range(x.shape[0]):
            for q in range(x.shape[1]):
                d += (nodes[c, j, q] - x[j, q]) ** 2
        if d < best:
            best, arg = d, c
    return arg


@njit(cache=True)
def _extend(nodes, count, level, A, b, off, corners, lo, hi, W, step, new, slides):
    """Grow the tree by one random move (see module doc); return the new count."""
    phi, eta = new.shape
    action = np.random.random()
    factor = 1.0
    if action < 0.3:
        # a random formation: uniform in the box, or (obstacle-based sampling for narrow
        # passages) every finger near a random vertex of the object
        target = np.empty((phi, eta))
        near_object = np.random.random() < 0.5
        for j in range(phi):
            v = np.random.randint(corners.shape[0])
            for q in range(eta):
                if near_object:
                    target[j, q] = corners[v, q] + np.random.normal(0.0, 0.1 * step)
                else:
                    target[j, q] = lo[q] + np.random.random() * (hi[q] - lo[q])
        i = _nearest(nodes, count, target)
        move = target - nodes[i]
        length = np.sqrt(np.sum(move * move))
        move *= min(1.0, step / max(length, 1e-300))
    else:
        i = np.random.randint(count)
        x = nodes[i]
        direction = np.random.normal(0.0, 1.0, eta)
        direction *= 0.25 * step / np.sqrt(np.sum(direction * direction))
        move = np.zeros((phi, eta))
        if action < 0.55:  # translate the whole formation: dispersion unchanged
            if slides.shape[0] > 0 and np.random.random() < 0.5:  # along an object edge
                e = np.random.randint(slides.shape[0])
                sign = 1.0 if np.random.random() < 0.5 else -1.0
                for q in range(eta):
                    direction[q] = sign * 0.25 * step * slides[e, q]
            for j in range(phi):
                move[j] = direction
        elif action < 0.75:  # move one finger
            move[np.random.randint(phi)] = direction
        else:  # spread or squeeze about the centroid
            factor = np.exp(np.random.uniform(-0.1, 0.1))
            centre = np.zeros(eta)
            for j in range(phi):
                centre += x[j]
            centre /= phi
            for j in range(phi):
                move[j] = (factor - 1.0) * (x[j] - centre)
    # repeat the move while it stays valid (long straight moves cross open space fast)
    here = nodes[i].copy()
    moved = False
    for _ in range(1 if action < 0.3 else 40):
        for j in range(phi):
            for q in range(eta):
                new[j, q] = here[j, q] + move[j, q]
        if _dispersion(new, W) > level or _move_blocked(here, new, A, b, off):
            break
        here[:, :] = new
        moved = True
        if action >= 0.75:  # spread/squeeze about the current centroid again
            centre = np.zeros(eta)
            for j in range(phi):
                centre += here[j]
            centre /= phi
            for j in range(phi):
                move[j] = (factor - 1.0) * (here[j] - centre)
    if not moved:
        return count
    new[:, :] = here
    nodes[count] = here
    return count + 1


@njit(cache=True)
def _connect(x, other, count, level, A, b, off, W, step):
    """Walk straight from x towards the nearest node of the other tree; True if it arrives."""
    target = other[_nearest(other, count, x)]
    here = x.copy()
    nxt = np.empty_like(x)
    for _ in range(1000):
        gap = target - here
        length = np.sqrt(np.sum(gap * gap))
        frac = min(1.0, step / max(length, 1e-300))
        for j in range(x.shape[0]):
            for q in range(x.shape[1]):
                nxt[j, q] = here[j, q] + frac * gap[j, q]
        if _dispersion(nxt, W) > level or _move_blocked(here, nxt, A, b, off):
            return False
        here[:, :] = nxt
        if frac >= 1.0:
            return True
    return False


@njit(cache=True)
def _search(start, level, A, b, off, corners, lo, hi, W, seed, iterations, step, slides):
    """Bidirectional search: a tree from ``start`` and one from collapsed formations."""
    np.random.seed(seed)
    phi, eta = start.shape
    if _collapsible(start, A, b, off):
        return True
    grow = np.empty((iterations + 1, phi, eta))
    goal = np.empty((iterations + 64, phi, eta))
    grow[0] = start
    n_grow = 1
    n_goal = 0
    point = np.empty((1, eta))
    while n_goal < 64:  # collapsed formations at random free points
        for q in range(eta):
            point[0, q] = lo[q] + np.random.random() * (hi[q] - lo[q])
        if not _segment_blocked(point[0], point[0] + 1e-9, A, b, off):
            for j in range(phi):
                goal[n_goal, j] = point[0]
            n_goal += 1
    new = np.empty((phi, eta))
    for it in range(iterations):
        if it % 2 == 0:
            before = n_grow
            n_grow = _extend(grow, n_grow, level, A, b, off, corners, lo, hi, W, step, new,
                             slides)
            if n_grow > before and (_collapsible(new, A, b, off)
                                    or _connect(new, goal, n_goal, level, A, b, off, W, step)):
                return True
        else:
            before = n_goal
            n_goal = _extend(goal, n_goal, level, A, b, off, corners, lo, hi, W, step, new,
                             slides)
            if n_goal > before and _connect(new, grow, n_grow, level, A, b, off, W, step):
                return True
    return False


def escapes(start: np.ndarray, level: float, pieces: list[ConvexPolytope], box: np.ndarray,
            dispersion: Dispersion, seed: int = 0, iterations: int = 20_000,
            step: float | None = None, slide: bool = False) -> bool:
    """True if the search from ``start`` reaches a collapsible formation at dispersion ≤ level.

    ``slide`` adds translations along the pieces' edges (see module doc).
    """
    A = np.vstack([p.A for p in pieces])
    b = np.concatenate([p.b for p in pieces])
    off = np.zeros(len(pieces) + 1, dtype=np.int64)
    off[1:] = np.cumsum([len(p.b) for p in pieces])
    size = float(np.max(box[1] - box[0]))
    corners = np.vstack([p.vertices for p in pieces])
    return bool(_search(np.asarray(start, dtype=float), float(level), A, b, off, corners,
                        np.asarray(box[0], float), np.asarray(box[1], float),
                        np.ascontiguousarray(dispersion.weights), seed, iterations,
                        0.08 * size if step is None else step,
                        _edge_directions(pieces) if slide else np.zeros((0, len(box[0])))))


def _edge_directions(pieces: list[ConvexPolytope]) -> np.ndarray:
    """Unit directions of the pieces' edges (vertex pairs on η − 1 common facets)."""
    out = []
    for p in pieces:
        scale = float(np.ptp(p.vertices, axis=0).max())
        on = np.abs(p.vertices @ p.A.T - p.b) <= 1e-9 * scale
        common = on.astype(int) @ on.T.astype(int)
        for i, j in zip(*np.nonzero(np.triu(common >= p.dimension - 1, 1)), strict=True):
            d = p.vertices[j] - p.vertices[i]
            out.append(d / np.linalg.norm(d))
    return np.array(out).reshape(-1, pieces[0].dimension)
