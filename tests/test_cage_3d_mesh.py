"""3D caging through the real mesh path: a PLY file → load_family (CoACD, proved pieces) → cage.

A bar of regular n-gon cross-section (circumradius 0.2, 1 long, along x)
between two box heads (0.2 × 1.2 × 1.2): heads this large never let a ring of
three fingers slide off the bar, so the 3D caging sets are the cross-section's
planar ones (tests/test_cage_3d.py shows it for hand-built pieces). CoACD cuts
the solid into bar + heads a little off the true joint; P⁻ pieces that stopped
at the cut left a slit of ~1.2 mm there and no ring was caged (issue 16).

P⁻ keeps its clearance only from the mesh's surface: its bar is the mesh's bar
with every side moved in by 2 × margin × the mesh's size. So the planar solver
runs on the n-gon shrunk by that much, and the 3D d* must equal it to 1e-6; the
exact n-gon's d* (1, 5 and 2 caging sets: 0.144, 0.234767, 0.288) bounds it from
above, as P⁻ ⊆ P does (Lemma 1).
"""

from __future__ import annotations

import numpy as np
import pytest
from meshes3d import bar_between_heads, regular_polygon
from shapely.geometry import Polygon

from scan2cage.api import cage, family_from_polygons, load_family
from scan2cage.geometry.simplify import SimplifyOptions

LENGTH = 1.4  # the mesh's longest side: lengths in SimplifyOptions are fractions of it
PLANAR = {3: (1, 0.144), 5: (5, 0.234767), 6: (2, 0.288)}  # (caging sets, d*) of the exact n-gon


@pytest.mark.parametrize("sides", sorted(PLANAR))
def test_a_bar_mesh_between_large_heads_cages_as_its_cross_section(tmp_path, sides):
    path = tmp_path / f"bar{sides}.ply"
    bar_between_heads(sides).export(path)
    family = load_family(path)
    assert family.notes["inner"]["largest_gap"] == 0.0  # the bar's piece meets the heads'

    polygon = Polygon(regular_polygon(sides))
    exact = cage(family_from_polygons(polygon), 3).caging_sets
    count, value = PLANAR[sides]
    assert len(exact) == count
    assert [s.max_dispersion for s in exact] == pytest.approx([value] * count, rel=1e-4)
    shrink = 2 * SimplifyOptions().margin * LENGTH
    planar = cage(family_from_polygons(polygon.buffer(-shrink, join_style="mitre")), 3)
    dstar = planar.caging_sets[0].max_dispersion

    # a ceiling above every d* changes none of them (docs/design.md, 'Bounds prune') and
    # halves the time
    result = cage(family, 3, ceiling=1.5 * dstar)
    sets = result.caging_sets
    assert len(sets) == count and not any(s.at_least for s in sets)
    for s in sets:
        assert s.max_dispersion == pytest.approx(dstar, rel=1e-6)
        assert s.max_dispersion <= exact[0].max_dispersion  # sound: d*_{P⁻} ≤ d*_P
    # each planar cage, lifted to x = 0 and opened a little so no finger touches P⁺,
    # is a caging formation of the 3D family with the same d*
    found = set()
    for s in planar.caging_sets:
        ring = np.c_[np.zeros(3), 1.001 * s.representative]
        answer = result.query(ring)
        assert answer.valid and answer.caging
        assert answer.max_dispersion == pytest.approx(dstar, rel=1e-6)
        found.add(answer.caging_set)
    assert len(found) == count  # a different 3D set for each planar one
