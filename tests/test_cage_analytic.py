"""Caging sets on shapes whose answer is known in closed form (paper §II–IV)."""

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon, box
from shapes import dumbbell, random_convex, u_shape

from scan2cage.api import cage, family_from_polygons


@pytest.mark.parametrize(("head", "bar", "length"), [(1.0, 0.3, 1.0), (1.0, 0.3, 3.0),
                                                     (2.0, 0.5, 0.7), (0.5, 0.2, 2.0)])
def test_two_fingers_around_a_dumbbell_bar_have_dstar_head_squared(head, bar, length):
    result = cage(family_from_polygons(dumbbell(head, bar, length)), fingers=2)
    assert len(result.caging_sets) == 1
    s = result.caging_sets[0]
    assert s.max_dispersion == pytest.approx(head**2, rel=1e-9)
    assert s.min_dispersion == pytest.approx(bar**2, rel=1e-9)
    top, bottom = sorted(s.representative, key=lambda p: -p[1])
    assert top[1] == pytest.approx((head + bar) / 2)
    assert bottom[1] == pytest.approx((head - bar) / 2)
    assert head < top[0] < head + length


@pytest.mark.parametrize("seed", range(8))
def test_a_convex_polygon_is_never_caged_by_two_fingers(seed):
    poly = random_convex(np.random.default_rng(seed))
    assert cage(family_from_polygons(poly), fingers=2).caging_sets == ()


def test_u_shape_two_fingers_across_the_base():
    # One finger inside the U, one below its base (wall 1): the least formation
    # presses both against the base (d = 1). To escape, the lower finger must
    # round a bottom corner while the upper one is at best at the inner corner
    # (1, 1) or (2, 1): d* = 1² + 1² = 2. Climbing the walls side by side only
    # needs d = 1, but reaching that position costs 2 first.
    result = cage(family_from_polygons(u_shape(width=3.0, height=3.0, wall=1.0)), fingers=2)
    assert len(result.caging_sets) == 1
    best = result.caging_sets[0]
    inside, below = sorted(best.representative, key=lambda p: -p[1])
    assert inside[1] == pytest.approx(1.0) and below[1] == pytest.approx(0.0)
    assert 1.0 < inside[0] < 2.0
    assert best.min_dispersion == pytest.approx(1.0, rel=1e-9)
    assert best.max_dispersion == pytest.approx(2.0, rel=1e-9)


def test_outer_equal_to_inner_is_the_exact_shape_answer():
    shape = dumbbell(1.0, 0.3, 1.5)
    exact = cage(family_from_polygons(shape), fingers=3)
    family = cage(family_from_polygons(shape, shape), fingers=3)
    assert len(exact.caging_sets) == len(family.caging_sets) > 0
    for a, b in zip(exact.caging_sets, family.caging_sets, strict=True):
        assert a.max_dispersion == pytest.approx(b.max_dispersion, rel=1e-9)
        assert a.min_dispersion == pytest.approx(b.min_dispersion, rel=1e-9)


def test_a_polygon_with_a_hole_behaves_as_if_filled():
    ring = Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (3, 1), (3, 3), (1, 3)]])
    filled = box(0, 0, 4, 4)
    a = cage(family_from_polygons(ring), fingers=3)
    b = cage(family_from_polygons(filled), fingers=3)
    assert [s.max_dispersion for s in a.caging_sets] == pytest.approx(
        [s.max_dispersion for s in b.caging_sets], rel=1e-9)
    # a formation with a finger in the hole is not valid
    q = a.query(np.array([[2.0, 2.0], [5.0, 2.0], [-1.0, 2.0]]))
    assert not q.valid and not q.caging


def test_uncertainty_only_removes_caging_sets():
    # a dumbbell whose bar region is unknown (P⁺ fills the gap): no finger may stand there
    inner = dumbbell(1.0, 0.3, 1.0)
    outer = shapely.union_all([inner, box(1.0, 0.0, 2.0, 1.0)])
    exact = cage(family_from_polygons(inner), fingers=2)
    uncertain = cage(family_from_polygons(inner, outer), fingers=2)
    assert exact.caging_sets and not uncertain.caging_sets
