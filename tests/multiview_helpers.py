"""Shared helpers for the multi-view tests: small textured logs, re-posed copies, ground truth.

Rendering is the slow part, so each object is rendered once per session
(320×240, 12 views on a ring) and logs with other (noisy) TF poses are
written from the same pictures: the cameras saw from the true poses, the
TF says something within the declared error, as in
``scan2cage.synthetic.logs``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh
from synthetic_helpers import object3d

from scan2cage.ingest.loader import open_view_log
from scan2cage.ingest.writer import Ros2LogWriter
from scan2cage.synthetic import messages
from scan2cage.synthetic.logs import Tabletop, write_color_log
from scan2cage.synthetic.render import encode_image
from scan2cage.synthetic.sensors import PinholeCamera
from scan2cage.synthetic.viewpoints import PoseNoise, perturb_pose, ring_poses

CAMERA = PinholeCamera(width=320, height=240, fx=262.5, fy=262.5, cx=159.5, cy=119.5)
STAND = Tabletop()  # object on a 0.6 m table at the origin, top at z = 0.75
VIEWS = 12
RING_M, ELEVATION_DEG = 0.3, 30.0
OPTICAL = "camera_color_optical_frame"


def centre(name: str) -> np.ndarray:
    return object3d(name).placed(STAND.x, STAND.y, STAND.z, STAND.yaw).bounds.mean(axis=0)


def render_log(path: Path, name: str, seed: int, views: int = VIEWS) -> Path:
    """An exact-pose log of ``name``: ``views`` rgb8 pictures on a ring, texture from ``seed``."""
    write_color_log(path, object3d(name), ring_poses(centre(name), RING_M, views, ELEVATION_DEG,
                                                     start_deg=17.0 * seed),
                    stand=STAND, camera=CAMERA, image_format="rgb8", seed=seed)
    return path


def write_views(path: Path, images: list[np.ndarray], poses: list[np.ndarray], *,
                camera: PinholeCamera = CAMERA, roi: tuple[float, ...] | None = None,
                attachments: dict[str, bytes] | None = None, info: bool = True,
                formats: list[str] | None = None) -> Path:
    """A colour log: one picture (+ CameraInfo unless ``info`` is False) and a world →
    optical-frame /tf per picture. ``formats[i]``: "rgb8" (default, a raw Image), "png" or
    "jpeg" (a CompressedImage), "garbage" (a CompressedImage no decoder reads) or "yuv422"
    (a raw Image in an encoding scan2cage does not read)."""
    with Ros2LogWriter(path) as log:
        for i, (rgb, pose) in enumerate(zip(images, poses, strict=True)):
            stamp = 1_000_000_000 * (i + 1)
            log.write("/tf", "tf2_msgs/msg/TFMessage",
                      messages.tf_message(stamp, [("world", OPTICAL, pose)]), stamp)
            if info:
                log.write("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo",
                          messages.camera_info(stamp, OPTICAL, camera), stamp + 1)
            fmt = (formats or ["rgb8"] * len(images))[i]
            if fmt in ("rgb8", "yuv422"):
                image = messages.rgb_image(stamp, OPTICAL, rgb)
                image["encoding"] = fmt
                log.write("/camera/color/image_raw", "sensor_msgs/msg/Image", image, stamp + 1)
                continue
            data = b"not an image" if fmt == "garbage" else encode_image(rgb, fmt)
            log.write("/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                      messages.compressed_image(stamp, OPTICAL, data,
                                                "jpeg" if fmt == "garbage" else fmt),
                      stamp + 1)
        scene = {"fixed_frame": "world", "dimension": "3"}
        if roi is not None:
            scene["roi"] = ",".join(f"{v:.4f}" for v in roi)
        log.add_metadata("scan2cage.scene", scene)
        for name, data in (attachments or {}).items():
            log.add_attachment(name, "application/octet-stream", data)
    return path


def reposed_log(source: Path, path: Path, noise: PoseNoise, seed: int) -> Path:
    """``source``'s pictures with TF poses perturbed within ``noise`` (uniform, seeded)."""
    with open_view_log(source) as src:
        views = list(src.views())
        roi = src.report.scene.roi
        attachments = dict(src.report.ground_truth)
    rng = np.random.default_rng([seed, 7])
    poses = [perturb_pose(v.pose, noise, rng) for v in views]
    return write_views(path, [v.image for v in views], poses, roi=roi, attachments=attachments)


class Truth:
    """The true scene of a synthetic log: the object mesh and its table (a box)."""

    def __init__(self, ground_truth: dict[str, bytes]):
        generation = json.loads(ground_truth["generation.json"])
        self.object = trimesh.load(io.BytesIO(ground_truth["ground_truth.ply"]), file_type="ply")
        place = generation["placement"]
        table = trimesh.creation.box((place["table_size_m"], place["table_size_m"],
                                      place["table_thickness_m"]))
        table.apply_translation([place["x"], place["y"],
                                 place["z"] - place["table_thickness_m"] / 2])
        self.meshes = [self.object, table] if place["table"] else [self.object]
        self.scene = o3d.t.geometry.RaycastingScene()
        for mesh in self.meshes:
            self.scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                                     o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
        self.tolerance = generation["assumptions"]["surface_tolerance_m"] + 1e-5  # + float32
        self.generation = generation

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance of each point to the true surface."""
        return self.scene.compute_distance(
            o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(float)

    def inside(self, points: np.ndarray) -> np.ndarray:
        return self.scene.compute_occupancy(
            o3d.core.Tensor(np.asarray(points, np.float32))).numpy() > 0


def voxel_of(grid, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index tuple, in-grid mask) of the grid cells holding ``points``."""
    idx = np.floor((points - grid.origin) / grid.cell).astype(int)
    ok = np.all((idx >= 0) & (idx < np.asarray(grid.shape)), axis=1)
    return tuple(idx[ok].T), ok


def soundness_samples(truth: Truth, roi: tuple[float, ...], spacing: float, seed: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Jittered lattice samples of the ROI with their true occupancy, plus surface samples
    (counted as inside: the bounds are closed sets)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(roi[:3]), np.asarray(roi[3:])
    axes = [np.arange(a + spacing / 2, b, spacing) for a, b in zip(lo, hi, strict=True)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    lattice += rng.uniform(-spacing / 2, spacing / 2, lattice.shape)
    lattice = np.clip(lattice, lo, hi)
    inside = truth.inside(lattice)
    surface = np.concatenate([trimesh.sample.sample_surface(m, 20000, seed=seed)[0]
                              for m in truth.meshes])
    surface = surface[np.all((surface >= lo) & (surface <= hi), axis=1)]
    points = np.concatenate([lattice, surface])
    return points, np.concatenate([inside, np.ones(len(surface), dtype=bool)])
