"""Sparse reconstruction of posed colour views with pycolmap: metric points in the fixed frame.

Steps (pycolmap 4.x, CPU): ``extract_features`` (SIFT) → ``match_image_pairs``
on the pairs whose optical axes (from TF) are within ``max_pair_angle_deg`` →
one of two paths:

* ``known_poses``: a ``Reconstruction`` holding the logged intrinsics and
  the TF poses, then ``triangulate_points`` (poses and intrinsics held fixed,
  only points refined): metric, in the fixed frame by construction;
* ``mapping``: ``incremental_mapping`` (intrinsics fixed, poses free), the
  largest model, then a similarity aligning its camera centres to the TF
  centres by LO-RANSAC Umeyama (``estimate_sim3d_robust``); cameras farther
  than ``alignment_inlier_m`` from their TF centre after alignment are
  dropped. The aligned poses' error is then the declared TF error plus the
  alignment residual (:attr:`SparseModel.extra_pose_error_m` / ``_rad``).

``path="auto"`` takes ``known_poses`` unless the TF poses are *too noisy*: the
median epipolar error of the verified matches under the TF poses (see
:mod:`~scan2cage.multiview.epipolar`) exceeds ``max_pose_epipolar_px``.

Pixel coordinates here follow ROS (pixel centres at integers); COLMAP puts
the upper-left pixel's centre at (0.5, 0.5), so principal points get +0.5 on
the way in (:meth:`~scan2cage.ingest.camera.CameraModel.colmap_camera`) and
keypoints −0.5 on the way out. Work happens in a temporary
directory that is always removed.
"""

from __future__ import annotations

import itertools
import math
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
from PIL import Image

from scan2cage.errors import InvalidInput
from scan2cage.ingest.camera import COLMAP_PIXEL_OFFSET, CameraModel
from scan2cage.ingest.colourimage import CameraView
from scan2cage.multiview.epipolar import pair_epipolar_errors

__all__ = ["PATHS", "SfmOptions", "SparseModel", "reconstruct"]

PATHS = ("auto", "known_poses", "mapping")


@dataclass(frozen=True)
class SfmOptions:
    """Feature, matching and reconstruction settings (pixels, degrees, metres)."""

    first_octave: int = 0  # SIFT: -1 upsamples the image ×2 (≈3× the features and the time)
    max_num_features: int = 4096
    max_image_size: int = 1024  # SIFT runs on images downscaled to this longest side
    max_pair_angle_deg: float = 75.0  # match only views whose optical axes are this close
    min_pair_inliers: int = 15  # verified matches a pair needs to count as overlapping
    path: str = "auto"
    max_pose_epipolar_px: float = 2.0  # "too noisy" threshold on the TF poses
    alignment_inlier_m: float = 0.02  # mapping path: camera-centre inlier threshold
    #: feature-matching threads; None: every CPU (the CLI and a batch worker pass their
    #: process's share). Extraction and mapping always run on one: with more, COLMAP numbers
    #: the images in the order they finish, and incremental mapping orders its points by
    #: thread timing, so the points differed from run to run.
    num_threads: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.path not in PATHS:
            raise InvalidInput(f"reconstruction path {self.path!r}; expected one of {PATHS}")
        for name in ("max_pair_angle_deg", "max_pose_epipolar_px", "alignment_inlier_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be finite and > 0, got {value!r}")
        threads = 1 if self.num_threads is None else self.num_threads
        if (self.max_num_features < 16 or threads < 1 or self.min_pair_inliers < 8
                or self.max_image_size < 64):
            raise InvalidInput(f"need max_num_features ≥ 16, num_threads ≥ 1, "
                               f"min_pair_inliers ≥ 8 and max_image_size ≥ 64, got "
                               f"{self.max_num_features}, {self.num_threads}, "
                               f"{self.min_pair_inliers}, {self.max_image_size}")


