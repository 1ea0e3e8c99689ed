"""Tolerances shared by several modules, each written once (no imports: every floor uses it).

Both are relative, so that a scan in millimetres and one in metres decide alike.
"""

__all__ = ["REL_TOL", "ROUNDING_SLACK"]

#: Geometric decisions (a point in a cell, coincident or touching facets, a piece inside
#: another) are made to this × the size of what is decided on (P⁺'s or a mesh's longest side).
REL_TOL = 1e-9
#: A computed length a bound rests on is moved by this fraction of itself to the safe side
#: (a reach shrunk, a radius grown), so that float rounding can only make the bound looser.
ROUNDING_SLACK = 1e-9
