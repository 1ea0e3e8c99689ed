"""The solved cage map: caging sets of a family and queries about any formation."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scan2cage.cage.dispersion import DISPERSIONS, Dispersion, make_dispersion
from scan2cage.errors import InvalidInput
from scan2cage.tolerances import REL_TOL

__all__ = ["CageMap", "CagingSet", "QueryResult"]


@dataclass(frozen=True)
class CagingSet:
    """One caging set for the family; dispersions in squared input units.

    Every formation connected to ``representative`` with dispersion below
    ``max_dispersion`` (and no finger in P⁺) cages every shape of the family.
    When ``at_least`` is true the true maximal dispersion is ≥ ``max_dispersion``
    (the solver stopped at the ceiling).
    """

    id: int
    max_dispersion: float
    min_dispersion: float
    representative: np.ndarray  # (φ, η) least-dispersion formation
    vertices: int  # roadmap vertices (multisets of cells) in the set
    at_least: bool = False

    @property
    def margin(self) -> float:
        """How much looser than its representative a formation of this set may get."""
        return self.max_dispersion - self.min_dispersion

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "max_dispersion": self.max_dispersion,
            "max_dispersion_at_least": self.at_least,
            "min_dispersion": self.min_dispersion,
            "margin": self.margin,
            "representative": self.representative.tolist(),
            "vertices": self.vertices,
        }


@dataclass(frozen=True)
class QueryResult:
    """The answer about one formation (see ``CageMap.query``)."""

    dispersion: float
    max_dispersion: float | None
    max_dispersion_at_least: bool
    valid: bool
    caging: bool
    caging_set: int | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``max_dispersion`` None means a finger inside P⁻, or (with
        ``max_dispersion_at_least``) no escape at any dispersion (d* = +∞)."""
        unbounded = self.max_dispersion is not None and not math.isfinite(self.max_dispersion)
        return {
            "dispersion": self.dispersion,
            "max_dispersion": None if unbounded else self.max_dispersion,
            "max_dispersion_at_least": self.max_dispersion_at_least,
            "valid": self.valid,
            "caging": self.caging,
            "caging_set": self.caging_set,
        }


