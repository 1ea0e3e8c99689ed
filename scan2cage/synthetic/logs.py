"""Synthetic scenes written as real MCAP logs (ROS 2, cdr) with their ground truth attached.

One frame per viewpoint: a sensor that moves between the given poses. Frames
are ``world`` (fixed) → ``base_link`` on ``/tf`` (one transform per frame at
the frame's stamp) → the sensor frames on ``/tf_static``; every sensor
message carries the frame's stamp in its header and is logged 1 ms later.
With pose noise the logged ``base_link`` differs from the truth so that the
*sensor* pose error is within the declared bounds (the sensor saw from the
true pose).

Each log holds two metadata records and two attachments:

* ``scan2cage.scene``: ``fixed_frame`` = world, ``roi`` (``xmin,ymin,xmax,ymax``
  or ``xmin,ymin,zmin,xmax,ymax,zmax`` around the object plus a margin),
  ``dimension`` = "2" | "3";
* ``scan2cage.generation``: every generation parameter, flattened to
  ``section.key`` → JSON text (the same content as ``generation.json``);
* ``ground_truth.geojson`` (2D, application/geo+json, a GeoJSON Polygon) or
  ``ground_truth.ply`` (3D, binary PLY of the object alone, without the
  table), in the world frame;
* ``generation.json`` (application/json).

``generation["assumptions"]`` lists the values the bounds may assume for
this log: the total range error bound (noise clip + ray-casting float32
tolerance + depth quantisation), minimum feature radius ρ, minimum wall
thickness t = min(the thinnest wall, 2ρ) (a convex fillet of radius ρ holds no
inside disc or ball wider than 2ρ; the wall itself is ``object.min_wall_thickness_m``),
pose error, and the surface tolerance (the ground truth, a
polygon or mesh, is within it of a truly ρ-regular shape).

Example:
    >>> import tempfile, pathlib
    >>> from scan2cage.synthetic.objects2d import u_shape
    >>> from scan2cage.synthetic.viewpoints import ring_poses
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "u.mcap"
    >>> summary = write_planar_log(path, u_shape(), ring_poses([0, 0, 0.2], 0.5, 4))
    >>> summary.frames, summary.topics
    (4, ('/tf_static', '/tf', '/scan'))
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from scan2cage.errors import InvalidInput
from scan2cage.ingest.writer import Ros2LogWriter
from scan2cage.synthetic import messages
from scan2cage.synthetic.objects2d import Object2D
from scan2cage.synthetic.objects3d import Object3D
from scan2cage.synthetic.render import Texture, encode_image, render_textured
from scan2cage.synthetic.sensors import (
    RAYCAST_TOLERANCE_M,
    PinholeCamera,
    PlanarLidar,
    RangeNoise,
    RayScene,
    SphericalLidar,
    cast_depth_camera,
    cast_planar_lidar,
    cast_spherical_lidar,
    prism,
)
from scan2cage.synthetic.viewpoints import OPTICAL_FROM_BODY, PoseNoise, perturb_pose

__all__ = [
    "LATENCY_NS",
    "PERIOD_NS",
    "START_NS",
    "LogSummary",
    "Tabletop",
    "flatten_record",
    "write_color_log",
    "write_depth_log",
    "write_lidar3d_log",
    "write_planar_log",
]

START_NS = 1_700_000_000 * 1_000_000_000
PERIOD_NS = 100_000_000
LATENCY_NS = 1_000_000
FORMAT_VERSION = 1
_NO_RETURN = ("NaN = dropout, +inf = nothing before range_max, -inf = closer than range_min "
              "(16UC1 depth: 0; PointCloud2: NaN point)")

# base_link → sensor body frame (x forward); cameras add OPTICAL_FROM_BODY below it
_LASER_MOUNT = np.array([[1, 0, 0, 0.10], [0, 1, 0, 0.0], [0, 0, 1, 0.20], [0, 0, 0, 1.0]])
_CAMERA_MOUNT = np.array([[1, 0, 0, 0.05], [0, 1, 0, -0.02], [0, 0, 1, 0.10], [0, 0, 0, 1.0]])
_LIDAR_MOUNT = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.15], [0, 0, 0, 1.0]])

# defaults (frozen records, shared safely)
PLANAR_LIDAR = PlanarLidar()
SPHERICAL_LIDAR = SphericalLidar()
CAMERA = PinholeCamera()
RANGE_NOISE = RangeNoise()
NO_POSE_NOISE = PoseNoise()
NO_PLANAR_POSE_NOISE = PoseNoise(planar=True)


@dataclass(frozen=True)
class Tabletop:
    """Where a 3D object stands: its frame turned by ``yaw`` about z and moved to (x, y, z).

    Objects rest on z = 0 in their frame, so ``z`` is the height of their
    base; with ``table`` a box of ``table_size_m`` × ``table_size_m`` ×
    ``table_thickness_m`` has its top there (a support plane in the scene,
    not in the ground truth).
    """

    x: float = 0.0
    y: float = 0.0
    z: float = 0.75
    yaw: float = 0.0
    table: bool = True
    table_size_m: float = 0.6
    table_thickness_m: float = 0.03


@dataclass(frozen=True)
class LogSummary:
    """What was written: the file, its frame count, topics, ROI and the generation record."""

    path: Path
    frames: int
    topics: tuple[str, ...]
    roi: tuple[float, ...]
    generation: dict[str, Any]


def flatten_record(record: dict[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested dict → ``{"a.b": text}``: strings as they are, everything else as JSON.

    >>> flatten_record({"seed": 3, "noise": {"bound_m": 0.002, "kind": "clip"}})
    {'seed': '3', 'noise.bound_m': '0.002', 'noise.kind': 'clip'}
    """
    flat: dict[str, str] = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten_record(value, name + "."))
        else:
            flat[name] = value if isinstance(value, str) else json.dumps(value)
    return flat


