"""Inputs too large to cage as given: simplified soundly by default (and said), announced
with an estimate, or refused with one — never minutes of silence or a traceback."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon, box, mapping

import scan2cage.api
from scan2cage.api import build_complex, family_from_polygons, fewest_cells, load_family
from scan2cage.cage.roadmap import enumerate_vertices
from scan2cage.cli import main
from scan2cage.errors import InvalidInput


def _write(path, geom) -> str:
    path.write_text(json.dumps(mapping(geom)))
    return str(path)


def _wiggly(shape, points: int, amplitude: float, seed: int = 0) -> Polygon:
    """``shape``'s outline sampled at ``points`` vertices, each moved by up to ``amplitude``."""
    ring = shape.exterior
    xy = np.array([ring.interpolate(t, normalized=True).coords[0]
                   for t in np.linspace(0, 1, points, endpoint=False)])
    xy += np.random.default_rng(seed).uniform(-amplitude, amplitude, xy.shape)
    return Polygon(xy)


DUMBBELL = shapely.union_all([box(0, 0, 1, 1), box(2, 0, 3, 1), box(0.9, 0.4, 2.1, 0.6)])


def test_a_finely_sampled_outline_is_simplified_soundly_and_said(tmp_path, capsys):
    """3000 vertices (43 s unsimplified, minutes for more): simplified by default, P⁻ only
    shrinking and P⁺ only growing, the tolerance printed; d* stays a lower bound, close
    to the dumbbell's H² = 1."""
    noisy = _wiggly(DUMBBELL, 3000, 2e-4)
    path = _write(tmp_path / "fine.geojson", noisy)
    family = load_family(path, simplify_tolerance=None)
    note = family.notes["bounds_simplified"]
    assert note["automatic"] and note["inner_vertices"][0] == 3001
    assert note["inner_vertices"][1] + note["outer_vertices"][1] <= 400
    assert noisy.covers(family.inner_shape) and family.outer_shape.covers(noisy)
    t0 = time.monotonic()
    assert main(["cage", "--inner", path, "--fingers", "2", "--json",
                 str(tmp_path / "r.json")]) == 0
    assert time.monotonic() - t0 < 60
    out = capsys.readouterr().out
    assert f"--simplify-tolerance {note['tolerance_m']:.3g}; P⁻ only shrank" in out
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["family"]["bounds_simplified"]["tolerance_m"] == note["tolerance_m"]
    best = max(s["max_dispersion"] for s in doc["caging_sets"])
    assert 0.95 < best <= (1 + 4e-4) ** 2  # the noisy heads are at most 1 + 2·2e-4 wide


def test_simplification_can_be_turned_off_or_set(tmp_path):
    noisy = _wiggly(DUMBBELL, 600, 1e-4)
    path = _write(tmp_path / "fine.geojson", noisy)
    assert "bounds_simplified" not in load_family(path, simplify_tolerance=0.0).notes
    assert "bounds_simplified" not in load_family(path).notes  # the API's default: as given
    set_by_hand = load_family(path, simplify_tolerance=0.01).notes["bounds_simplified"]
    assert set_by_hand["tolerance_m"] == 0.01 and not set_by_hand["automatic"]
    small = _write(tmp_path / "small.geojson", DUMBBELL)
    assert "bounds_simplified" not in load_family(small, simplify_tolerance=None).notes


@pytest.mark.parametrize("shape", [
    DUMBBELL, box(0, 0, 1, 1), _wiggly(box(0, 0, 2, 1), 60, 0.02),
    shapely.Point(0, 0).buffer(1, quad_segs=8),
    shapely.union_all([box(0, 0, 1, 1), box(3, 0, 4, 1), _wiggly(box(0, 3, 2, 4), 40, 0.02)]),
])
def test_fewest_cells_is_a_lower_bound_of_the_built_complex(shape):
    assert 1 <= fewest_cells(shape) <= build_complex(family_from_polygons(shape)).n_cells


def test_a_roadmap_too_large_is_refused_before_the_convex_pieces(tmp_path, capsys):
    """10⁵ vertices unsimplified: the convex pieces alone take a minute, solving hours."""
    t = np.linspace(0, 2 * np.pi, 100_000, endpoint=False)
    r = 1 + 0.3 * np.sin(5 * t) + 0.01 * np.sin(97 * t)
    path = _write(tmp_path / "p.geojson", Polygon(np.c_[r * np.cos(t), r * np.sin(t)]))
    t0 = time.monotonic()
    assert main(["cage", "--inner", path, "--fingers", "2", "--simplify-tolerance", "0",
                 "--json", str(tmp_path / "r.json")]) == 2
    assert time.monotonic() - t0 < 20
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scan2cage cage: error: 2 fingers in at least ")
    assert "more than the 2e+07 that can be solved (about " in err[0] and "--ceiling" in err[0]
    assert not (tmp_path / "r.json").exists()


def test_a_hundred_fingers_are_refused_with_an_estimate(tmp_path, capsys):
    star = Polygon([(np.cos(a) * (1 + (k % 2)), np.sin(a) * (1 + (k % 2)))
                    for k, a in enumerate(np.linspace(0, 2 * np.pi, 24, endpoint=False))])
    path = _write(tmp_path / "star.geojson", star)
    assert main(["cage", "--inner", path, "--fingers", "100"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scan2cage cage: error: 100 fingers in "), err
    assert "--ceiling or --max-opening" in err[0]


def test_a_roadmap_that_cannot_be_indexed_is_refused_even_with_a_ceiling():
    """C(229, 30) ≈ 10³⁵ ranks would wrap around int64 and mix vertices up."""
    with pytest.raises(InvalidInput, match="too many to index"):
        enumerate_vertices(200, 30, True, np.ones((30, 30)), np.zeros((200, 200)), 1.0)


def test_max_roadmap_sets_the_limit(tmp_path, capsys):
    path = _write(tmp_path / "d.geojson", DUMBBELL)
    n = build_complex(family_from_polygons(DUMBBELL)).n_cells
    assert main(["cage", "--inner", path, "--fingers", "2",
                 "--max-roadmap", str(n * (n + 1) // 2 - 1)]) == 2
    assert f"2 fingers in {n} cells make a roadmap of" in capsys.readouterr().err
    assert main(["cage", "--inner", path, "--fingers", "2",
                 "--max-roadmap", str(n * (n + 1) // 2)]) == 0


def test_a_long_solve_is_announced_with_its_estimate(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(scan2cage.api, "SAY_AFTER_S", 0.0)
    path = _write(tmp_path / "d.geojson", DUMBBELL)
    assert main(["cage", "--inner", path, "--fingers", "2"]) == 0
    err = capsys.readouterr().err
    assert "roadmap vertices (about " in err and "to solve)" in err
