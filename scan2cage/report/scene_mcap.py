"""``scene.mcap``: a run's (or ``bounds``') results for Foxglove, over the input log.

Written with the Foxglove SDK (``foxglove-sdk``): protobuf ``foxglove.SceneUpdate``
channels, which Foxglove's 3D panel draws in the log's fixed frame, so opening
the input log and ``scene.mcap`` together shows the bounds over the raw returns.
(Foxglove's own schemas rather than ROS ``visualization_msgs/MarkerArray``:
they carry triangle meshes and labelled spheres as one entity each, need no
ROS type definitions, and Foxglove reads ROS logs beside them.) The formations
a robot is sent to come twice: as ``foxglove.PosesInFrame`` (drawn by Foxglove)
and as ``geometry_msgs/msg/PoseArray`` in real ROS 2 encoding — CDR through
mcap-ros2-support, with rosbag2's ``ros2msg`` schema text — which a ROS 2 grasp
executive decodes with the standard tools, no Foxglove or protobuf needed.

Read from the output folder: ``bounds/inner|outer.geojson`` (2D) or ``.ply``
(3D) as P⁻/P⁺ (for a ``bounds`` output, ``inner|outer.*`` in the folder
itself), ``surface.geojson`` beside them (the observed surface, 2D),
``family_inner|outer.geojson`` or ``cspace/`` (C⁻/C⁺, the finger centres'
family), and ``result.json``'s caging sets. The 3D unknown space and observed
surface are not written as files; they come from the in-memory ``Bounds``
when the caller passes it (both commands do). The input log is read again
for its ``/tf`` and ``/tf_static`` and its start time.

Topics:

* ``/scan2cage/bounds`` — entities ``P-``, ``P+`` (and ``C-``, ``C+``): 2D
  rings as closed line strips at the plane's height, 3D meshes as triangle lists;
* ``/scan2cage/unknown`` — entity ``unknown``: P⁺ minus P⁻, the space neither proven
  free nor certainly object, filled (2D: triangulated at the plane's height; 3D:
  the boundary of those voxels);
* ``/scan2cage/surface`` — entity ``surface``: the observed surface elements
  (2D segments as a line list; 3D triangles, at most ``MAX_SURFACE_ELEMENTS``);
* ``/scan2cage/caging_sets`` (runs only) — entity ``set <id>`` per caging set: one sphere
  per finger (its inside formation, else its representative) and a text label;
  its metadata holds the set id, the openings, the clearance and the finger radius;
* ``/scan2cage/set_<id>/formation`` (``foxglove.PosesInFrame``) and
  ``/scan2cage/set_<id>/pose_array`` (``geometry_msgs/msg/PoseArray``) — the
  set's formation (:func:`~scan2cage.output.caging_set_formation`, the
  ``formation`` of result.json), one pose per finger, identity orientations
  (fingers have none), for sets with a formation strictly inside them only;
  the channels' metadata holds the set id, openings, clearance, finger radius
  (and for planar sets the z used and why), as JSON values;
* ``/scan2cage/tf`` (``foxglove.FrameTransforms``) — every transform of the
  log's ``/tf`` and ``/tf_static``, at their log times, so ``scene.mcap``
  alone shows the fixed frame with the sensor frames. A topic of its own, not
  ``/tf``: opened beside a ROS 1 or ROS 2 log, one topic name would carry two
  schemas.

Planar results lie in a plane of the fixed frame: a 2D log's plane is at the
z of the scans' origins, a slice at its height (``caging_space.z_m``).
Messages are stamped with the input log's first message time (when the log
can still be read, else 0) so both files share one timeline.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from scan2cage.errors import InvalidInput

__all__ = ["BOUNDS_TOPIC", "MAX_SURFACE_ELEMENTS", "POINT_FINGER_SIZE", "SETS_TOPIC",
           "SURFACE_TOPIC", "TF_TOPIC", "UNKNOWN_TOPIC", "formation_topics", "write_scene_mcap"]

BOUNDS_TOPIC = "/scan2cage/bounds"
UNKNOWN_TOPIC = "/scan2cage/unknown"
SURFACE_TOPIC = "/scan2cage/surface"
SETS_TOPIC = "/scan2cage/caging_sets"
TF_TOPIC = "/scan2cage/tf"
POINT_FINGER_SIZE = 0.02  # fraction of the scene's largest side: how point fingers are drawn
MAX_SURFACE_ELEMENTS = 200_000  # 3D surface triangles drawn at most (an even sample beyond)
_COLOURS = {"P-": (0.85, 0.2, 0.2, 0.9), "P+": (0.2, 0.4, 0.9, 0.35),
            "C-": (0.9, 0.55, 0.1, 0.9), "C+": (0.3, 0.7, 0.9, 0.35),
            "unknown": (0.6, 0.6, 0.6, 0.3), "surface": (1.0, 0.9, 0.1, 1.0)}
_FINGER_COLOUR = (0.1, 0.75, 0.2, 1.0)
_POSE_ARRAY = "geometry_msgs/msg/PoseArray"


def formation_topics(set_id: int) -> tuple[str, str]:
    """The topics of caging set ``set_id``'s formation: (PosesInFrame, ROS 2 PoseArray)."""
    return f"/scan2cage/set_{set_id}/formation", f"/scan2cage/set_{set_id}/pose_array"