def _roi(lo: Sequence[float], hi: Sequence[float], margin: float) -> tuple[float, ...]:
    """The box grown by ``margin`` and rounded outwards to 0.1 mm."""
    step = 1e-4
    return (tuple(round(math.floor((v - margin) / step) * step, 4) for v in lo)
            + tuple(round(math.ceil((v + margin) / step) * step, 4) for v in hi))


def _roi_text(roi: tuple[float, ...]) -> str:
    return ",".join(f"{v:.4f}" for v in roi)


def _pose_list(pose: np.ndarray) -> list[float]:
    return [float(v) for v in pose.ravel()]


def _object_record(obj: Object2D | Object3D) -> dict[str, Any]:
    record: dict[str, Any] = {"name": obj.name, "params": dict(obj.params),
                              "min_feature_radius_m": obj.min_feature_radius_m,
                              "min_wall_thickness_m": obj.min_wall_thickness_m,
                              "surface_tolerance_m": obj.surface_tolerance_m}
    if isinstance(obj, Object3D):
        record["mesh_edge_m"] = obj.mesh_edge_m
    return record


def _check_poses(poses: Sequence[np.ndarray], planar: bool) -> list[np.ndarray]:
    if len(poses) == 0:
        raise InvalidInput("a synthetic log needs at least one sensor pose")
    out = []
    for k, pose in enumerate(poses):
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (4, 4) or not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3),
                                                   atol=1e-9):
            raise InvalidInput(f"sensor pose {k} is not a 4×4 rigid transform: {pose.tolist()}")
        if planar and not np.allclose(pose[:3, 2], [0.0, 0.0, 1.0], atol=1e-9):
            raise InvalidInput(f"sensor pose {k}: a planar lidar must keep its z axis vertical "
                               f"(got {pose[:3, 2].tolist()})")
        out.append(pose)
    return out


class _TopicRecorder:
    """Forwards writes to the log and remembers the topics in order of appearance."""

    def __init__(self, log: Ros2LogWriter, topics: dict[str, None]):
        self._log, self._topics = log, topics

    def write(self, topic: str, msgtype: str, message: dict, log_time_ns: int) -> None:
        self._topics.setdefault(topic, None)
        self._log.write(topic, msgtype, message, log_time_ns)


