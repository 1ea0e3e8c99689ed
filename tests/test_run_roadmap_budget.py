"""``run`` widens a derived 2D simplification tolerance while the roadmap is too large for
the budget, says so, stays sound; a tolerance the user chose is never changed."""

from __future__ import annotations

import json

import pytest
from app_helpers import write_dumbbell_log

from scan2cage.app import space_planar
from scan2cage.cage.budget import RUN_WIDEN_MAX
from scan2cage.cli import main


@pytest.fixture(scope="module")
def dumbbell(tmp_path_factory):
    return write_dumbbell_log(tmp_path_factory.mktemp("budget") / "dumbbell.mcap")


def _run(log, out, *extra) -> dict:
    assert main(["run", str(log), "-o", str(out), "--progress", "none", *extra]) == 0
    return json.loads((out / "result.json").read_text())


def test_a_derived_tolerance_is_widened_to_the_roadmap_budget(dumbbell, tmp_path, monkeypatch):
    base = _run(dumbbell, tmp_path / "base")
    derived = base["parameters"]["simplify_tolerance"]["value"]
    vertices = base["cage"]["stats"]["vertices_total"]
    assert base["simplify"]["tolerance_m"] == derived  # within the real budget: unchanged
    budget = vertices // 3
    monkeypatch.setattr(space_planar, "RUN_ROADMAP_VERTICES", budget)
    doc = _run(dumbbell, tmp_path / "small")
    tolerance = doc["simplify"]["tolerance_m"]
    assert derived < tolerance <= derived * RUN_WIDEN_MAX * (1 + 1e-9)
    stats = doc["cage"]["stats"]
    assert stats["vertices_total"] <= budget or tolerance >= derived * RUN_WIDEN_MAX * 0.99
    assert stats["vertices_total"] < vertices
    widened = [w["message"] for w in doc["warnings"] if w["stage"] == "simplify"]
    assert len(widened) == 1 and f"{vertices:,} vertices" in widened[0], doc["warnings"]
    # still sound: the simplified family holds the true shape dilated by r between its bounds
    assert doc["audit"]["passed"], doc["audit"]
    simplified = doc["audit"]["containment"]["simplified"]
    assert simplified == {"inner_outside_truth": 0.0, "truth_outside_outer": 0.0}


def test_a_tolerance_the_user_set_is_kept(dumbbell, tmp_path, monkeypatch):
    monkeypatch.setattr(space_planar, "RUN_ROADMAP_VERTICES", 10)
    doc = _run(dumbbell, tmp_path / "set", "--simplify-tolerance", "0.0005")
    assert doc["simplify"]["tolerance_m"] == 0.0005
    assert not [w for w in doc["warnings"] if w["stage"] == "simplify"]
