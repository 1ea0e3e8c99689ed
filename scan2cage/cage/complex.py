"""The solver's input: convex cells covering the box minus P⁻, and the facets they share.

The roadmap does not know where the cells came from (2D triangulation, 3D
decomposition, a test's hand-made cells); it relies only on this contract:

* every cell is a closed, full-dimensional convex polytope inside ``box``;
  cells have disjoint interiors and together cover ``box`` minus the interior
  of P⁻;
* every cell lies wholly inside P⁺ or wholly outside it (``inside_outer``),
  so the boundary of P⁺ runs along cell facets (the paper's Prop. 7);
* ``facet_cells[f] = (a, b)`` lists each pair of cells whose intersection
  has positive (η−1)-measure exactly once, with ``facet_vertices[f]`` the
  vertices of that intersection. Cells touching in a lower-dimensional face
  share no facet; the table adds the pinches among those contacts
  (``contacts.py``; docs/design.md, 'One finger at a time').
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.polytope import ConvexPolytope

__all__ = ["CellComplex"]


@dataclass(frozen=True)
class CellComplex:
    """Convex cells of the free workspace inside the box B (see module docstring)."""

    dimension: int
    cells: tuple[ConvexPolytope, ...]
    inside_outer: np.ndarray  # (n,) bool
    facet_cells: np.ndarray  # (m, 2) int, a < b
    facet_vertices: tuple[np.ndarray, ...]  # m arrays of shape (k_f, η)
    box: np.ndarray  # (2, η): lower and upper corner
    scene_scale: float | None = None  # P⁺'s longest side, when the builder knows P⁺

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def n_facets(self) -> int:
        return len(self.facet_vertices)

    @property
    def scale(self) -> float:
        """The length unit that tolerances are relative to: the scene's (P⁺'s longest side)
        when known, else the box's longest side.

        The scene's, not the box's, so that the box margin does not change any decision
        (the answer is the same for every margin, docs/design.md, 'A box is enough').
        """
        if self.scene_scale is not None:
            return float(self.scene_scale)
        return float(np.max(self.box[1] - self.box[0]))

    def validate(self, rel_tol: float = 1e-7) -> None:
        """Check the contract cheaply; raise InvalidGeometry naming the first broken rule."""
        eta, n = self.dimension, self.n_cells
        tol = rel_tol * self.scale
        if len(self.inside_outer) != n:
            raise InvalidGeometry(f"inside_outer has {len(self.inside_outer)} flags for {n} cells")
        for i, cell in enumerate(self.cells):
            if cell.dimension != eta:
                raise InvalidGeometry(f"cell {i} is in R^{cell.dimension}, expected R^{eta}")
            v = cell.vertices
            if (v < self.box[0] - tol).any() or (v > self.box[1] + tol).any():
                raise InvalidGeometry(f"cell {i} reaches outside the box")
        fc = np.asarray(self.facet_cells)
        if fc.shape != (self.n_facets, 2) or (fc[:, 0] >= fc[:, 1]).any():
            raise InvalidGeometry("facet_cells must be (m, 2) pairs with a < b")
        if len({tuple(p) for p in fc.tolist()}) != len(fc):
            raise InvalidGeometry("a pair of cells is listed as sharing more than one facet")
        for f, ((a, b), verts) in enumerate(zip(fc, self.facet_vertices, strict=True)):
            for c in (a, b):
                if not self.cells[c].contains(verts, tol).all():
                    raise InvalidGeometry(f"facet {f} is not on the boundary of cell {c}")