def _write(path: str | os.PathLike[str], *, dimension: int, roi: tuple[float, ...],
           truth: tuple[str, str, bytes], generation: dict[str, Any],
           statics: list[tuple[str, str, np.ndarray]], mount: np.ndarray,
           poses: list[np.ndarray], pose_noise: PoseNoise, seed: int,
           frame: Callable[[_TopicRecorder, int, int], None],
           scene_metadata: bool = True) -> LogSummary:
    """Write statics, per-frame TF and sensor messages, metadata and attachments (the
    ``scan2cage.scene`` ROI only with ``scene_metadata``)."""
    rng_pose = np.random.default_rng([seed, 2])
    inverse_mount = np.linalg.inv(mount)
    topics: dict[str, None] = {"/tf_static": None, "/tf": None}
    generation = {"format_version": FORMAT_VERSION, **generation,
                  "frames": {"count": len(poses), "start_ns": START_NS, "period_ns": PERIOD_NS,
                             "latency_ns": LATENCY_NS},
                  "roi": list(roi)}
    with Ros2LogWriter(path) as log:
        log.write("/tf_static", "tf2_msgs/msg/TFMessage", messages.tf_message(START_NS, statics),
                  START_NS)
        for index, pose in enumerate(poses):
            stamp = START_NS + index * PERIOD_NS
            logged = perturb_pose(pose, pose_noise, rng_pose) @ inverse_mount
            log.write("/tf", "tf2_msgs/msg/TFMessage",
                      messages.tf_message(stamp, [("world", "base_link", logged)]), stamp)
            frame(_TopicRecorder(log, topics), index, stamp)
        if scene_metadata:
            log.add_metadata("scan2cage.scene", {"fixed_frame": "world",
                                                 "roi": _roi_text(roi),
                                                 "dimension": str(dimension)})
        log.add_metadata("scan2cage.generation", flatten_record(generation))
        log.add_attachment(*truth)
        log.add_attachment("generation.json", "application/json",
                           json.dumps(generation, indent=1, sort_keys=True).encode())
    return LogSummary(Path(path), len(poses), tuple(topics), roi, generation)


def _common(generator: str, obj: Object2D | Object3D, seed: int, pose_noise: PoseNoise,
            poses: list[np.ndarray], views: str, range_error: float | None) -> dict[str, Any]:
    assumptions: dict[str, Any] = {
        "min_feature_radius_m": obj.min_feature_radius_m,
        # the t the bounds may assume: min(wall chord, 2ρ) (convex fillets of radius ρ hold
        # no inside disc / ball wider than 2ρ); the chord itself is in object.*
        "min_wall_thickness_m": obj.thickness_assumption_m,
        "surface_tolerance_m": obj.surface_tolerance_m,
        "pose_error_translation_m": pose_noise.translation_m,
        "pose_error_rotation_rad": pose_noise.rotation_rad,
    }
    if range_error is not None:
        assumptions["range_noise_bound_m"] = range_error
    return {"generator": f"scan2cage.synthetic.logs.{generator}", "seed": seed,
            "object": _object_record(obj), "pose_noise": dataclasses.asdict(pose_noise),
            "views": {"label": views, "count": len(poses),
                      "true_sensor_poses": [_pose_list(p) for p in poses]},
            "assumptions": assumptions,
            "ground_truth": {"frame": "world"}}