@dataclass(frozen=True)
class SparseModel:
    """Triangulated points with their tracks, in the fixed frame (metres).

    Track of point i: observations ``track_start[i]:track_start[i + 1]`` of
    ``track_view`` (index into ``views``), ``track_pixel`` (ROS pixel
    coordinates of the keypoint) and ``track_scale`` (its SIFT scale).
    ``poses[v]`` is the camera-to-fixed pose the points were triangulated
    with (the TF pose, or the aligned SfM pose), NaN for views that were not
    registered.
    """

    views: tuple[CameraView, ...]
    poses: np.ndarray  # (v, 4, 4)
    points: np.ndarray  # (n, 3)
    track_start: np.ndarray  # (n + 1,)
    track_view: np.ndarray  # (m,)
    track_pixel: np.ndarray  # (m, 2)
    track_scale: np.ndarray  # (m,) SIFT keypoint scale (pixels)
    path: str
    extra_pose_error_m: float = 0.0  # added to the declared TF error (mapping path)
    extra_pose_error_rad: float = 0.0
    report: dict[str, Any] = field(default_factory=dict)

    @property
    def track_point(self) -> np.ndarray:
        """The point each observation belongs to, (m,): ``track_start`` inverted."""
        return np.repeat(np.arange(len(self.points)), np.diff(self.track_start))


def reconstruct(views: Sequence[CameraView], options: SfmOptions = SfmOptions()) -> SparseModel:
    """Features, matches and triangulated points of ``views`` (see the module docstring).

    Raises InvalidInput for fewer than two views or when no pair of views
    shares enough verified matches.
    """
    views = tuple(views)
    if len(views) < 2:
        raise InvalidInput(f"multi-view reconstruction needs at least 2 views, got {len(views)}")
    pycolmap.set_random_seed(options.seed)
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="scan2cage-sfm-") as tmp:
        work = Path(tmp)
        t = time.perf_counter()
        names = _write_images(views, work / "images")
        _extract(views, names, work, options)
        timings["extraction"] = time.perf_counter() - t
        t = time.perf_counter()
        pairs = _candidate_pairs(views, options.max_pair_angle_deg)
        _match(pairs, names, work, options)
        timings["matching"] = time.perf_counter() - t
        t = time.perf_counter()
        db = pycolmap.Database.open(work / "database.db")
        try:
            ids = {im.name: im.image_id for im in db.read_all_images()}
            index_of = {ids[n]: i for i, n in enumerate(names)}
            keypoints = {ids[n]: db.read_keypoints(ids[n]).astype(float) for n in names}
            matches = _verified_matches(db, index_of, keypoints, options.min_pair_inliers)
            check = _pose_check(views, matches)
            cameras = {c.camera_id: c for c in db.read_all_cameras()}
            camera_of = {im.image_id: im.camera_id for im in db.read_all_images()}
        finally:
            db.close()
        timings["pose_check"] = time.perf_counter() - t
        overlap = _overlap_report(len(views), pairs, matches)
        if not matches:
            raise InvalidInput(
                f"no two of the {len(views)} views share {options.min_pair_inliers} verified "
                f"feature matches (pairs tried: {len(pairs)}; views overlap too little or the "
                "scene has too little texture)")
        path = options.path
        if path == "auto":
            path = "mapping" if check["median_px"] > options.max_pose_epipolar_px else "known_poses"
        t = time.perf_counter()
        if path == "known_poses":
            rec = _triangulate_known(views, names, ids, cameras, camera_of, work, options)
            poses = np.array([v.pose for v in views])
            alignment: dict[str, Any] = {}
        else:
            rec, poses, alignment = _map_and_align(views, names, index_of, work, options)
        timings["triangulation"] = time.perf_counter() - t
    points, start, track_view, track_pixel, track_scale, errors = _tracks(rec, index_of,
                                                                          keypoints)
    report = {
        "path": path, "path_requested": options.path, "options": asdict(options),
        "threads": {"extraction": 1, "matching": _threads(options), "mapping": 1},
        "pose_check": check, "overlap": overlap, "alignment": alignment,
        "views": len(views), "views_registered": len(np.unique(track_view)),
        "points": len(points), "observations": len(track_view),
        "mean_track_length": float(np.diff(start).mean()) if len(points) else 0.0,
        "reprojection_error_px": {"mean": float(errors.mean()) if len(errors) else None,
                                  "max": float(errors.max()) if len(errors) else None},
        "timings_s": timings,
    }
    return SparseModel(views, poses, points, start, track_view, track_pixel, track_scale, path,
                       alignment.get("max_residual_m", 0.0),
                       alignment.get("max_rotation_residual_rad", 0.0), report)


