"""The bundled sample set in datasets/sample/: complete, within budget, and reproducible."""

from __future__ import annotations

import json
from pathlib import Path

import generate_sample
import numpy as np
import pytest
from mcap.reader import make_reader
from synthetic_helpers import read_log

from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.pipeline import compute_bounds

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"
README = Path(__file__).resolve().parents[1] / "datasets" / "README.md"


def test_sample_set_is_complete_and_within_budget():
    files = sorted(p.name for p in SAMPLE.glob("*.mcap"))
    assert files == sorted(generate_sample.SAMPLES)
    total = sum(p.stat().st_size for p in SAMPLE.iterdir() if p.is_file())
    assert total <= 20 * 1024 * 1024
    readme = README.read_text()
    assert all(name in readme for name in files)


@pytest.mark.parametrize("name", sorted(generate_sample.SAMPLES))
def test_sample_log_carries_scene_generation_and_truth(name):
    with open(SAMPLE / name, "rb") as stream:
        reader = make_reader(stream)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
        topics = {c.topic for c in reader.get_summary().channels.values()}
    scene = metadata["scan2cage.scene"]
    dimension = scene["dimension"]
    assert scene["fixed_frame"] == "world"
    assert len(scene["roi"].split(",")) == {"2": 4, "3": 6}[dimension]
    truth = "ground_truth.geojson" if dimension == "2" else "ground_truth.ply"
    assert truth in attachments and "generation.json" in attachments
    generation = json.loads(attachments["generation.json"].data)
    assert generation["dimension"] == int(dimension)
    assert metadata["scan2cage.generation"]["seed"] == str(generation["seed"])
    assert {"/tf", "/tf_static"} <= topics and len(topics) >= 3


def _plain(value):
    """A decoded message as nested dicts and lists (decoded classes differ per reader)."""
    fields = getattr(type(value), "__slots__", None)
    if fields is not None and hasattr(value, "_type"):
        return {k: _plain(getattr(value, k)) for k in fields}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def test_sample_regenerates_with_the_same_messages_truth_and_bounds(tmp_path):
    """Not the same bytes: other library versions compress and ray cast differently (ranges
    were seen to move by one float32 step, 3e-8 m). What must hold is checked instead."""
    name = "star_fine_ring12.mcap"  # a P⁻ that closes around the arms: bounds worth comparing
    generate_sample.generate(tmp_path, [name])
    new, old = read_log(tmp_path / name), read_log(SAMPLE / name)
    assert (new.profile, new.channels, new.channel_metadata) == (old.profile, old.channels,
                                                                 old.channel_metadata)
    assert new.metadata == old.metadata
    assert new.attachments == old.attachments  # ground truth and generation parameters
    assert [m[:2] for m in new.messages] == [m[:2] for m in old.messages]
    scans = 0
    for (topic, _, a), (_, _, b) in zip(new.messages, old.messages, strict=True):
        a, b = _plain(a), _plain(b)
        if topic != "/scan":
            assert a == b
            continue
        scans += 1
        ra, rb = np.array(a.pop("ranges")), np.array(b.pop("ranges"))
        assert a == b
        finite = np.isfinite(ra)
        assert np.array_equal(finite, np.isfinite(rb))
        assert np.array_equal(ra[~finite], rb[~finite], equal_nan=True)
        assert np.abs(ra[finite] - rb[finite]).max() <= 1e-6  # far below ε = 3 mm
    assert scans == 12
    declared = new.generation()["assumptions"]
    a = SensorAssumptions(range_noise=declared["range_noise_bound_m"],
                          min_thickness=declared["min_wall_thickness_m"],
                          min_feature_radius=declared["min_feature_radius_m"],
                          pose_error_translation=declared["pose_error_translation_m"],
                          pose_error_rotation=declared["pose_error_rotation_rad"],
                          voxel_size=0.001)
    regenerated, committed = compute_bounds(tmp_path / name, assumptions=a), compute_bounds(
        SAMPLE / name, assumptions=a)
    assert committed.inner.mask.any() and not committed.outer.mask.all()
    assert np.array_equal(regenerated.inner.mask, committed.inner.mask)
    assert np.array_equal(regenerated.outer.mask, committed.outer.mask)


@pytest.mark.parametrize("name", ["u_shape_ring12.mcap", "gear_random16.mcap"])
def test_realistic_scans_are_caged_with_the_default_fingers(tmp_path, name):
    """A U and a gear scanned with ε = 1 mm: with the default 10 mm fingers and grid, the
    family gets a caging set that lies in a true C-space caging set, keeping part of its
    margin, and every claim passes the audit. (With the planar grid cell at 0.2 ρ = 1 mm,
    the cell's rounding and the simplification by a cell cost more than the noise: 0 sets.)"""
    from scan2cage.cli import main

    out = tmp_path / "out"
    assert main(["run", str(SAMPLE / name), "-o", str(out)]) == 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["finger_radius"]["value_m"] == 0.01
    assert doc["assumptions"]["range_noise"]["value"] < 0.0011
    assert doc["cage"]["count"] >= 1
    audit = doc["audit"]
    assert audit["passed"] and audit["formations_checked"] >= doc["cage"]["count"]
    assert audit["true_sets_found"] >= 1
    assert all(0 < kept <= 1 + 1e-9 for kept in audit["margin_kept"].values())
