"""A tabletop scene of several objects and no recorded ROI: one object report each.

The log: a depth camera looking at two tori of different sizes on a table, with no
``scan2cage.scene`` metadata (a recording as a robot makes it); its ground truth is the
union of both. ``batch`` makes two objects of it, each bounded and audited in its own
region of interest; ``run`` bounds the largest and says how to get the other.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from scan2cage.app import batch
from scan2cage.app.batch import batch_objects, run_batch, scene_object_count
from scan2cage.app.config import resolve_config, settings_from
from scan2cage.app.fingerprint import fingerprint
from scan2cage.app.probe import probe_log
from scan2cage.app.run_context import truth_in_roi
from scan2cage.ingest.loader import open_range_log
from scan2cage.perception.pipeline import compute_bounds
from scan2cage.synthetic import objects3d
from scan2cage.synthetic.logs import Tabletop, write_depth_log
from scan2cage.synthetic.sensors import PinholeCamera, RangeNoise
from scan2cage.synthetic.viewpoints import ring_poses

BIG = Tabletop(x=-0.12, y=0.0, z=0.75)  # its table (0.6 m square) carries both
SMALL = Tabletop(x=0.12, y=0.02, z=0.75, yaw=0.5, table=False)
CAMERA = PinholeCamera(width=96, height=72, fx=90.0, fy=90.0, cx=47.5, cy=35.5)


def _write_scene(path: Path, scene_metadata: bool = False) -> Path:
    big = objects3d.torus(edge_length=0.004)
    small = objects3d.torus(major_radius=0.04, minor_radius=0.015, edge_length=0.004)
    poses = ring_poses([0.0, 0.0, 0.8], 0.45, 4, elevation_deg=35.0, start_deg=20.0)
    write_depth_log(path, big, poses, stand=BIG, camera=CAMERA, others=[(small, SMALL)],
                    noise=RangeNoise(0.0003, 0.0006, 0.0), scene_metadata=scene_metadata)
    return path


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("two_objects")
    return _write_scene(folder / "two.mcap")


def _returns(path: Path) -> np.ndarray:
    """Every finite return of the log in the fixed frame (read independently of bounds)."""
    clouds = []
    with open_range_log(path) as src:
        for record in src.records():
            ok = np.isfinite(record.ranges)
            clouds.append(record.origin + record.ranges[ok, None] * record.directions[ok])
    return np.concatenate(clouds)


def _distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Distance of each point to the mesh's surface (Open3D: trimesh's is 20× slower)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def _in_outer(bounds, points: np.ndarray) -> np.ndarray:
    g = bounds.outer.grid
    idx = np.floor((points - g.origin) / g.cell).astype(int)
    ok = np.all((idx >= 0) & (idx < np.asarray(g.shape)), axis=1)
    out = np.zeros(len(points), dtype=bool)
    out[ok] = bounds.outer.mask[tuple(idx[ok].T)]
    return out


def test_each_object_is_bounded_in_its_own_roi_holding_its_returns_only(scene):
    facts, attachments = probe_log(scene, {})
    assert facts.scene_roi is None and facts.dimension == 3
    truth = trimesh.load(io.BytesIO(attachments["ground_truth.ply"]), file_type="ply")
    bodies = sorted(truth.split(only_watertight=False), key=lambda b: -b.volume)
    assert len(bodies) == 2  # the union of both tori, big first
    assumptions = resolve_config(settings_from({}), facts).assumptions
    hits = _returns(scene)
    # each return belongs to the body it lies on (the table's returns to none)
    near = np.stack([_distance(b, hits) for b in bodies])
    owner = np.where(near.min(axis=0) < 0.003, near.argmin(axis=0), -1)
    assert (owner == 0).sum() > 500 and (owner == 1).sum() > 200
    for k, body in enumerate(bodies):
        bounds = compute_bounds(scene, assumptions=assumptions, scene_object=k + 1)
        roi = np.asarray(bounds.roi)
        centre = body.bounds.mean(axis=0)
        assert np.all(roi[:3] < centre) and np.all(centre < roi[3:]), f"object {k + 1}"
        other = bodies[1 - k].bounds.mean(axis=0)
        assert not (np.all(roi[:3] < other) and np.all(other < roi[3:])), f"object {k + 1}"
        z_cut = bounds.stats["scene_objects"]["z_cut_m"]
        own = hits[(owner == k) & (hits[:, 2] > z_cut + bounds.outer.grid.cell)]
        assert len(own) > 100 and _in_outer(bounds, own).all(), f"object {k + 1}"
        assert not _in_outer(bounds, hits[owner == 1 - k]).any(), f"object {k + 1}"
        warnings = bounds.stats["ingest"]["warnings"]
        assert any(f"2 objects stand on the support plane; bounded object {k + 1}" in w
                   and "--object K" in w and "scan2cage batch" in w for w in warnings)


def test_only_a_3d_range_log_without_a_roi_is_several_objects(scene, tmp_path):
    assert scene_object_count(scene, settings_from({})) == 2
    recorded = _write_scene(tmp_path / "recorded.mcap", scene_metadata=True)
    assert scene_object_count(recorded, settings_from({})) == 1  # its ROI is the object
    assert scene_object_count(scene, settings_from({"scene_object": 2})) == 1  # chosen
    assert scene_object_count(scene, settings_from({"roi": [-0.3, -0.2, 0.7, 0.3, 0.2, 0.9]})) \
        == 1
    (tmp_path / "empty.mcap").write_bytes(b"")  # its own run reports what is wrong
    assert scene_object_count(tmp_path / "empty.mcap", settings_from({})) == 1
    # a log elsewhere already named like an object gets a suffix, never the same folder
    logs = [("two", scene), ("two__object1", recorded)]
    settings = settings_from({})
    items = batch_objects(logs, settings, {n: fingerprint(p, settings) for n, p in logs},
                          tmp_path / "out")
    assert len(items) == 3 and "two__object2" in items and "two__object1" in items
    (renamed,) = [n for n in items if n.startswith("two__object1-")]
    assert items[renamed][1]["scene_object"]["value"] == 1 and items[renamed][0] == scene


def test_truth_in_roi_keeps_the_bodies_the_roi_meets_whole():
    a = trimesh.creation.box((0.1, 0.1, 0.1))
    b = trimesh.creation.box((0.1, 0.1, 0.1))
    b.apply_translation([0.5, 0.0, 0.0])
    union = trimesh.util.concatenate([a, b])
    just_a = truth_in_roi(union, (-0.2, -0.2, -0.2, 0.2, 0.2, 0.2))
    assert just_a.volume == pytest.approx(a.volume)
    cut = truth_in_roi(union, (0.0, -0.2, -0.2, 0.2, 0.2, 0.2))  # cuts a: all of a
    assert np.allclose(cut.bounds, a.bounds)
    assert truth_in_roi(union, (2, 2, 2, 3, 3, 3)).volume == pytest.approx(2 * a.volume)
    assert truth_in_roi(a, (0.0, 0.0, 0.0, 0.01, 0.01, 0.01)) is a


#: Caged in the plane through both tori's tubes: seconds, where 3D caging takes minutes.
SLICED = {"space": "plane", "slice_height": 0.765}


def test_batch_gives_one_report_per_object_and_a_rerun_keeps_both(scene, tmp_path,
                                                                   monkeypatch):
    """Two rows, each its own object's bounds, audited against its own torus (against the
    union of both, each P⁺ misses the other torus and the audit fails)."""
    out = tmp_path / "out"
    summary = run_batch(scene.parent, out, settings_from(SLICED))
    rows = {r["object"]: r for r in summary.rows}
    assert set(rows) == {"two__object1", "two__object2"}
    assert summary.counts["logs"] == 1 and summary.counts["objects"] == 2
    docs = {n: json.loads((out / "objects" / n / "result.json").read_text()) for n in rows}
    assert docs["two__object1"]["fingerprint"]["digest"] \
        != docs["two__object2"]["fingerprint"]["digest"]
    for k in (1, 2):
        name = f"two__object{k}"
        doc = docs[name]
        assert rows[name]["status"] == "ok", doc.get("error") or doc.get("audit")
        assert doc["audit"]["bounds_contain_truth"], name  # against its own torus
        assert doc["parameters"]["scene_object"]["value"] == k
        found = doc["bounds"]["scene_objects"]["objects"]
        roi = json.loads((out / "objects" / name / "bounds" / "bounds.json").read_text())["roi"]
        assert len(found) == 2 and roi == pytest.approx(found[k - 1]["roi"])
        assert any("2 objects stand on the support plane" in w["message"]
                   for w in doc["warnings"]), name
        assert (out / "objects" / name / "report.html").is_file()
    summary_json = json.loads((out / "summary.json").read_text())
    assert sorted(r["object"] for r in summary_json["objects"]) == sorted(rows)

    def no_search(*_args, **_kwargs):
        raise AssertionError("the scene was searched again")

    monkeypatch.setattr(batch, "scene_object_count", no_search)  # the count is kept
    again = run_batch(scene.parent, out, settings_from(SLICED))
    assert [r["state"] for r in again.rows] == ["up to date", "up to date"]
    assert [r["object"] for r in again.rows] == ["two__object1", "two__object2"]


def test_run_bounds_the_largest_and_says_how_to_get_the_other(scene, tmp_path, capsys):
    from scan2cage.cli import main

    out = tmp_path / "run"
    code = main(["run", str(scene), "-o", str(out), "--space", "plane",
                 "--slice-height", str(SLICED["slice_height"])])
    assert code == 0
    doc = json.loads((out / "result.json").read_text())
    found = doc["bounds"]["scene_objects"]["objects"]
    roi = json.loads((out / "bounds" / "bounds.json").read_text())["roi"]
    assert roi == pytest.approx(found[0]["roi"])  # object 1, the largest, as before
    (warning,) = [w["message"] for w in doc["warnings"] if "objects stand" in w["message"]]
    assert "2 objects" in warning and "--object K (K = 1 .. 2)" in warning
    assert "scan2cage batch" in warning
    assert "2 objects stand on the support plane" in capsys.readouterr().err
    assert "2 objects stand on the support plane" in (out / "report.html").read_text()
