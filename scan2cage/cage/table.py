"""Cells and facets packed into flat arrays, the form the compiled kernels read.

Polytope ids ``0 .. n_cells-1`` are cells; ``n_cells + f`` is facet ``f``, and
after the complex's facets come its pinch contacts (``contacts.py``), which the
roadmap crosses like facets. Each polytope keeps unit-normal inequalities ``A x <= b``, at most one
equality ``e · x = d`` (facets lie in a hyperplane), its vertices (for support
functions) and a relative-interior point (a feasible start).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from scan2cage.cage.complex import CellComplex
from scan2cage.cage.contacts import pinch_contacts
from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.polytope import hull_inequalities

__all__ = ["PolytopeTable", "pack_complex"]


@dataclass(frozen=True)
class PolytopeTable:
    """Flat H- and V-representations of every cell and facet (see module docstring)."""

    dimension: int
    n_cells: int
    n_contacts: int  # pinch contacts, the last rows of facet_cells
    h_off: np.ndarray  # (P+1,) int64 row offsets into A, b
    A: np.ndarray  # (R, η)
    b: np.ndarray  # (R,)
    has_eq: np.ndarray  # (P,) bool
    eq_normal: np.ndarray  # (P, η)
    eq_offset: np.ndarray  # (P,)
    v_off: np.ndarray  # (P+1,) int64 row offsets into V
    V: np.ndarray  # (Vtot, η)
    center: np.ndarray  # (P, η) relative-interior point
    facet_cells: np.ndarray  # (m, 2) int64: the complex's facets, then its pinch contacts
    cell_facet_off: np.ndarray  # (n+1,) int64 offsets into cell_facets
    cell_facets: np.ndarray  # facet ids incident to each cell

    @property
    def n_polytopes(self) -> int:
        return len(self.has_eq)

    def translated(self, offset: np.ndarray) -> PolytopeTable:
        """The same polytopes moved by ``offset`` (x → x + offset).

        The solver centres the table on the box: its certificates cancel terms of the size
        of the coordinates squared, so far from the origin they would lose the digits of d*.
        """
        offset = np.asarray(offset, dtype=float)
        return replace(self, b=np.ascontiguousarray(self.b + self.A @ offset),
                       eq_offset=self.eq_offset + self.eq_normal @ offset,
                       V=np.ascontiguousarray(self.V + offset), center=self.center + offset)


def _facet_inequalities(verts: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inequalities of an (η−1)-polytope within its hyperplane, lifted back to R^η."""
    eta = verts.shape[1]
    # orthonormal basis of the hyperplane: the last η−1 left-singular vectors of the normal
    basis = np.linalg.svd(normal.reshape(eta, 1))[0][:, 1:]
    origin = verts.mean(axis=0)
    local = (verts - origin) @ basis
    a_local, b_local = hull_inequalities(local)
    a = a_local @ basis.T
    return a, b_local + a @ origin


def pack_complex(cx: CellComplex) -> PolytopeTable:
    """Pack ``cx``'s cells, facets and pinch contacts; facet hyperplanes come from their cells."""
    eta, n = cx.dimension, cx.n_cells
    rows_a: list[np.ndarray] = []
    rows_b: list[np.ndarray] = []
    verts: list[np.ndarray] = []
    has_eq, eq_n, eq_d, centers = [], [], [], []
    for cell in cx.cells:
        rows_a.append(cell.A)
        rows_b.append(cell.b)
        verts.append(cell.vertices)
        has_eq.append(False)
        eq_n.append(np.zeros(eta))
        eq_d.append(0.0)
        centers.append(cell.vertices.mean(axis=0))
    for f, ((a, _b), fv) in enumerate(zip(cx.facet_cells, cx.facet_vertices, strict=True)):
        fv = np.asarray(fv, dtype=float)
        # the facet lies on the cell-a inequality that all its vertices make tight
        cell = cx.cells[a]
        slack = np.abs(fv @ cell.A.T - cell.b).max(axis=0)
        k = int(np.argmin(slack))
        if slack[k] > 1e-6 * cx.scale:
            raise InvalidGeometry(f"facet {f} does not lie on a face of cell {a}")
        normal, offset = cell.A[k], float(np.mean(fv @ cell.A[k]))
        fa, fb = _facet_inequalities(fv, normal)
        rows_a.append(fa)
        rows_b.append(fb)
        verts.append(fv)
        has_eq.append(True)
        eq_n.append(normal)
        eq_d.append(offset)
        centers.append(fv.mean(axis=0))
    contacts = pinch_contacts(cx)
    for c in contacts:
        rows_a.append(c.A)
        rows_b.append(c.b)
        verts.append(c.vertices)
        has_eq.append(c.eq_normal is not None)
        eq_n.append(np.zeros(eta) if c.eq_normal is None else c.eq_normal)
        eq_d.append(c.eq_offset)
        centers.append(c.vertices.mean(axis=0))
    h_off = np.zeros(len(rows_a) + 1, dtype=np.int64)
    h_off[1:] = np.cumsum([len(r) for r in rows_b])
    v_off = np.zeros(len(verts) + 1, dtype=np.int64)
    v_off[1:] = np.cumsum([len(v) for v in verts])
    fc = np.asarray(cx.facet_cells, dtype=np.int64).reshape(-1, 2)
    fc = np.concatenate([fc, np.array([c.cells for c in contacts], dtype=np.int64).reshape(-1, 2)])
    incident = [[] for _ in range(n)]
    for f, (a, b) in enumerate(fc):
        incident[a].append(f)
        incident[b].append(f)
    cf_off = np.zeros(n + 1, dtype=np.int64)
    cf_off[1:] = np.cumsum([len(x) for x in incident])
    cell_facets = np.array([f for x in incident for f in x], dtype=np.int64)
    return PolytopeTable(
        dimension=eta,
        n_cells=n,
        n_contacts=len(contacts),
        h_off=h_off,
        A=np.ascontiguousarray(np.vstack(rows_a), dtype=float),
        b=np.ascontiguousarray(np.concatenate(rows_b), dtype=float),
        has_eq=np.array(has_eq, dtype=np.bool_),
        eq_normal=np.array(eq_n, dtype=float).reshape(-1, eta),
        eq_offset=np.array(eq_d, dtype=float),
        v_off=v_off,
        V=np.ascontiguousarray(np.vstack(verts), dtype=float),
        center=np.array(centers, dtype=float).reshape(-1, eta),
        facet_cells=fc,
        cell_facet_off=cf_off,
        cell_facets=cell_facets,
    )