# -- pycolmap steps -------------------------------------------------------------------------


def _write_images(views: tuple[CameraView, ...], folder: Path) -> list[str]:
    folder.mkdir()
    names = [f"view_{i:04d}.png" for i in range(len(views))]
    for name, view in zip(names, views, strict=True):
        Image.fromarray(view.image).save(folder / name, compress_level=1)
    return names


def _colmap_camera(model: CameraModel, camera_id: int) -> pycolmap.Camera:
    """The pycolmap camera of a ROS camera model (principal point in COLMAP's pixels)."""
    name, params = model.colmap_camera()
    if name == "OPENCV" and not any(params[4:]):
        name, params = "PINHOLE", params[:4]
    camera = pycolmap.Camera(model=name, width=model.width, height=model.height,
                             params=params, camera_id=camera_id)
    camera.has_prior_focal_length = True
    return camera


def _threads(options: SfmOptions) -> int:
    """Matching threads: the option, else every CPU."""
    return options.num_threads or os.cpu_count() or 1


def _extract(views: tuple[CameraView, ...], names: list[str], work: Path,
             options: SfmOptions) -> None:
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1  # reproducible image order (SfmOptions.num_threads)
    extraction.max_image_size = options.max_image_size
    extraction.sift.first_octave = options.first_octave
    extraction.sift.max_num_features = options.max_num_features
    db_path = work / "database.db"
    pycolmap.extract_features(db_path, work / "images", names,
                              camera_mode=pycolmap.CameraMode.PER_IMAGE,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    db = pycolmap.Database.open(db_path)
    try:
        for image in db.read_all_images():
            view = views[names.index(image.name)]
            db.update_camera(_colmap_camera(view.camera, image.camera_id))
    finally:
        db.close()


def _candidate_pairs(views: tuple[CameraView, ...], max_angle_deg: float
                     ) -> list[tuple[int, int]]:
    """Index pairs whose optical axes (TF) are within ``max_angle_deg`` of each other."""
    axes = np.array([v.pose[:3, 2] for v in views])
    cos_max = math.cos(math.radians(max_angle_deg))
    return [(i, j) for i, j in itertools.combinations(range(len(views)), 2)
            if axes[i] @ axes[j] >= cos_max]


def _match(pairs: list[tuple[int, int]], names: list[str], work: Path,
           options: SfmOptions) -> None:
    if not pairs:
        return
    pair_file = work / "pairs.txt"
    pair_file.write_text("\n".join(f"{names[i]} {names[j]}" for i, j in pairs) + "\n")
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = _threads(options)
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pair_file)
    verification = pycolmap.TwoViewGeometryOptions()
    verification.min_num_inliers = options.min_pair_inliers
    verification.ransac.random_seed = options.seed
    pycolmap.match_image_pairs(work / "database.db", matching_options=matching,
                               pairing_options=pairing, verification_options=verification,
                               device=pycolmap.Device.cpu)


def _verified_matches(db: pycolmap.Database, index_of: dict[int, int],
                      keypoints: dict[int, np.ndarray], min_inliers: int
                      ) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    """(i, j) → ROS pixel coordinates (k, 2) in view i and view j of the verified matches."""
    pixels = {i: k[:, :2] - COLMAP_PIXEL_OFFSET for i, k in keypoints.items()}
    out = {}
    for pair_id, geometry in zip(*db.read_two_view_geometries(), strict=True):
        inliers = np.asarray(geometry.inlier_matches)
        if len(inliers) < min_inliers:
            continue
        a, b = pycolmap.pair_id_to_image_pair(pair_id)
        out[(index_of[a], index_of[b])] = (pixels[a][inliers[:, 0]], pixels[b][inliers[:, 1]])
    return out