def write_planar_log(path: str | os.PathLike[str], obj: Object2D, poses: Sequence[np.ndarray], *,
                     placement: tuple[float, float, float] = (0.0, 0.0, 0.0),
                     lidar: PlanarLidar = PLANAR_LIDAR, noise: RangeNoise = RANGE_NOISE,
                     pose_noise: PoseNoise = NO_PLANAR_POSE_NOISE, seed: int = 0,
                     roi_margin_m: float = 0.05, views: str = "custom") -> LogSummary:
    """A LaserScan log of a 2D object placed at (x, y, yaw), one scan per lidar pose.

    ``poses`` are the ``laser`` frame's true poses (z axis vertical); the
    object is extruded into a tall prism so the scan plane height does not
    matter.
    """
    poses = _check_poses(poses, planar=True)
    if not pose_noise.planar:
        raise InvalidInput("a planar scene needs planar pose noise (PoseNoise(planar=True))")
    polygon = obj.placed(*placement)
    scene = RayScene([prism(polygon)])
    rng = np.random.default_rng([seed, 1])
    error = noise.bound_m + RAYCAST_TOLERANCE_M
    generation = _common("write_planar_log", obj, seed, pose_noise, poses, views, error)
    generation |= {
        "dimension": 2,
        "placement": dict(zip(("x", "y", "yaw"), map(float, placement), strict=True)),
        "sensor": {"type": "planar_lidar", "topic": "/scan", "frame_id": "laser",
                   "beams": lidar.beam_count, **dataclasses.asdict(lidar)},
        "range_noise": dataclasses.asdict(noise),
        "range_error_bound_m": error,
        "no_return": _NO_RETURN,
    }
    generation["ground_truth"]["attachment"] = "ground_truth.geojson"

    def frame(log: _TopicRecorder, index: int, stamp: int) -> None:
        _, ranges = cast_planar_lidar(scene, poses[index], lidar, noise, rng)
        log.write("/scan", "sensor_msgs/msg/LaserScan",
                  messages.laser_scan(stamp, "laser", lidar, ranges, PERIOD_NS * 1e-9),
                  stamp + LATENCY_NS)

    xmin, ymin, xmax, ymax = polygon.bounds
    truth = ("ground_truth.geojson", "application/geo+json",
             json.dumps(obj.geojson(*placement)).encode())
    return _write(path, dimension=2, roi=_roi((xmin, ymin), (xmax, ymax), roi_margin_m),
                  truth=truth, generation=generation,
                  statics=[("base_link", "laser", _LASER_MOUNT)], mount=_LASER_MOUNT,
                  poses=poses, pose_noise=pose_noise, seed=seed, frame=frame)


def _placed(obj: Object3D, stand: Tabletop) -> trimesh.Trimesh:
    """``obj`` placed at ``stand`` with float32 vertices (what is cast is what is attached)."""
    mesh = obj.placed(stand.x, stand.y, stand.z, stand.yaw)
    return trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float32).astype(np.float64),
                           mesh.faces, process=False)


def _tabletop_scene(obj: Object3D, stand: Tabletop,
                    others: Sequence[tuple[Object3D, Tabletop]] = (),
                    ) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """The ground truth (the placed object, and the ``others`` beside it: their union) and
    every mesh of the scene (the table of ``stand`` too)."""
    placed = [_placed(obj, stand), *(_placed(o, s) for o, s in others)]
    truth = placed[0] if len(placed) == 1 else trimesh.util.concatenate(placed)
    meshes = list(placed)
    if stand.table:
        table = trimesh.creation.box((stand.table_size_m, stand.table_size_m,
                                      stand.table_thickness_m))
        table.apply_translation([stand.x, stand.y, stand.z - stand.table_thickness_m / 2])
        meshes.append(table)
    return truth, meshes


def _common3d(generator: str, obj: Object3D, stand: Tabletop, seed: int, pose_noise: PoseNoise,
              poses: list[np.ndarray], views: str, range_error: float | None,
              sensor: dict[str, Any]) -> dict[str, Any]:
    generation = _common(generator, obj, seed, pose_noise, poses, views, range_error)
    generation |= {"dimension": 3, "placement": dataclasses.asdict(stand), "sensor": sensor,
                   "support_plane_z_m": stand.z if stand.table else None}
    generation["ground_truth"]["attachment"] = "ground_truth.ply"
    return generation


def _truth_ply(truth: trimesh.Trimesh) -> tuple[str, str, bytes]:
    return ("ground_truth.ply", "application/x-ply",
            trimesh.exchange.ply.export_ply(truth, encoding="binary"))


def _camera_statics(optical: str) -> list[tuple[str, str, np.ndarray]]:
    return [("base_link", "camera_link", _CAMERA_MOUNT), ("camera_link", optical,
                                                          OPTICAL_FROM_BODY)]


