"""How much work ``cage`` takes on unasked: the sizes it simplifies, announces or refuses.

Kept apart from the solver (no imports) so the command line can state them in its help.
"""

__all__ = [
           "AUTO_SIMPLIFY_VERTICES",
           "AUTO_TOLERANCE",
           "MAX_ROADMAP_VERTICES",
           "RATE",
           "RUN_ROADMAP_VERTICES",
           "RUN_WIDEN_MAX",
           "RUN_WIDEN_STEP",
           "SAY_AFTER_S",
]

#: 2D bounds with more vertices than this (P⁻ and P⁺ together) are simplified by default:
#: the cells, and the solver's work with their square (φ = 2) or cube, follow the vertices
AUTO_SIMPLIFY_VERTICES = 400
#: (first, largest) default simplification tolerance as fractions of P⁺'s size: doubled
#: from the first until the bounds fit AUTO_SIMPLIFY_VERTICES
AUTO_TOLERANCE = (1e-3, 1.6e-2)
#: Most roadmap vertices (φ-tuples of cells) solved without a ceiling: beyond, the solver
#: runs for hours and holds gigabytes (cage --max-roadmap changes it)
MAX_ROADMAP_VERTICES = 20_000_000
#: ``run``/``batch`` widen a derived 2D simplification tolerance (never one the user set)
#: until the roadmap has at most this many vertices: about 20 s of solving at φ = 3 on one
#: core (a φ = 3 family of 193 cells has 1.2 million and took 80 s)
RUN_ROADMAP_VERTICES = 300_000
#: ... by this factor per step, up to this multiple of the derived tolerance
RUN_WIDEN_STEP = 2**0.5
RUN_WIDEN_MAX = 8.0
#: Roadmap vertices × fingers solved per second, measured on one core (φ = 2 and 3, pairwise)
RATE = 2e4
#: Solves estimated to take longer than this (seconds) are announced with their estimate
SAY_AFTER_S = 5.0
