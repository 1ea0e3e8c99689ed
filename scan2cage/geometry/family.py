"""A shape family {P : P⁻ ⊆ P ⊆ P⁺}, its bounds held as unions of convex pieces."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scan2cage.errors import InvalidGeometry
from scan2cage.geometry.box_margin import BOX_MARGIN, BOX_MARGIN_RANGE, check_box_margin
from scan2cage.geometry.polytope import ConvexPolytope

__all__ = ["BOX_MARGIN", "BOX_MARGIN_RANGE", "ShapeFamily", "check_box_margin"]

@dataclass(frozen=True)
class ShapeFamily:
    """P⁻ (``inner``) and P⁺ (``outer``) as unions of convex polytopes in R^η.

    ``inner_shape`` / ``outer_shape`` keep the exact (hole-filled) source
    geometry the pieces came from: a shapely geometry in 2D, a trimesh mesh in
    3D. Builders of cell complexes may use them; the solver never does.
    ``notes`` records how the pieces were obtained (simplification losses, …)
    for reports.
    """

    dimension: int
    inner: tuple[ConvexPolytope, ...]
    outer: tuple[ConvexPolytope, ...]
    inner_shape: Any = None
    outer_shape: Any = None
    notes: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.inner:
            raise InvalidGeometry("the inner bound P⁻ is empty: nothing is known to be object")
        dims = {p.dimension for p in self.inner + self.outer}
        if dims != {self.dimension}:
            raise InvalidGeometry(f"mixed dimensions {sorted(dims)} in a family of dimension "
                                  f"{self.dimension}")

    @property
    def exact(self) -> bool:
        """True when P⁺ is P⁻ (the shape is known exactly)."""
        return self.outer is self.inner

    def bounding_box(self) -> np.ndarray:
        """(2, η) corners of the box around P⁺."""
        pts = np.vstack([p.vertices for p in self.outer])
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    @property
    def scale(self) -> float:
        """P⁺'s longest side: the scene's length unit (whatever the box margin)."""
        lo, hi = self.bounding_box()
        return float(np.max(hi - lo))

    def padded_box(self, margin: float) -> np.ndarray:
        """The box B: P⁺'s bounding box grown by ``margin`` × its longest side.

        Any margin > 0 gives the same caging answer in exact arithmetic
        (docs/design.md, 'A box is enough'), and the solver's tolerances are relative
        to P⁺'s size, not the box's. Rounding is not: a certified bound's rounding
        error grows with the box's coordinates, so margins outside
        ``BOX_MARGIN_RANGE`` are refused.
        """
        check_box_margin(margin)
        lo, hi = self.bounding_box()
        pad = margin * float(np.max(hi - lo))
        return np.stack([lo - pad, hi + pad])