def _read_geojson(path: Path) -> list[Any]:
    """The shapely geometries of a GeoJSON file (a FeatureCollection, Feature or geometry)."""
    from shapely.geometry import shape

    doc = json.loads(path.read_text())
    features = doc["features"] if doc.get("type") == "FeatureCollection" else [doc]
    return [shape(feature.get("geometry", feature)) for feature in features]


def _rings(geojson_path: Path) -> list[np.ndarray]:
    """Every ring (exteriors and holes) of a polygonal GeoJSON file, as (n, 2) arrays."""
    rings = []
    for geom in _read_geojson(geojson_path):
        for poly in getattr(geom, "geoms", [geom]):
            for ring in (poly.exterior, *poly.interiors):
                rings.append(np.asarray(ring.coords, dtype=float)[:, :2])
    return rings


def _transform(t: Any) -> tuple[str, str, int, tuple[float, ...], tuple[float, ...]] | None:
    """One ``TransformStamped`` (ROS 1 or 2) as (parent, child, stamp ns, translation,
    rotation), frames without ROS 1's leading '/' as the bounds name them; None if unreadable."""
    from scan2cage.ingest.fields import stamp_ns

    try:
        tr, q = t.transform.translation, t.transform.rotation
        return (str(t.header.frame_id).lstrip("/"), str(t.child_frame_id).lstrip("/"),
                stamp_ns(t.header.stamp), (float(tr.x), float(tr.y), float(tr.z)),
                (float(q.x), float(q.y), float(q.z), float(q.w)))
    except (AttributeError, TypeError, ValueError, InvalidInput):
        return None


def _log_time_and_tf(result_doc: dict[str, Any]) -> tuple[int, list[tuple[int, list[Any]]]]:
    """The input log's first message time (ns) and its /tf and /tf_static messages as
    (log time, transforms as :func:`_transform` gives them; unreadable ones left out);
    (0, []) when the log cannot be read any more."""
    from scan2cage.ingest.schemas import short_name
    from scan2cage.ingest.source import open_log

    log = result_doc.get("log")
    if not log:
        return 0, []
    try:
        with open_log(log) as src:
            start = src.time_span_ns[0] if src.time_span_ns else 0
            topics = [t for t in ("/tf", "/tf_static") if t in src.channels and
                      short_name(src.channels[t].schema_name) == "tf2_msgs/TFMessage"]
            tf = [(m.log_time_ns, [x for x in map(_transform, m.message.transforms) if x])
                  for m in (src.messages(topics) if topics else ())]
    except InvalidInput:
        return 0, []
    return start, tf


def _triangles_2d(geom: Any) -> np.ndarray:
    """A polygonal shapely geometry as (k, 3, 2) triangles covering it exactly."""
    import shapely

    tris = [np.asarray(t.exterior.coords)[:3] for t in
            shapely.get_parts(shapely.constrained_delaunay_triangles(geom)) if not t.is_empty]
    return np.asarray(tris, dtype=float).reshape(-1, 3, 2)


