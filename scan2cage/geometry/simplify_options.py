"""How a mesh becomes convex pieces (:mod:`~scan2cage.geometry.simplify`): its settings alone.

Kept apart from the heavy geometry so the command line can show the defaults without
loading trimesh, manifold3d and numba.
"""

from __future__ import annotations

from dataclasses import dataclass

from scan2cage.errors import InvalidInput

#: Fewest facets a convex piece may be given (a cube's six)
MIN_FACETS = 6


@dataclass(frozen=True)
class SimplifyOptions:
    """How a mesh becomes convex pieces; lengths are fractions of the mesh's longest side.

    ``threshold``, ``max_convex_hull``, ``seed``, ``resolution`` and ``mcts_iterations`` go
    to CoACD (concavity allowed in a part, most parts, surface samples of the concavity
    measure, tree-search iterations per cut). Resolution 1000 and 60 iterations (CoACD's
    own defaults: 2000 and 150) make CoACD 1.5–2.5× faster at no cost beyond the spread
    from one seed to the next: over seeds 0–2 the synthetic dumbbell gives 104/105/105
    cells (own defaults 82/82/105), the L-bracket 82/81/81 (82/84/139) with P⁻ losing
    16.5/21.6/24.5 % (16.5/35.2/22.7 %); boxes stay exact.
    ``max_facets`` bounds each piece's facets and ``detail`` is the
    smallest protrusion given a facet of its own (the cell count, hence the solver's
    time, grows with facets). ``margin`` is the clearance both bounds keep from the
    surface (robustness against rounding); ``max_grow`` the most a P⁺ plane moves out
    to close a gap before the gap is bisected (see ``outer_pieces``).
    A mesh of more than ``coacd_input_faces`` triangles is simplified (manifold3d, every
    surface moved by less than ``coacd_input_tolerance``; 0 turns it off) before CoACD
    sees it: CoACD's time grows with the mesh, and its parts only steer — both bounds
    are proved against the real mesh.
    """

    threshold: float = 0.05
    max_convex_hull: int = 8
    seed: int = 0
    resolution: int = 1000
    mcts_iterations: int = 60
    coacd_input_tolerance: float = 1e-3
    coacd_input_faces: int = 5000
    max_facets: int = 12
    detail: float = 2e-3
    margin: float = 1e-6
    max_grow: float = 1e-3

    def __post_init__(self) -> None:
        if not 0 < self.threshold <= 1:
            raise InvalidInput(f"CoACD threshold must be in (0, 1], got {self.threshold}")
        if self.max_convex_hull != -1 and self.max_convex_hull < 1:
            raise InvalidInput(f"max_convex_hull must be -1 (no limit) or at least 1, got "
                               f"{self.max_convex_hull}")
        if self.resolution < 100 or self.mcts_iterations < 1:
            raise InvalidInput(f"CoACD resolution must be at least 100 and mcts_iterations at "
                               f"least 1, got {self.resolution} and {self.mcts_iterations}")
        if self.max_facets < MIN_FACETS:
            raise InvalidInput(f"max_facets must be at least {MIN_FACETS} facets per piece, "
                               f"got {self.max_facets}")
        for name in ("detail", "margin", "max_grow", "coacd_input_tolerance"):
            if not 0 <= getattr(self, name) < 0.5:
                raise InvalidInput(f"{name} must be a fraction in [0, 0.5) of the mesh's size, "
                                   f"got {getattr(self, name)}")
        if not self.margin > 0:
            raise InvalidInput("margin must be positive (it absorbs rounding)")
