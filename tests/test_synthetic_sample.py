"""The bundled sample set in datasets/sample/: complete, within budget, and reproducible."""

from __future__ import annotations

import json
from pathlib import Path

import generate_sample
import pytest
from mcap.reader import make_reader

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


def test_sample_regenerates_byte_identically(tmp_path):
    name = "key_ring8_posenoise.mcap"
    generate_sample.generate(tmp_path, [name])
    assert (tmp_path / name).read_bytes() == (SAMPLE / name).read_bytes()
