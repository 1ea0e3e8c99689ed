"""Reported cages hold against an independent escape search (tests/escape.py).

Below d* (by 2% of the margin d* − d_min) no escape may exist for the first
three caging sets, against P⁻ and against P⁺ (a found path would disprove the
cage); 25% of the margin above d* the same search must find the way out of the
widest cage (so it is strong enough to matter; for narrow cages with other
escape routes it needs more headroom and is not asked).
"""

import pytest
import shapely
from escape import escapes
from shapely.geometry import box
from shapes import dumbbell, u_shape

from scan2cage.api import cage, family_from_polygons

CASES = {
    "dumbbell-2": (dumbbell(1.0, 0.3, 1.0), None, 2),
    "u-2": (u_shape(), None, 2),
    "dumbbell-3": (dumbbell(1.0, 0.3, 1.0), None, 3),
    "uncertain-u-2": (u_shape(), shapely.union_all([u_shape(), box(0.0, 2.4, 1.0, 3.0)]), 2),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_no_escape_below_dstar_and_an_escape_just_above(name):
    inner, outer, fingers = CASES[name]
    family = family_from_polygons(inner, outer)
    result = cage(family, fingers)
    assert result.caging_sets
    for k, s in enumerate(result.caging_sets[:3]):
        margin = s.max_dispersion - s.min_dispersion
        below = s.max_dispersion - 0.02 * margin
        for seed in range(3):
            for obstacle in (family.inner, family.outer):  # P⁻ and the largest shape P⁺
                assert not escapes(s.representative, below, list(obstacle), result.box,
                                   result.dispersion, seed)
        if k == 0:  # the widest cage: the search must find the way out just above d*
            above = s.max_dispersion + 0.25 * margin
            assert escapes(s.representative, above, list(family.inner), result.box,
                           result.dispersion, seed=0)
