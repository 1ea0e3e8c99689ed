"""The solver's named numerical parameters (:mod:`~scan2cage.cage.solver`), on their own.

Kept apart from the compiled solver so the command line can show the defaults without
loading numba.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SolverOptions"]


@dataclass(frozen=True)
class SolverOptions:
    """Named numerical parameters of the solver; all are written into results.

    rel_tol: decisions "d < d*" use d < d* − rel_tol · scale² (scale = P⁺'s longest side,
    ``CellComplex.scale``: not the box's, so the box margin changes no decision).
    qp_rel_gap: a QP stops when its certified bounds agree to this relative gap.
    lazy: solve an edge only when its cheap lower bound could improve its target.
    method: "auto" (fast path for the pairwise dispersion, else OSQP), "fast" or "osqp".
    """

    rel_tol: float = 1e-9
    qp_rel_gap: float = 1e-10
    lazy: bool = True
    method: str = "auto"
