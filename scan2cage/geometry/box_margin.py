"""The box B around P⁺: its default margin and the range the solver is checked for.

Kept apart from the geometry so the command line can show and check it without loading
scipy.
"""

from __future__ import annotations

from scan2cage.errors import InvalidInput

__all__ = ["BOX_MARGIN", "BOX_MARGIN_RANGE", "check_box_margin"]

# The box margins (× P⁺'s longest side) the solver is checked for: every margin gives the
# same answer, but a certified lower bound's rounding error grows with the box's coordinates
# (at 1000 a 3D d* came out 4e-12 above its closed form, past the kernels' 1e-12 cut; at 1e6
# the planar arrangement's tolerances swallow the object), and slivers of box thinner than
# 1e-3 of the object only make the cells degenerate.
BOX_MARGIN_RANGE = (1e-3, 10.0)
#: The default box margin (× P⁺'s longest side).
BOX_MARGIN = 0.15


def check_box_margin(margin: float) -> float:
    """``margin`` if it lies in ``BOX_MARGIN_RANGE``; InvalidInput saying why otherwise."""
    lo, hi = BOX_MARGIN_RANGE
    if not lo <= margin <= hi:  # also refuses NaN
        raise InvalidInput(f"box margin must be between {lo:g} and {hi:g} (× P⁺'s size), got "
                           f"{margin:g}: all margins give the same answer, and outside this range "
                           f"rounding (a huge box) or slivers (a thin one) would change it")
    return margin