def _pose_check(views: tuple[CameraView, ...],
                matches: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    errors = [pair_epipolar_errors(views[i], views[j], pi, pj)
              for (i, j), (pi, pj) in matches.items()]
    errors = np.concatenate(errors) if errors else np.zeros(0)
    errors = errors[np.isfinite(errors)]
    return {"matches_checked": len(errors),
            "median_px": float(np.median(errors)) if len(errors) else 0.0,
            "p90_px": float(np.percentile(errors, 90)) if len(errors) else 0.0}


def _overlap_report(n_views: int, pairs: list[tuple[int, int]],
                    matches: dict[tuple[int, int], Any]) -> dict[str, Any]:
    linked = np.zeros(n_views, dtype=bool)
    for i, j in matches:
        linked[i] = linked[j] = True
    return {"pairs_tried": len(pairs), "pairs_overlapping": len(matches),
            "views_without_overlap": [int(i) for i in np.flatnonzero(~linked)]}


def _mapper_options(options: SfmOptions) -> pycolmap.IncrementalPipelineOptions:
    mapper = pycolmap.IncrementalPipelineOptions()
    mapper.num_threads = 1  # reproducible points (SfmOptions.num_threads)
    mapper.random_seed = options.seed
    mapper.ba_refine_focal_length = False
    mapper.ba_refine_principal_point = False
    mapper.ba_refine_extra_params = False
    mapper.mapper.abs_pose_refine_focal_length = False
    mapper.mapper.abs_pose_refine_extra_params = False
    mapper.min_model_size = 3
    return mapper


def _triangulate_known(views: tuple[CameraView, ...], names: list[str], ids: dict[str, int],
                       cameras: dict[int, pycolmap.Camera], camera_of: dict[int, int],
                       work: Path, options: SfmOptions) -> pycolmap.Reconstruction:
    rec = pycolmap.Reconstruction()
    for camera in cameras.values():
        rec.add_camera_with_trivial_rig(camera)
    for name, view in zip(names, views, strict=True):
        cam_from_world = np.linalg.inv(view.pose)
        rigid = pycolmap.Rigid3d(pycolmap.Rotation3d(cam_from_world[:3, :3]),
                                 cam_from_world[:3, 3])
        image = pycolmap.Image(name=name, camera_id=camera_of[ids[name]], image_id=ids[name])
        rec.add_image_with_trivial_frame(image, rigid)
    out = work / "known_poses"
    out.mkdir()
    return pycolmap.triangulate_points(rec, work / "database.db", work / "images", out,
                                       options=_mapper_options(options), refine_intrinsics=False)


def _map_and_align(views: tuple[CameraView, ...], names: list[str], index_of: dict[int, int],
                   work: Path, options: SfmOptions
                   ) -> tuple[pycolmap.Reconstruction, np.ndarray, dict[str, Any]]:
    out = work / "mapping"
    out.mkdir()
    models = pycolmap.incremental_mapping(work / "database.db", work / "images", out,
                                          options=_mapper_options(options))
    poses = np.full((len(views), 4, 4), np.nan)
    if not models:
        raise InvalidInput(f"incremental mapping registered no model from {len(views)} views "
                           "(too few matches between them)")
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    reg = sorted(rec.reg_image_ids())
    if len(reg) < 3:
        raise InvalidInput(f"incremental mapping registered only {len(reg)} views; aligning to "
                           "the TF poses needs at least 3")
    src = np.array([rec.image(i).projection_center() for i in reg])
    tgt = np.array([views[index_of[i]].pose[:3, 3] for i in reg])
    ransac = pycolmap.RANSACOptions()
    ransac.max_error = options.alignment_inlier_m
    ransac.random_seed = options.seed
    result = pycolmap.estimate_sim3d_robust(src, tgt, ransac)
    if result is None or result["num_inliers"] < 3:
        raise InvalidInput(f"no similarity aligns 3 of the {len(reg)} mapped camera centres to "
                           f"their TF poses within {options.alignment_inlier_m} m")
    sim = result["tgt_from_src"]
    rec.transform(sim)
    residual_m, residual_rad, kept = [], [], []
    for image_id in reg:
        view = views[index_of[image_id]]
        pose = _pose_of(rec.image(image_id))
        r_m = float(np.linalg.norm(pose[:3, 3] - view.pose[:3, 3]))
        cos = (np.trace(pose[:3, :3].T @ view.pose[:3, :3]) - 1) / 2
        r_rad = float(math.acos(min(1.0, max(-1.0, cos))))
        if r_m <= options.alignment_inlier_m:
            poses[index_of[image_id]] = pose
            residual_m.append(r_m)
            residual_rad.append(r_rad)
            kept.append(image_id)
    dropped = sorted(set(reg) - set(kept))
    for image_id in dropped:
        rec.deregister_frame(rec.image(image_id).frame_id)
    alignment = {
        "method": "LO-RANSAC Umeyama (pycolmap.estimate_sim3d_robust) on camera centres",
        "scale": float(sim.scale), "models": len(models), "views_mapped": len(reg),
        "ransac_inliers": int(result["num_inliers"]),
        "views_dropped_as_outliers": [index_of[i] for i in dropped],
        "mean_residual_m": float(np.mean(residual_m)), "max_residual_m": float(max(residual_m)),
        "max_rotation_residual_rad": float(max(residual_rad)),
    }
    return rec, poses, alignment


# -- results ------------------------------------------------------------------------------


def _pose_of(image: pycolmap.Image) -> np.ndarray:
    """Camera-to-world 4×4 pose of a registered image."""
    cam_from_world = np.vstack([image.cam_from_world().matrix(), [0.0, 0.0, 0.0, 1.0]])
    return np.linalg.inv(cam_from_world)


def _tracks(rec: pycolmap.Reconstruction, index_of: dict[int, int],
            keypoints: dict[int, np.ndarray]) -> tuple[np.ndarray, ...]:
    """Points, track offsets, views, ROS keypoint pixels, keypoint scales (pixels) and the
    reprojection error of each observation (pixels)."""
    registered = set(rec.reg_image_ids())
    points, lengths, images, owners, pixels, scales = [], [], [], [], [], []
    for point in rec.points3D.values():
        elements = [e for e in point.track.elements if e.image_id in registered]
        if not elements:
            continue
        for e in elements:
            images.append(e.image_id)
            owners.append(len(points))
            pixels.append(rec.image(e.image_id).points2D[e.point2D_idx].xy)
            a11, a12, a21, a22 = keypoints[e.image_id][e.point2D_idx, 2:6]
            scales.append(math.sqrt(abs(a11 * a22 - a12 * a21)))
        points.append(point.xyz)
        lengths.append(len(elements))
    xyz = np.asarray(points, dtype=float).reshape(-1, 3)
    images_arr = np.asarray(images, dtype=np.int64)
    owner = np.asarray(owners, dtype=np.int64)
    pixel = np.asarray(pixels, dtype=float).reshape(-1, 2)
    error = np.zeros(len(owner))
    for image_id in np.unique(images_arr):
        image = rec.image(int(image_id))
        sel = images_arr == image_id
        matrix = image.cam_from_world().matrix()
        projected = image.camera.img_from_cam(xyz[owner[sel]] @ matrix[:, :3].T + matrix[:, 3],
                                              check_cheirality=False)
        error[sel] = np.linalg.norm(projected - pixel[sel], axis=1)
    start = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    views = np.array([index_of[int(i)] for i in images_arr], dtype=np.int64)
    return (xyz, start, views, pixel - COLMAP_PIXEL_OFFSET,
            np.asarray(scales, dtype=float), error)
