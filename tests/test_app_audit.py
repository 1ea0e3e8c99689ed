"""The soundness audit: it passes sound families, catches unsound ones, and measures the yield.

The reference is the analytic dumbbell (two unit squares joined by a bar of
width 0.2): two fingers pinching the bar are caged up to d* = H² = 1.
"""

from __future__ import annotations

import pytest
import shapely
from shapely.geometry import box

from scan2cage.api import cage, family_from_polygons
from scan2cage.app.audit import audit_planar
from scan2cage.report.verdict import failure_summary

TRUTH = shapely.union_all([box(0, 0, 1, 1), box(2, 0, 3, 1), box(0.9, 0.4, 2.1, 0.6)])


def _solve(shape):
    return cage(family_from_polygons(shape), 2)


def _family(inner, outer):
    return cage(family_from_polygons(inner, outer), 2)


def test_a_sound_family_passes_and_keeps_part_of_the_true_margin():
    inner, outer = TRUTH.buffer(-0.03, join_style="mitre"), TRUTH.buffer(0.03, join_style="mitre")
    fam = _family(inner, outer)
    audit, true_map = audit_planar(fam, TRUTH, _solve, bounds={"family": (inner, outer)},
                                   samples=6)
    assert audit.passed and not audit.failures
    assert audit.formations_checked >= 1 + 3  # the representative and sampled formations
    assert audit.true_sets == 1 and audit.true_sets_found == 1
    assert [round(s.max_dispersion, 6) for s in true_map.caging_sets] == [1.0]  # d* = H²
    # the family's fingers sit outside P⁺ and its P⁻ is smaller: a smaller margin
    assert 0 < audit.margin_kept[0] < 1
    assert audit.containment["family"] == {"inner_outside_truth": 0.0,
                                           "truth_outside_outer": 0.0}


def test_claims_from_an_inner_bound_bigger_than_the_truth_are_caught():
    # heads 1.4 wide instead of 1: the 'family' believes fingers must open wider to escape
    fat = shapely.union_all([box(-0.2, -0.2, 1.2, 1.2), box(1.8, -0.2, 3.2, 1.2),
                             box(0.9, 0.4, 2.1, 0.6)])
    fam = _family(fat, fat.buffer(0.01, join_style="mitre"))
    assert fam.caging_sets[0].max_dispersion > 1.5  # ≈ 1.4², against the true 1
    audit, _ = audit_planar(fam, TRUTH, _solve, samples=4)
    assert not audit.passed
    broken = audit.failures[0]
    assert broken["claimed_max_dispersion"] > broken["true_max_dispersion"] + 0.5
    assert "broken caging claim" in failure_summary(audit.to_dict())


def test_bounds_that_miss_the_truth_fail_even_without_caging_sets():
    too_big = TRUTH.buffer(0.05)
    too_small_outer = TRUTH.buffer(-0.05)
    audit, _ = audit_planar(None, TRUTH, _solve,
                            bounds={"carved": (too_big, too_big.buffer(0.1)),
                                    "simplified": (too_small_outer.buffer(-0.01),
                                                   too_small_outer)},
                            surface_tolerance=1e-3)
    assert not audit.passed and audit.formations_checked == 0 and not audit.failures
    c = audit.containment
    assert c["carved"]["inner_outside_truth"] > audit.bounds_tolerance
    assert c["simplified"]["truth_outside_outer"] > audit.bounds_tolerance
    text = failure_summary(audit.to_dict())
    assert "carved bounds miss the truth" in text and "simplified bounds" in text


def test_the_surface_tolerance_allows_the_truths_own_polygon_error():
    audit, _ = audit_planar(None, TRUTH, _solve, bounds={"b": (TRUTH.buffer(1e-4), TRUTH)},
                            surface_tolerance=2e-4)
    assert audit.passed  # 1e-4 × perimeter sticks out: within 2e-4 × perimeter


@pytest.mark.parametrize("tolerance", [0.0, 0.01])
def test_claims_at_the_exact_value_pass_via_the_exact_truth(tolerance):
    """P⁻ = P⁺ = truth claims exactly the true d*; against the truth simplified inside
    (smaller d*) they look broken, so they are checked again on the exact truth."""
    exact = _solve(TRUTH)
    audit, checked = audit_planar(exact, TRUTH, _solve, truth_tolerance=tolerance, samples=3)
    assert audit.passed
    if tolerance:
        assert audit.rechecked_exact >= 1
        assert checked.caging_sets[0].max_dispersion < exact.caging_sets[0].max_dispersion
    else:
        assert audit.rechecked_exact == 0


def test_a_family_that_fills_the_objects_hole_is_sound_only_as_the_solver_sees_it():
    """Caging fills holes (a finger in a hole never gets there), so a family's P⁻ may cover
    a hole of the object: the audit compares such a pair with the holes filled, and the
    bounds as carved exactly. A P⁻ bridging into real free space still fails either way."""
    ring = box(0, 0, 1, 1).difference(box(0.3, 0.3, 0.7, 0.7))
    covers_hole = box(0.05, 0.05, 0.95, 0.95)
    kwargs = {"samples": 0}
    none = cage(family_from_polygons(box(0, 0, 1, 1)), 2)  # no caging set: bounds only
    exact, _ = audit_planar(none, ring, _solve, bounds={"family": (covers_hole, ring)},
                            **kwargs)
    assert not exact.passed
    assert exact.containment["family"]["inner_outside_truth"] == pytest.approx(0.16)
    filled, _ = audit_planar(none, ring, _solve, bounds={"family": (covers_hole, ring)},
                             filled=("family",), **kwargs)
    assert filled.passed and filled.containment["family"]["inner_outside_truth"] == 0
    assert filled.holes_filled == ("family",) and exact.holes_filled == ()
    bridging = box(0.05, 0.05, 1.2, 0.95)  # sticks out of the ring's outside
    leak, _ = audit_planar(none, ring, _solve, bounds={"family": (bridging, ring)},
                           filled=("family",), **kwargs)
    assert not leak.passed
    assert leak.containment["family"]["inner_outside_truth"] == pytest.approx(0.18)