def write_depth_log(path: str | os.PathLike[str], obj: Object3D, poses: Sequence[np.ndarray], *,
                    stand: Tabletop = Tabletop(), camera: PinholeCamera = CAMERA,
                    encoding: str = "32FC1", noise: RangeNoise = RANGE_NOISE,
                    pose_noise: PoseNoise = NO_POSE_NOISE, seed: int = 0,
                    roi_margin_m: float = 0.03, views: str = "custom",
                    others: Sequence[tuple[Object3D, Tabletop]] = (),
                    scene_metadata: bool = True) -> LogSummary:
    """A depth-camera log (Image 32FC1 / 16UC1 + CameraInfo), one frame per ``camera_link`` pose.

    ``others``: more objects standing on the table of ``stand`` (their ``Tabletop.table``
    is not used); the ground truth is then the union of all. ``scene_metadata`` False
    writes no ``scan2cage.scene`` ROI: a tabletop scene as a robot records it.
    """
    if encoding not in messages.DEPTH_ENCODINGS:
        raise InvalidInput(f"depth encoding {encoding!r}: expected one of "
                           f"{messages.DEPTH_ENCODINGS}")
    poses = _check_poses(poses, planar=False)
    truth, meshes = _tabletop_scene(obj, stand, others)
    scene = RayScene(meshes)
    rng = np.random.default_rng([seed, 1])
    quantisation = 0.0005 / camera.max_off_axis_cos() if encoding == "16UC1" else 0.0
    error = noise.bound_m + RAYCAST_TOLERANCE_M + quantisation
    optical = "camera_depth_optical_frame"
    sensor = {"type": "depth_camera", "topic": "/camera/depth/image_raw",
              "info_topic": "/camera/depth/camera_info", "frame_id": optical,
              "encoding": encoding, **dataclasses.asdict(camera)}
    generation = _common3d("write_depth_log", obj, stand, seed, pose_noise, poses, views, error,
                           sensor)
    generation |= {"range_noise": dataclasses.asdict(noise), "range_error_bound_m": error,
                   "depth_quantisation_range_m": quantisation, "no_return": _NO_RETURN}
    if others:  # the declared assumptions hold for every object of the scene
        generation["other_objects"] = [{"object": _object_record(o),
                                        "placement": dataclasses.asdict(s)} for o, s in others]
        every = [obj, *(o for o, _ in others)]
        generation["assumptions"] |= {
            "min_feature_radius_m": min(o.min_feature_radius_m for o in every),
            "min_wall_thickness_m": min(o.thickness_assumption_m for o in every),
            "surface_tolerance_m": max(o.surface_tolerance_m for o in every)}
    z_axis = camera.directions()[..., 2]

    def frame(log: _TopicRecorder, index: int, stamp: int) -> None:
        _, ranges = cast_depth_camera(scene, poses[index] @ OPTICAL_FROM_BODY, camera, noise, rng)
        log.write("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo",
                  messages.camera_info(stamp, optical, camera), stamp + LATENCY_NS)
        log.write("/camera/depth/image_raw", "sensor_msgs/msg/Image",
                  messages.depth_image(stamp, optical, ranges * z_axis, encoding),
                  stamp + LATENCY_NS)

    return _write(path, dimension=3, roi=_roi(truth.bounds[0], truth.bounds[1], roi_margin_m),
                  truth=_truth_ply(truth), generation=generation,
                  statics=_camera_statics(optical), mount=_CAMERA_MOUNT, poses=poses,
                  pose_noise=pose_noise, seed=seed, frame=frame, scene_metadata=scene_metadata)


