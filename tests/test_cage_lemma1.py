"""Lemma 1 as a property: P⁻ ⊆ P implies d*_{P⁻}(x) ≤ d*_P(x) at every formation x."""

import numpy as np
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapes import star

from scan2cage.api import cage, family_from_polygons

radii = st.lists(st.floats(0.35, 1.0), min_size=5, max_size=8)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(radii=radii, grow=st.lists(st.floats(0.0, 0.4), min_size=8, max_size=8),
       seed=st.integers(0, 2**31 - 1), fingers=st.sampled_from([2, 3]))
def test_a_smaller_shape_never_has_a_larger_maximal_dispersion(radii, grow, seed, fingers):
    r = np.array(radii)
    smaller = star(r)
    larger = star(r + np.array(grow[: len(r)]))  # same angles, radii at least as large
    assert larger.covers(smaller)
    small = cage(family_from_polygons(smaller), fingers)
    large = cage(family_from_polygons(larger), fingers)
    rng = np.random.default_rng(seed)
    checked = 0
    while checked < 25:
        x = rng.uniform(-1.6, 1.6, size=(fingers, 2))
        if shapely.contains_xy(larger, x[:, 0], x[:, 1]).any():
            continue  # only formations valid for both shapes
        a, b = small.query(x).max_dispersion, large.query(x).max_dispersion
        assert a <= b + small.tolerance, (x, a, b)
        checked += 1
