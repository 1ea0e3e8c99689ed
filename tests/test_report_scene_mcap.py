"""scene.mcap read back with the mcap reader — protobuf messages decoded with the schema
they carry, ROS 2 ones with mcap-ros2-support's decoder: topics, schemas, frames and
geometry equal to the run folder's files, the formations to result.json's."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import shapely
import trimesh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from shapely.geometry import Polygon, box

from scan2cage.errors import InvalidInput
from scan2cage.geometry.planar import polygon_to_geojson
from scan2cage.output import caging_set_formation
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.grid import Grid, GridSet
from scan2cage.perception.surface import SurfaceElements
from scan2cage.report.scene_mcap import (
    BOUNDS_TOPIC,
    POINT_FINGER_SIZE,
    SETS_TOPIC,
    SURFACE_TOPIC,
    TF_TOPIC,
    UNKNOWN_TOPIC,
    formation_topics,
    write_scene_mcap,
)

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"


def _decoded(path: Path) -> dict[str, list[tuple]]:
    """topic → [(schema name, schema encoding, log time, decoded message, channel metadata)]."""
    out = defaultdict(list)
    ros2 = DecoderFactory()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "cdr":
                msg = ros2.decoder_for("cdr", schema)(message.data)
            else:
                files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in files.file:
                    pool.Add(fd)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                msg = cls.FromString(message.data)
            out[channel.topic].append((schema.name, schema.encoding, message.log_time, msg,
                                       dict(channel.metadata)))
    return out


def _one(got: dict[str, list[tuple]], topic: str):
    """The only message on ``topic``."""
    (entry,) = got[topic]
    return entry[3]


def _sets() -> list[dict]:
    return [
        {"id": 0, "max_opening": 0.0712, "min_opening": 0.05, "clearance": 0.001,
         "representative": [[-0.3, 0.0], [0.3, 0.0]],
         "inside_formation": [[-0.31, 0.01], [0.29, -0.02]]},
        {"id": 3, "max_opening": float("inf"), "min_opening": 0.1, "clearance": None,
         "representative": [[0.0, -0.3], [0.0, 0.3]], "inside_formation": None},
    ]


def _write_2d(folder: Path) -> tuple[Polygon, Polygon, Polygon, np.ndarray]:
    inner = box(-0.1, -0.1, 0.1, 0.1)
    outer = Polygon([(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)],
                    [[(-0.05, 0.12), (0.05, 0.12), (0.0, 0.15)]])  # a hole: its ring too
    (folder / "bounds").mkdir(parents=True)
    (folder / "bounds" / "inner.geojson").write_text(json.dumps(polygon_to_geojson(inner)))
    (folder / "bounds" / "outer.geojson").write_text(json.dumps(polygon_to_geojson(outer)))
    family = outer.buffer(0.01, join_style="mitre")
    (folder / "family_outer.geojson").write_text(json.dumps(polygon_to_geojson(family)))
    lines = [[[-0.1, -0.1], [0.1, -0.1]], [[0.1, -0.1], [0.1, 0.0], [0.1, 0.1]]]  # a polyline
    (folder / "bounds" / "surface.geojson").write_text(json.dumps({
        "type": "FeatureCollection", "features": [
            {"type": "Feature", "properties": {"tolerance": 0.001},
             "geometry": {"type": "LineString", "coordinates": c}} for c in lines]}))
    segments = np.array([lines[0], lines[1][:2], lines[1][1:]])
    return inner, outer, family, segments


def _coords(points) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in points])


def _log_transforms(log: Path) -> list[tuple]:
    """The log's /tf and /tf_static as (log time, parent, child, stamp, translation, rotation),
    read with mcap-ros2-support alone."""
    out = []
    with open(log, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, message, msg in reader.iter_decoded_messages(topics=["/tf", "/tf_static"]):
            for t in msg.transforms:
                tr, q = t.transform.translation, t.transform.rotation
                out.append((message.log_time, t.header.frame_id, t.child_frame_id,
                            (t.header.stamp.sec, t.header.stamp.nanosec),
                            (tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w)))
    return sorted(out)


def test_2d_bounds_and_formations_equal_the_run_folder(tmp_path):
    inner, outer, family, segments = _write_2d(tmp_path)
    log = SAMPLE / "star_ring6.mcap"
    doc = {"log": str(log), "fixed_frame": "odom", "dimension": 3,
           "caging_space": {"path": "slice", "dimension": 2, "z_m": 0.4},
           "finger_radius": {"value_m": 0.01}, "cage": {"caging_sets": _sets()}}
    path = write_scene_mcap(tmp_path / "scene.mcap", doc, tmp_path)
    got = _decoded(path)
    poses_0, array_0 = formation_topics(0)
    assert set(got) == {BOUNDS_TOPIC, UNKNOWN_TOPIC, SURFACE_TOPIC, SETS_TOPIC, TF_TOPIC,
                        poses_0, array_0}  # set 3 has no inside formation: no poses
    schemas = {t: {(e[0], e[1]) for e in entries} for t, entries in got.items()}
    for topic in (BOUNDS_TOPIC, UNKNOWN_TOPIC, SURFACE_TOPIC, SETS_TOPIC):
        assert schemas[topic] == {("foxglove.SceneUpdate", "protobuf")}
    assert schemas[poses_0] == {("foxglove.PosesInFrame", "protobuf")}
    assert schemas[array_0] == {("geometry_msgs/msg/PoseArray", "ros2msg")}
    assert schemas[TF_TOPIC] == {("foxglove.FrameTransforms", "protobuf")}
    start = 1_700_000_000_000_000_000  # the log's first message
    assert {e[2] for t, entries in got.items() if t != TF_TOPIC for e in entries} == {start}
    bounds = {e.id: e for e in _one(got, BOUNDS_TOPIC).entities}
    assert set(bounds) == {"P-", "P+", "C+"}  # no family_inner.geojson was written
    for name, geom in (("P-", inner), ("P+", outer), ("C+", family)):
        entity = bounds[name]
        assert entity.frame_id == "odom"
        rings = [geom.exterior, *geom.interiors]
        assert len(entity.lines) == len(rings)
        for line, ring in zip(entity.lines, rings, strict=True):
            xyz = _coords(line.points)
            np.testing.assert_allclose(xyz[:, :2], np.asarray(ring.coords), atol=1e-12)
            np.testing.assert_array_equal(xyz[:, 2], 0.4)  # the caged slice's height

    # the unknown space: triangles at the slice's height that tile P⁺ minus P⁻ exactly
    (unknown,) = _one(got, UNKNOWN_TOPIC).entities
    assert unknown.frame_id == "odom"
    (tri,) = unknown.triangles
    xyz = _coords(tri.points).reshape(-1, 3, 3)
    np.testing.assert_array_equal(xyz[:, :, 2], 0.4)
    pieces = [Polygon(t[:, :2]) for t in xyz]
    gap = outer.difference(inner)
    assert sum(t.area for t in pieces) == pytest.approx(gap.area, rel=1e-9)
    assert shapely.union_all(pieces).symmetric_difference(gap).area < 1e-9 * gap.area

    # the observed surface: every segment of surface.geojson (polylines cut into segments)
    (surface,) = _one(got, SURFACE_TOPIC).entities
    (lines,) = surface.lines
    seg = _coords(lines.points).reshape(-1, 2, 3)
    np.testing.assert_allclose(seg[:, :, :2], segments, atol=1e-12)
    np.testing.assert_array_equal(seg[:, :, 2], 0.4)

    sets = {e.id: e for e in _one(got, SETS_TOPIC).entities}
    assert set(sets) == {"set 0", "set 3"}
    for cs in _sets():
        entity = sets[f"set {cs['id']}"]
        assert entity.frame_id == "odom"
        fingers = np.asarray(cs["inside_formation"] or cs["representative"])
        centres = np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z]
                            for s in entity.spheres])
        np.testing.assert_allclose(centres[:, :2], fingers, atol=1e-12)
        np.testing.assert_array_equal(centres[:, 2], 0.4)
        assert {(s.size.x, s.size.y, s.size.z) for s in entity.spheres} == {(0.02,) * 3}
        meta = {kv.key: kv.value for kv in entity.metadata}
        assert meta["caging_set"] == str(cs["id"])
        assert meta["formation"] == ("inside_formation" if cs["inside_formation"]
                                     else "representative")
    assert sets["set 0"].texts[0].text == "set 0: opening 0.0712 m"
    assert sets["set 3"].texts[0].text == "set 3"  # unbounded opening: no number

    # set 0's formation, for a robot: the inside formation at the slice's height, twice
    expected = [[-0.31, 0.01, 0.4], [0.29, -0.02, 0.4]]
    poses = _one(got, poses_0)
    assert poses.frame_id == "odom" and (poses.timestamp.seconds, poses.timestamp.nanos) == \
        (1_700_000_000, 0)
    np.testing.assert_array_equal([[p.position.x, p.position.y, p.position.z]
                                   for p in poses.poses], expected)
    array = _one(got, array_0)
    assert array.header.frame_id == "odom"
    assert (array.header.stamp.sec, array.header.stamp.nanosec) == (1_700_000_000, 0)
    np.testing.assert_array_equal([[p.position.x, p.position.y, p.position.z]
                                   for p in array.poses], expected)
    assert {(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
            for p in array.poses} == {(0.0, 0.0, 0.0, 1.0)}
    for topic in (poses_0, array_0):
        meta = {k: json.loads(v) for k, v in got[topic][0][4].items()}
        assert meta["caging_set"] == 0 and meta["clearance_m"] == 0.001
        assert meta["max_opening_m"] == 0.0712 and meta["z_m"] == 0.4
        assert meta["finger_radius_m"] == 0.01

    # the log's transforms, every one at its own log time
    copied = sorted((e[2], t.parent_frame_id, t.child_frame_id,
                     (t.timestamp.seconds, t.timestamp.nanos),
                     (t.translation.x, t.translation.y, t.translation.z),
                     (t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w))
                    for e in got[TF_TOPIC] for t in e[3].transforms)
    reference = _log_transforms(log)
    assert len(reference) >= 2 and copied == reference
    assert not (tmp_path / "scene.mcap.partial").exists()


def test_a_formation_is_the_inside_formation_in_3d_at_the_plane_height():
    """result.json's formation: the inside formation with the plane's z; none for a set whose
    only formation is its representative (fingers touching C⁺: no robot target)."""
    doc = {"fixed_frame": "map", "finger_radius": {"value_m": 0.005},
           "caging_space": {"path": "plane", "dimension": 2, "z_m": 0.25,
                            "z_source": "the scans' origins' z in the fixed frame"}}
    first, second = _sets()
    rec = caging_set_formation(first, doc)
    assert rec == {"frame_id": "map", "positions_m": [[-0.31, 0.01, 0.25], [0.29, -0.02, 0.25]],
                   "max_opening_m": 0.0712, "min_opening_m": 0.05, "clearance_m": 0.001,
                   "finger_radius_m": 0.005, "z_m": 0.25,
                   "z_source": "the scans' origins' z in the fixed frame"}
    assert caging_set_formation(second, doc) is None
    spatial = {"fixed_frame": "map", "caging_space": {"path": "3d", "dimension": 3}}
    rec = caging_set_formation({"inside_formation": [[0, 0, 1.0], [1, 0, 1.0]]}, spatial)
    assert rec["positions_m"] == [[0, 0, 1.0], [1, 0, 1.0]] and "z_m" not in rec


def test_3d_meshes_are_triangle_lists_of_the_ply_files_and_point_fingers_are_visible(
        tmp_path):
    (tmp_path / "bounds").mkdir()
    inner = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    outer = trimesh.creation.icosphere(subdivisions=1, radius=0.2)
    inner.export(tmp_path / "bounds" / "inner.ply")
    outer.export(tmp_path / "bounds" / "outer.ply")
    sets = [{"id": 1, "max_opening": 0.5, "representative": [[0.3, 0, 0], [-0.3, 0, 0.1],
                                                              [0, 0.3, 0.2]],
             "inside_formation": None}]
    doc = {"log": str(tmp_path / "gone.mcap"), "fixed_frame": "world", "dimension": 3,
           "caging_space": {"path": "3d", "dimension": 3},
           "finger_radius": {"value_m": 0.0}, "cage": {"caging_sets": sets}}
    got = _decoded(write_scene_mcap(tmp_path / "scene.mcap", doc, tmp_path))
    assert {e[2] for entries in got.values() for e in entries} == {0}  # the log is gone: time 0
    bounds = {e.id: e for e in _one(got, BOUNDS_TOPIC).entities}
    for name, mesh in (("P-", inner), ("P+", outer)):
        (tri,) = bounds[name].triangles
        np.testing.assert_allclose(_coords(tri.points), mesh.vertices, atol=1e-6)  # float32
        np.testing.assert_array_equal(np.asarray(tri.indices).reshape(-1, 3), mesh.faces)
    (entity,) = _one(got, SETS_TOPIC).entities
    centres = np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z]
                        for s in entity.spheres])
    np.testing.assert_allclose(centres, sets[0]["representative"], atol=1e-12)
    size = POINT_FINGER_SIZE * 0.4  # the scene's largest side: P⁺'s diameter
    assert entity.spheres[0].size.x == pytest.approx(size, rel=0.1)


def test_a_folder_without_bounds_is_one_clear_error_and_nothing_written(tmp_path):
    with pytest.raises(InvalidInput, match="no bounds/inner"):
        write_scene_mcap(tmp_path / "scene.mcap", {"fixed_frame": "map"}, tmp_path)
    assert not list(tmp_path.iterdir())


def test_an_empty_3d_bound_is_left_out_not_a_crash(tmp_path):
    """A colour log's P⁻ is empty: its PLY has no vertex (trimesh loads it as an empty
    Scene); the scene holds P⁺ alone (the sample's colour mug failed on this)."""
    (tmp_path / "bounds").mkdir()
    (tmp_path / "bounds" / "inner.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    trimesh.creation.icosphere(subdivisions=1, radius=0.2).export(tmp_path / "bounds" /
                                                                  "outer.ply")
    doc = {"log": str(tmp_path / "gone.mcap"), "fixed_frame": "world", "dimension": 3,
           "caging_space": {"path": "3d", "dimension": 3},
           "finger_radius": {"value_m": 0.01}, "cage": {"caging_sets": []}}
    got = _decoded(write_scene_mcap(tmp_path / "scene.mcap", doc, tmp_path))
    assert {e.id for e in _one(got, BOUNDS_TOPIC).entities} == {"P+"}


def _bounds_3d(surface: SurfaceElements | None) -> Bounds:
    """A 3×3×3-voxel P⁺ around a one-voxel P⁻ (cells of 2 cm)."""
    grid = Grid.covering((0, 0, 0, 0.1, 0.1, 0.1), 0.02)
    inner = np.zeros(grid.shape, dtype=bool)
    inner[2, 2, 2] = True
    outer = np.zeros(grid.shape, dtype=bool)
    outer[1:4, 1:4, 1:4] = True
    return Bounds(3, (0, 0, 0, 0.1, 0.1, 0.1), GridSet(grid, inner), GridSet(grid, outer),
                  SensorAssumptions(), np.zeros((0, 3)), surface=surface)


def test_3d_unknown_space_and_observed_surface_come_from_the_bounds(tmp_path, monkeypatch):
    """No file holds them in 3D: the unknown voxels' boundary encloses exactly the 26 voxels
    of P⁺ not in P⁻, and the surface triangles are the Bounds' own (an even sample of at most
    MAX_SURFACE_ELEMENTS)."""
    import scan2cage.report.scene_mcap as scene_mcap

    tris = np.random.default_rng(0).uniform(0, 0.1, (5, 3, 3))
    bounds = _bounds_3d(SurfaceElements(tris, np.full(5, 0.001)))
    (tmp_path / "bounds").mkdir()
    bounds.inner.mesh().export(tmp_path / "bounds" / "inner.ply")
    bounds.outer.mesh().export(tmp_path / "bounds" / "outer.ply")
    doc = {"log": str(tmp_path / "gone.mcap"), "fixed_frame": "world", "dimension": 3,
           "caging_space": {"path": "3d", "dimension": 3}}
    monkeypatch.setattr(scene_mcap, "MAX_SURFACE_ELEMENTS", 3)
    got = _decoded(write_scene_mcap(tmp_path / "scene.mcap", doc, tmp_path, bounds))
    (unknown,) = _one(got, UNKNOWN_TOPIC).entities
    v = _coords(unknown.triangles[0].points).reshape(-1, 3, 3)
    enclosed = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
    assert enclosed == pytest.approx(26 * 0.02 ** 3, rel=1e-5)  # float32 corners
    (surface,) = _one(got, SURFACE_TOPIC).entities
    drawn = _coords(surface.triangles[0].points).reshape(-1, 3, 3)
    np.testing.assert_allclose(drawn, tris[[0, 2, 4]], atol=1e-6)
    assert {kv.key: kv.value for kv in surface.metadata}["from"] == \
        "3 of 5 observed surface triangles"
    # without the Bounds (a folder alone), neither is drawn: not invented from the meshes
    got = _decoded(write_scene_mcap(tmp_path / "scene.mcap", doc, tmp_path))
    assert UNKNOWN_TOPIC not in got and SURFACE_TOPIC not in got


def test_3d_clearance_is_the_distance_to_the_nearest_outer_piece():
    """In 3D the clearance is measured to the family's convex outer pieces: 1 m from a unit
    cube's face, √2 m from its edge (not the facet planes' 1 m), 0 inside a piece."""
    from itertools import product

    from scan2cage.geometry.polytope import ConvexPolytope
    from scan2cage.output import _clearance

    cube = ConvexPolytope.from_points(np.array(list(product((0.0, 1.0), repeat=3))))
    far = ConvexPolytope.from_points(np.array(list(product((10.0, 11.0), repeat=3))))
    assert _clearance((cube, far), np.array([[2.0, 0.5, 0.5], [0.5, 0.5, 3.0]])) == \
        pytest.approx(1.0)
    assert _clearance((cube, far), np.array([[2.0, 2.0, 0.5]])) == pytest.approx(2 ** 0.5)
    assert _clearance((cube, far), np.array([[3.0, 3.0, 3.0], [0.5, 0.5, 0.5]])) == 0.0
