"""The ``ring`` dispersion (neighbours on a cycle) through the OSQP path."""

import numpy as np
import pytest
from shapes import dumbbell

from scan2cage.api import build_complex, cage, family_from_polygons
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.reference import reference_dstar
from scan2cage.cage.solver import solve


def test_ring_of_three_is_the_pairwise_dispersion():
    family = family_from_polygons(dumbbell())
    ring = cage(family, fingers=3, dispersion="ring")
    pair = cage(family, fingers=3)
    assert [s.max_dispersion for s in ring.caging_sets] == pytest.approx(
        [s.max_dispersion for s in pair.caging_sets], rel=1e-9)


def test_ring_of_four_equals_the_reference_with_ordered_fingers():
    cx = build_complex(family_from_polygons(dumbbell()))
    disp = make_dispersion("ring", 4)
    assert not disp.symmetric
    cm = solve(cx, disp)
    assert cm.stats["method"] == "osqp" and not cm.symmetric
    assert cm.stats["qp_unsolved_fell_back"] == 0
    ref, _ = reference_dstar(cx, disp)
    for v, d_ref in ref.items():
        i = cm._vertex_index(v)
        assert cm.dstar[i] <= d_ref * (1 + 1e-8) + 1e-9  # OSQP's objective is good to ~1e-9
        assert cm.dstar[i] == pytest.approx(d_ref, rel=1e-6, abs=1e-9)
    # the ring only penalises neighbours: for any formation it is at most the pairwise value
    x = np.array([[1.5, 0.7], [1.7, 0.7], [1.6, 0.2], [1.4, 0.2]])
    assert disp(x) <= make_dispersion("pairwise", 4)(x)