def write_lidar3d_log(path: str | os.PathLike[str], obj: Object3D, poses: Sequence[np.ndarray], *,
                      stand: Tabletop = Tabletop(), lidar: SphericalLidar = SPHERICAL_LIDAR,
                      noise: RangeNoise = RANGE_NOISE, pose_noise: PoseNoise = NO_POSE_NOISE,
                      seed: int = 0, roi_margin_m: float = 0.03,
                      views: str = "custom") -> LogSummary:
    """A 3D-lidar log: organised PointCloud2 (rows = elevations) per ``lidar`` pose."""
    poses = _check_poses(poses, planar=False)
    truth, meshes = _tabletop_scene(obj, stand)
    scene = RayScene(meshes)
    rng = np.random.default_rng([seed, 1])
    error = noise.bound_m + RAYCAST_TOLERANCE_M
    sensor = {"type": "spherical_lidar", "topic": "/lidar/points", "frame_id": "lidar",
              **dataclasses.asdict(lidar)}
    generation = _common3d("write_lidar3d_log", obj, stand, seed, pose_noise, poses, views,
                           error, sensor)
    generation |= {"range_noise": dataclasses.asdict(noise), "range_error_bound_m": error,
                   "no_return": _NO_RETURN}
    directions = lidar.directions()

    def frame(log: _TopicRecorder, index: int, stamp: int) -> None:
        _, ranges = cast_spherical_lidar(scene, poses[index], lidar, noise, rng)
        points = np.where(np.isfinite(ranges)[..., None], ranges[..., None] * directions, np.nan)
        log.write("/lidar/points", "sensor_msgs/msg/PointCloud2",
                  messages.organised_cloud(stamp, "lidar", points), stamp + LATENCY_NS)

    return _write(path, dimension=3, roi=_roi(truth.bounds[0], truth.bounds[1], roi_margin_m),
                  truth=_truth_ply(truth), generation=generation,
                  statics=[("base_link", "lidar", _LIDAR_MOUNT)], mount=_LIDAR_MOUNT,
                  poses=poses, pose_noise=pose_noise, seed=seed, frame=frame)


def write_color_log(path: str | os.PathLike[str], obj: Object3D, poses: Sequence[np.ndarray], *,
                    stand: Tabletop = Tabletop(), camera: PinholeCamera = CAMERA,
                    image_format: str = "jpeg", texture_cell_m: float = 0.004,
                    pose_noise: PoseNoise = NO_POSE_NOISE, seed: int = 0,
                    roi_margin_m: float = 0.03, views: str = "custom") -> LogSummary:
    """Textured colour views (CompressedImage jpeg/png, or Image rgb8) + CameraInfo per pose."""
    if image_format not in ("jpeg", "png", "rgb8"):
        raise InvalidInput(f"image format {image_format!r}: expected 'jpeg', 'png' or 'rgb8'")
    poses = _check_poses(poses, planar=False)
    truth, meshes = _tabletop_scene(obj, stand)
    scene = RayScene(meshes)
    textures = [Texture(texture_cell_m, seed), Texture(2 * texture_cell_m, seed + 1)]
    optical = "camera_color_optical_frame"
    topic = ("/camera/color/image_raw" if image_format == "rgb8"
             else "/camera/color/image_raw/compressed")
    sensor = {"type": "colour_camera", "topic": topic, "info_topic": "/camera/color/camera_info",
              "frame_id": optical, "image_format": image_format,
              "texture": {"kind": "solid value noise, 2 octaves", "object_cell_m": texture_cell_m,
                          "table_cell_m": 2 * texture_cell_m},
              **dataclasses.asdict(camera)}
    generation = _common3d("write_color_log", obj, stand, seed, pose_noise, poses, views, None,
                           sensor)

    def frame(log: _TopicRecorder, index: int, stamp: int) -> None:
        rgb = render_textured(scene, poses[index] @ OPTICAL_FROM_BODY, camera,
                              textures[:len(meshes)])
        log.write("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo",
                  messages.camera_info(stamp, optical, camera), stamp + LATENCY_NS)
        if image_format == "rgb8":
            log.write(topic, "sensor_msgs/msg/Image", messages.rgb_image(stamp, optical, rgb),
                      stamp + LATENCY_NS)
        else:
            log.write(topic, "sensor_msgs/msg/CompressedImage",
                      messages.compressed_image(stamp, optical, encode_image(rgb, image_format),
                                                image_format), stamp + LATENCY_NS)

    return _write(path, dimension=3, roi=_roi(truth.bounds[0], truth.bounds[1], roi_margin_m),
                  truth=_truth_ply(truth), generation=generation,
                  statics=_camera_statics(optical), mount=_CAMERA_MOUNT, poses=poses,
                  pose_noise=pose_noise, seed=seed, frame=frame)
