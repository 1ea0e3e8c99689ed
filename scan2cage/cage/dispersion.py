"""Dispersions: convex, rigid-motion-invariant measures of how loose a formation is.

All here are weighted pairwise quadratics d(x) = Σ_{j<k} w_jk ‖x_j − x_k‖², in
squared input units. ``pairwise`` (all weights 1) is the paper's; it is
invariant under relabelling fingers, so the roadmap uses multisets and the
η-dimensional fast path. Others (``ring``: neighbours on a cycle) go through
OSQP with ordered finger tuples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scan2cage.errors import InvalidInput

__all__ = ["DISPERSIONS", "Dispersion", "make_dispersion"]

DISPERSIONS = ("pairwise", "ring")


@dataclass(frozen=True)
class Dispersion:
    """A weighted pairwise quadratic dispersion for φ fingers."""

    name: str
    weights: np.ndarray  # (φ, φ) symmetric, zero diagonal, ≥ 0

    @property
    def fingers(self) -> int:
        return int(self.weights.shape[0])

    @property
    def symmetric(self) -> bool:
        """True when every pair has the same weight (fingers are interchangeable)."""
        off = self.weights[~np.eye(self.fingers, dtype=bool)]
        return bool(np.all(off == off[0]))

    @property
    def is_pairwise(self) -> bool:
        """All weights 1: the paper's dispersion, solved by the fast path."""
        return self.symmetric and bool(self.weights[0, 1] == 1.0)

    def opening(self, dispersion: float) -> float:
        """The dispersion as a length: √(d / Σ_{j<k} w_jk), the root mean square distance
        between the finger pairs it sums (for two fingers, the distance between them).

        >>> round(make_dispersion("pairwise", 3).opening(3.0), 12)
        1.0
        """
        total = 0.5 * float(self.weights.sum())
        return float(np.sqrt(max(dispersion, 0.0) / total))

    @property
    def opening_meaning(self) -> str:
        """What :meth:`opening` measures, in words for reports."""
        if self.fingers == 2:
            return "the distance between the two fingers"
        pairs = "all finger pairs" if self.name == "pairwise" else "neighbouring fingers"
        return f"the root mean square distance between {pairs}"

    def __call__(self, formation: np.ndarray) -> float:
        """Dispersion of a (φ, η) formation.

        >>> make_dispersion("pairwise", 3)(np.array([[0, 0], [1, 0], [0, 1.0]]))
        4.0
        """
        x = np.asarray(formation, dtype=float)
        diff = x[:, None, :] - x[None, :, :]
        return float(0.5 * np.sum(self.weights * np.sum(diff * diff, axis=2)))


def make_dispersion(name: str, fingers: int) -> Dispersion:
    """The named dispersion for ``fingers`` ≥ 2 fingers."""
    if fingers < 2:
        raise InvalidInput(f"fingers must be a whole number of at least 2, got {fingers}")
    if name == "pairwise":
        w = np.ones((fingers, fingers)) - np.eye(fingers)
    elif name == "ring":
        w = np.zeros((fingers, fingers))
        for k in range(fingers):
            j = (k + 1) % fingers
            w[k, j] = w[j, k] = 1.0
    else:
        raise InvalidInput(f"unknown dispersion {name!r}; expected one of {', '.join(DISPERSIONS)}")
    return Dispersion(name, w)