@dataclass(frozen=True)
class CageMap:
    """d* of every roadmap vertex, the caging sets, and what is needed to answer queries.

    d* here is d*_{P⁻} (a certified lower bound of it); a formation is valid for
    the family only if no finger lies in P⁺ (Theorem 1). Decisions "d < d*" are
    taken as d < d* − ``tolerance``.
    """

    dimension: int
    dispersion: Dispersion
    box: np.ndarray  # (2, η)
    cell_A: np.ndarray  # (R, η) inequalities of the cells, for point location
    cell_b: np.ndarray
    cell_off: np.ndarray  # (n+1,)
    inside_outer: np.ndarray  # (n,) bool
    symmetric: bool
    vertices: np.ndarray  # (N, φ) cell tuples
    ranks: np.ndarray  # (N,) sorted
    dstar: np.ndarray  # (N,) +inf where not reached below the ceiling
    set_of_vertex: np.ndarray  # (N,) caging set id or −1
    ceiling: float  # +inf when none
    tolerance: float
    scale: float  # the scene's length unit (P⁺'s longest side) point location is relative to
    caging_sets: tuple[CagingSet, ...]
    stats: dict[str, Any] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def fingers(self) -> int:
        return self.dispersion.fingers

    @property
    def n_cells(self) -> int:
        return len(self.inside_outer)

    def validate(self) -> None:
        """Check that the arrays fit together: shapes, dtypes, ranges and finite values.

        A map read from a file may be damaged; checked here, a damaged one is refused
        (InvalidInput naming the first broken rule) instead of answering queries wrongly.
        """
        eta = self.dimension
        if eta not in (2, 3):
            raise InvalidInput(f"dimension {eta!r}, expected 2 or 3")
        if self.dispersion.name not in DISPERSIONS:
            raise InvalidInput(f"unknown dispersion {self.dispersion.name!r}")
        w = _array("weights", self.dispersion.weights, np.float64, 2)
        phi = w.shape[0]
        if w.shape != (phi, phi) or phi < 2 or not np.array_equal(
                w, make_dispersion(self.dispersion.name, phi).weights):
            raise InvalidInput(f"weights of shape {w.shape} are not the {self.dispersion.name} "
                               f"dispersion's")
        if self.symmetric != self.dispersion.symmetric:
            raise InvalidInput("the symmetric flag disagrees with the dispersion")
        box = _array("box", self.box, np.float64, 2, finite=True)
        if box.shape != (2, eta) or not (box[0] < box[1]).all():
            raise InvalidInput(f"box of shape {box.shape} is not a (2, {eta}) lower/upper corner "
                               f"pair")
        inside = _array("inside_outer", self.inside_outer, np.bool_, 1)
        n = len(inside)
        off = _array("cell_off", self.cell_off, np.int64, 1)
        if n < 1 or off.shape != (n + 1,) or off[0] != 0 or (np.diff(off) < eta + 1).any():
            raise InvalidInput(f"cell_off of shape {off.shape} does not delimit {n} cells of at "
                               f"least {eta + 1} inequalities each")
        rows = int(off[-1])
        if _array("cell_A", self.cell_A, np.float64, 2, finite=True).shape != (rows, eta):
            raise InvalidInput(f"cell_A has shape {self.cell_A.shape}, expected ({rows}, {eta})")
        if _array("cell_b", self.cell_b, np.float64, 1, finite=True).shape != (rows,):
            raise InvalidInput(f"cell_b has shape {self.cell_b.shape}, expected ({rows},)")
        verts = _array("vertices", self.vertices, np.int64, 2)
        m = len(verts)
        if verts.shape[1] != phi or (verts < 0).any() or (verts >= n).any():
            raise InvalidInput(f"vertices of shape {verts.shape} are not {phi}-tuples of cells "
                               f"0..{n - 1}")
        ranks = _array("ranks", self.ranks, np.int64, 1)
        if ranks.shape != (m,) or (np.diff(ranks) <= 0).any() or (ranks < 0).any():
            raise InvalidInput(f"ranks of shape {ranks.shape} are not {m} increasing ranks")
        dstar = _array("dstar", self.dstar, np.float64, 1)
        if dstar.shape != (m,):
            raise InvalidInput(f"dstar has shape {dstar.shape}, expected ({m},)")
        if not (dstar >= 0).all():  # +inf (never escapes) is a value, NaN is not
            raise InvalidInput("dstar holds NaN or negative values")
        k = len(self.caging_sets)
        sov = _array("set_of_vertex", self.set_of_vertex, np.int64, 1)
        if sov.shape != (m,) or (sov < -1).any() or (sov >= k).any():
            raise InvalidInput(f"set_of_vertex of shape {sov.shape} is not {m} set ids in "
                               f"-1..{k - 1}")
        if np.isnan(self.ceiling) or not self.ceiling > 0:
            raise InvalidInput(f"ceiling {self.ceiling!r} is not positive")
        if not (np.isfinite(self.tolerance) and self.tolerance >= 0):
            raise InvalidInput(f"tolerance {self.tolerance!r} is not a finite number ≥ 0")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise InvalidInput(f"scale {self.scale!r} is not a finite positive length")
        members = np.bincount(sov[sov >= 0], minlength=k)
        for i, cs in enumerate(self.caging_sets):
            rep = np.asarray(cs.representative)
            if (cs.id != i or not np.isfinite(cs.min_dispersion)
                    or not 0 <= cs.min_dispersion <= cs.max_dispersion
                    or rep.shape != (phi, eta) or not np.isfinite(rep).all()
                    or cs.vertices != members[i]):
                raise InvalidInput(f"caging set {i} does not fit the map (its id, dispersions, "
                                   f"representative or vertex count)")

    def _cells_of(self, point: np.ndarray) -> list[int]:
        tol = REL_TOL * self.scale
        inside = (self.cell_A @ point <= self.cell_b + tol)
        ok = np.logical_and.reduceat(inside, self.cell_off[:-1])
        return [int(i) for i in np.flatnonzero(ok)]

    def _vertex_index(self, cells: tuple[int, ...]) -> int:
        t = sorted(cells) if self.symmetric else list(cells)
        n = self.n_cells
        if self.symmetric:
            rank = sum(math.comb(c + k, k + 1) for k, c in enumerate(t))
        else:
            rank = sum(c * n**k for k, c in enumerate(t))
        i = int(np.searchsorted(self.ranks, rank))
        return i if i < len(self.ranks) and self.ranks[i] == rank else -1

    def query(self, formation: np.ndarray) -> QueryResult:
        """d(x), d*(x) = max(d(x), d*(C_x)) and the caging set of formation x (φ×η).

        Fingers outside the box are projected onto it (docs/design.md, 'A box is
        enough'). A finger inside P⁻ makes x invalid with no d*; a finger in P⁺ (or
        on its boundary) makes it invalid for the family.
        """
        x = np.asarray(formation, dtype=float)
        if x.shape != (self.fingers, self.dimension) or not np.isfinite(x).all():
            raise InvalidInput(f"a formation needs {self.fingers} finite points in "
                               f"R^{self.dimension}, got shape {x.shape}")
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused just below
            d = self.dispersion(x)
        if not math.isfinite(d):
            raise InvalidInput(f"the formation's dispersion overflows a float: coordinates up "
                               f"to {np.abs(x).max():g} are too large")
        xb = np.clip(x, self.box[0], self.box[1])
        candidates = [self._cells_of(p) for p in xb]
        if any(not c for c in candidates):
            return QueryResult(d, None, False, False, False, None)
        valid = not any(self.inside_outer[c].any() for c in candidates)
        best, best_index = np.inf, -1
        for combo in itertools.product(*candidates):
            i = self._vertex_index(combo)
            value = self.ceiling if i < 0 else min(float(self.dstar[i]), self.ceiling)
            if value < best:
                best, best_index = value, i
        at_least = best >= self.ceiling
        dstar = max(d, best)
        set_id = int(self.set_of_vertex[best_index]) if best_index >= 0 else -1
        caging = bool(valid and set_id >= 0 and d < best - self.tolerance)
        return QueryResult(d, dstar, bool(at_least), valid, caging, set_id if caging else None)

    def max_dispersion(self, formation: np.ndarray) -> float | None:
        """d*(x) for formation x (None when a finger is inside P⁻)."""
        return self.query(formation).max_dispersion

    def caging_set(self, formation: np.ndarray) -> int | None:
        """The id of the caging set holding x, or None."""
        return self.query(formation).caging_set


def _array(name: str, a: np.ndarray, dtype: type, ndim: int, finite: bool = False) -> np.ndarray:
    """``a`` if it is an ndarray of ``dtype`` with ``ndim`` axes (and finite); else InvalidInput."""
    if not isinstance(a, np.ndarray) or a.dtype != dtype or a.ndim != ndim:
        raise InvalidInput(f"{name} is {getattr(a, 'dtype', type(a).__name__)} with "
                           f"{getattr(a, 'ndim', '?')} axes, expected {np.dtype(dtype)} with "
                           f"{ndim}")
    if finite and not np.isfinite(a).all():
        raise InvalidInput(f"{name} holds non-finite values")
    return a