def _unknown(bounds_dir: Path, bounds: Any) -> tuple[np.ndarray | None, str]:
    """P⁺ minus P⁻ as triangles, (k, 3, 2) in the plane or (k, 3, 3), and where they came from;
    None when not available (a 3D output without its Bounds)."""
    inner, outer = bounds_dir / "inner.geojson", bounds_dir / "outer.geojson"
    if inner.is_file() and outer.is_file():
        from shapely.ops import unary_union

        gap = unary_union(_read_geojson(outer)).difference(unary_union(_read_geojson(inner)))
        return _triangles_2d(gap), f"{outer.name} minus {inner.name}"
    if bounds is not None and bounds.dimension == 3:
        from scan2cage.perception.grid import GridSet

        mesh = GridSet(bounds.outer.grid, bounds.outer.mask & ~bounds.inner.mask).mesh()
        if len(mesh.faces) == 0:
            return np.empty((0, 3, 3)), "P⁺ voxels not in P⁻ (none)"
        return np.asarray(mesh.triangles), "boundary of the P⁺ voxels not in P⁻"
    return None, ""


def _surface(bounds_dir: Path, bounds: Any) -> tuple[np.ndarray | None, str]:
    """The observed surface: (k, 2, 2) segments from surface.geojson, or the 3D Bounds'
    (k, 3, 3) triangles (an even sample of MAX_SURFACE_ELEMENTS when more); None if neither."""
    path = bounds_dir / "surface.geojson"
    if path.is_file():
        segs = []
        for line in _read_geojson(path):
            xy = np.asarray(line.coords, dtype=float)[:, :2]
            segs.extend(np.stack([xy[:-1], xy[1:]], axis=1))
        return np.asarray(segs, dtype=float).reshape(-1, 2, 2), path.name
    surface = getattr(bounds, "surface", None)
    if bounds is None or bounds.dimension != 3 or surface is None or len(surface) == 0:
        return None, ""
    tris = np.asarray(surface.vertices, dtype=float)
    if len(tris) > MAX_SURFACE_ELEMENTS:
        keep = np.linspace(0, len(tris) - 1, MAX_SURFACE_ELEMENTS).astype(np.int64)
        return tris[keep], f"{MAX_SURFACE_ELEMENTS} of {len(tris)} observed surface triangles"
    return tris, f"{len(tris)} observed surface triangles"


def _pose_array_cdr(frame: str, stamp: int, positions: list[list[float]]) -> bytes:
    """A ``geometry_msgs/msg/PoseArray`` of ``positions`` (identity orientations) in CDR,
    encoded by mcap-ros2-support from rosbag2's schema text (as ``Ros2LogWriter`` does)."""
    from mcap_ros2._dynamic import serialize_dynamic

    from scan2cage.ingest.schemas import full_text

    encode = serialize_dynamic(_POSE_ARRAY, full_text(_POSE_ARRAY))[_POSE_ARRAY]
    return encode({
        "header": {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000},
                   "frame_id": frame},
        "poses": [{"position": {"x": float(x), "y": float(y), "z": float(z)},
                   "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
                  for x, y, z in positions]})


def bounds_scene_doc(bounds: Any, log: str | os.PathLike[str]) -> dict[str, Any]:
    """What :func:`write_scene_mcap` needs of a ``bounds`` output (which has no result.json):
    the log, its fixed frame, the dimension and, in 2D, the z of the scans' plane."""
    from scan2cage.perception.planar import scan_plane_height

    doc: dict[str, Any] = {"log": str(log), "fixed_frame": bounds.stats.get("fixed_frame"),
                           "dimension": bounds.dimension}
    if bounds.dimension == 2:
        z, source = scan_plane_height(bounds.stats)
        doc["caging_space"] = {"path": "plane", "dimension": 2, "z_m": z, "z_source": source}
    return doc


def write_scene_mcap(path: str | os.PathLike[str], result_doc: dict[str, Any],
                     bounds_files_dir: str | os.PathLike[str], bounds: Any = None) -> Path:
    """Write ``scene.mcap`` at ``path`` from the output folder ``bounds_files_dir`` (a run's,
    holding ``bounds/`` and ``family_*.geojson``, or a ``bounds`` output) and its result
    document (a run's ``result.json``; for ``bounds``: log, fixed_frame, dimension and
    ``caging_space.z_m``). ``bounds`` (the perception Bounds, optional) adds the 3D
    unknown space and observed surface, which no file holds.

    Raises InvalidInput naming the file when a bound the run should have written is missing
    or unreadable; nothing is left at ``path`` then.
    """
    import foxglove
    import trimesh
    from foxglove.channels import FrameTransformsChannel, PosesInFrameChannel, SceneUpdateChannel
    from foxglove.messages import (
        Color,
        FrameTransform,
        FrameTransforms,
        KeyValuePair,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        PosesInFrame,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        TextPrimitive,
        Timestamp,
        TriangleListPrimitive,
        Vector3,
    )

    from scan2cage.ingest.schemas import full_text
    from scan2cage.output import caging_set_formation

    out = Path(path)
    folder = Path(bounds_files_dir)
    bounds_dir = folder / "bounds" if (folder / "bounds").is_dir() else folder
    frame = result_doc.get("fixed_frame") or "world"
    dimension = result_doc.get("dimension")
    space = result_doc.get("caging_space") or {}
    z = float(space.get("z_m", 0.0) or 0.0)
    stamp, tf_messages = _log_time_and_tf(result_doc)
    ts = Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000)
    identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def colour(rgba: tuple[float, float, float, float]) -> Color:
        return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])

    def pose(x: float = 0.0, y: float = 0.0, height: float = 0.0) -> Pose:
        return Pose(position=Vector3(x=x, y=y, z=height), orientation=identity)

    def points3(xy_or_xyz: np.ndarray) -> list[Point3]:
        pts = np.asarray(xy_or_xyz, dtype=float).reshape(-1, xy_or_xyz.shape[-1])
        return [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) == 3 else z)
                for p in pts]

    entities = []
    drawn_bounds = []
    extent = []
    c_stem = folder / "cspace" if (folder / "cspace").is_dir() else folder / "family_"
    names = {"P-": bounds_dir / "inner", "P+": bounds_dir / "outer",
             "C-": (c_stem / "inner") if c_stem.is_dir() else folder / "family_inner",
             "C+": (c_stem / "outer") if c_stem.is_dir() else folder / "family_outer"}
    for name, stem in names.items():
        planar, mesh = stem.with_suffix(".geojson"), stem.with_suffix(".ply")
        try:
            if planar.is_file():
                lines = []
                for ring in _rings(planar):
                    extent.append(ring)
                    lines.append(LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip, pose=pose(), thickness=2.0,
                        scale_invariant=True, color=colour(_COLOURS[name]),
                        points=points3(ring)))
                entities.append(SceneEntity(timestamp=ts, frame_id=frame, id=name, lines=lines))
                drawn_bounds.append(name)
            elif mesh.is_file() and dimension == 3:
                m = trimesh.load(mesh, file_type="ply", process=False, force="mesh")
                if len(m.faces) == 0:  # an empty bound (e.g. no P⁻): nothing to draw
                    continue
                extent.append(np.asarray(m.vertices)[:, :2])
                entities.append(SceneEntity(timestamp=ts, frame_id=frame, id=name, triangles=[
                    TriangleListPrimitive(pose=pose(), points=points3(np.asarray(m.vertices)),
                                          color=colour(_COLOURS[name]),
                                          indices=[int(i) for i in np.asarray(m.faces).ravel()])
                ]))
                drawn_bounds.append(name)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
            raise InvalidInput(f"{planar if planar.is_file() else mesh}: cannot be read for "
                               f"scene.mcap ({type(err).__name__}: {err})") from err
    if not {"P-", "P+"} & set(drawn_bounds):
        raise InvalidInput(f"{folder}: no bounds/inner|outer.geojson or .ply to put in "
                           "scene.mcap")
    extras = {}
    for topic, name, read in ((UNKNOWN_TOPIC, "unknown", _unknown),
                              (SURFACE_TOPIC, "surface", _surface)):
        try:
            elements, origin = read(bounds_dir, bounds)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
            raise InvalidInput(f"{bounds_dir}: the {name} cannot be read for scene.mcap "
                               f"({type(err).__name__}: {err})") from err
        if elements is None:
            continue
        meta = [KeyValuePair(key="from", value=origin), KeyValuePair(key="units", value="m")]
        if elements.shape[1] == 2:  # segments: a line list
            prims = {"lines": [LinePrimitive(
                type=LinePrimitiveLineType.LineList, pose=pose(), thickness=2.0,
                scale_invariant=True, color=colour(_COLOURS[name]), points=points3(elements))]}
        else:
            prims = {"triangles": [TriangleListPrimitive(
                pose=pose(), points=points3(elements), color=colour(_COLOURS[name]))]}
        extras[topic] = SceneEntity(timestamp=ts, frame_id=frame, id=name, metadata=meta,
                                    **prims)
    allpts = np.concatenate(extent)
    scene_size = float(np.max(allpts.max(axis=0) - allpts.min(axis=0)))
    radius = float((result_doc.get("finger_radius") or {}).get("value_m", 0.0) or 0.0)
    drawn = 2 * radius if radius > 0 else POINT_FINGER_SIZE * scene_size
    sets = []
    formations = []
    for cs in (result_doc.get("cage") or {}).get("caging_sets", []):
        formation = caging_set_formation(cs, result_doc)
        source = "inside_formation" if cs.get("inside_formation") else "representative"
        fingers = np.asarray(cs[source], dtype=float)
        if fingers.ndim != 2 or fingers.shape[1] not in (2, 3):
            raise InvalidInput(f"{folder / 'result.json'}: caging set {cs.get('id')} "
                               f"{source} is not a list of 2D or 3D points")
        xyz = (formation["positions_m"] if formation is not None else
               [(p[0], p[1], p[2] if len(p) == 3 else z) for p in fingers.tolist()])
        opening = cs.get("max_opening")
        label = f"set {cs['id']}: opening {opening:.3g} m" if opening is not None and \
            math.isfinite(opening) else f"set {cs['id']}"
        top = max(p[2] for p in xyz) + drawn
        centre = np.mean(np.asarray(xyz), axis=0)
        meta = {"caging_set": str(cs["id"]), "formation": source,
                "finger_radius_m": repr(radius), "drawn_diameter_m": repr(drawn),
                "max_opening_m": repr(opening), "min_opening_m": repr(cs.get("min_opening")),
                "clearance_m": repr(cs.get("clearance"))}
        sets.append(SceneEntity(
            timestamp=ts, frame_id=frame, id=f"set {cs['id']}",
            metadata=[KeyValuePair(key=k, value=v) for k, v in meta.items()],
            spheres=[SpherePrimitive(pose=pose(*p), size=Vector3(x=drawn, y=drawn, z=drawn),
                                     color=colour(_FINGER_COLOUR)) for p in xyz],
            texts=[TextPrimitive(pose=pose(float(centre[0]), float(centre[1]), top),
                                 billboard=True, font_size=14.0, scale_invariant=True,
                                 color=colour((1.0, 1.0, 1.0, 1.0)), text=label)]))
        if formation is not None:
            info = {"caging_set": cs["id"], **{k: v for k, v in formation.items()
                                               if k not in ("positions_m", "frame_id")}}
            formations.append((cs["id"], formation["positions_m"],
                               {k: json.dumps(v) for k, v in info.items()}))
    partial = out.with_name(out.name + ".partial")
    context = foxglove.Context()
    writer = foxglove.open_mcap(partial, allow_overwrite=True, context=context)
    try:
        SceneUpdateChannel(BOUNDS_TOPIC, context=context).log(
            SceneUpdate(entities=entities), log_time=stamp)
        for topic, entity in extras.items():
            SceneUpdateChannel(topic, context=context).log(SceneUpdate(entities=[entity]),
                                                           log_time=stamp)
        if "cage" in result_doc:  # a run (a bounds output has no caging sets)
            SceneUpdateChannel(SETS_TOPIC, context=context).log(
                SceneUpdate(entities=sets), log_time=stamp)
        for set_id, positions, meta in formations:
            poses_topic, array_topic = formation_topics(set_id)
            PosesInFrameChannel(poses_topic, context=context, metadata=meta).log(
                PosesInFrame(timestamp=ts, frame_id=frame, poses=[pose(*p) for p in positions]),
                log_time=stamp)
            foxglove.Channel(array_topic, context=context, metadata=meta,
                             message_encoding="cdr", schema=foxglove.Schema(
                                 name=_POSE_ARRAY, encoding="ros2msg",
                                 data=full_text(_POSE_ARRAY).encode())).log(
                _pose_array_cdr(frame, stamp, positions), log_time=stamp)
        if tf_messages:
            tf_channel = FrameTransformsChannel(TF_TOPIC, context=context)
            for log_time, transforms in tf_messages:
                tf_channel.log(FrameTransforms(transforms=[FrameTransform(
                    timestamp=Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000),
                    parent_frame_id=parent, child_frame_id=child,
                    translation=Vector3(x=tr[0], y=tr[1], z=tr[2]),
                    rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
                    for parent, child, t_ns, tr, q in transforms]), log_time=log_time)
    except BaseException:
        writer.close()
        partial.unlink(missing_ok=True)
        raise
    writer.close()
    partial.replace(out)
    return out

