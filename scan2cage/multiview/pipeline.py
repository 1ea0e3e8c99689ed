"""A log of posed colour images → sound P⁻/P⁺, through the same carver as range data.

``multiview_bounds`` = ``carve(multiview_rays(...))`` chains: view selection
(:mod:`selection`) → pycolmap reconstruction (:mod:`sfm`) → per-point ε
(:mod:`uncertainty`) → contour filter (:mod:`visibility`) → one RayBundle
per camera (:mod:`rays`) → :class:`~scan2cage.perception.volume.VolumeCarver`. It returns the
perception :class:`~scan2cage.perception.bounds.Bounds`, whose ``stats``
carry the reconstruction report under ``"multiview"``.

The assumptions the carving rests on are the user's, with three values
derived from the images (and written in the result's ``assumptions``):

* ``range_noise`` = the smallest ε among the points kept (held below t/2):
  each RayBundle carries every ray's own ε in ``range_noise`` and the carver
  uses max(``range_noise``, own ε) per ray, so each ray gets exactly its
  point's ε. A ray with ε ≥ t/2 still carves its free segment but certifies
  nothing (noisy TF poses give most rays such an ε). Points with ε above
  ``max_carving_noise_m`` (default 2·t: they carve little) or above the
  ``carving_noise_quantile`` of all ε are left out;
* ``pose_error_translation`` = the declared one plus the alignment residual
  (mapping path);
* ``pose_error_rotation`` = the declared one (plus the alignment residual)
  plus the largest lateral error angle of a ray (k·σ·θ plus the snapping to
  the ray grid, see :mod:`rays`): it acts like a rotation of that ray about
  the camera.

Sparse points give loose bounds: ``stats["unknown_fraction"]`` says how
much of the region stayed undecided; no surface is invented between points.
So, unless ``MultiviewOptions.dense`` is None, each registered view also gets
a dense depth map from rectified pairs (:mod:`dense`), carved beside the
sparse points as one image-organised RayBundle per view with its own ε per
pixel; ``stats["multiview"]["dense"]`` reports its coverage per view, the ε
distribution and every pixel dropped or pair skipped, with the reason.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.ingest.loader import open_view_log
from scan2cage.ingest.records import RayBundle
from scan2cage.multiview.dense import DenseDepth, DenseOptions, dense_depth
from scan2cage.multiview.rays import ray_bundles
from scan2cage.multiview.selection import ViewSelection, select_views
from scan2cage.multiview.sfm import SfmOptions, SparseModel, reconstruct
from scan2cage.multiview.uncertainty import PointBounds, PointErrorModel, bound_points
from scan2cage.multiview.visibility import seen_through
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.bounds import Bounds, validate_roi
from scan2cage.perception.volume import VolumeCarver
from scan2cage.tolerances import ROUNDING_SLACK

__all__ = ["MultiviewOptions", "MultiviewRays", "carve", "multiview_bounds", "multiview_rays"]


@dataclass(frozen=True)
class MultiviewOptions:
    """Every setting of the multi-view path, each reported in ``stats["multiview"]``."""

    selection: ViewSelection = field(default_factory=ViewSelection)
    sfm: SfmOptions = field(default_factory=SfmOptions)
    errors: PointErrorModel = field(default_factory=PointErrorModel)
    see_through_fraction: float = 0.25  # contour filter (module visibility)
    max_carving_noise_m: float | None = None  # None: 2 · min_thickness
    carving_noise_quantile: float = 0.8  # and drop points with ε above this quantile of ε
    max_grid_side: int = 1024  # longest side of the rays' virtual pinhole grid (module rays)
    #: dense per-view depth (module dense), carved beside the sparse points (on by default:
    #: sparse points alone leave C⁻ empty and most of the region unknown); None: sparse only.
    #: Its soundness rests on ``DenseOptions.disparity_error_px`` (reported with the
    #: assumptions), checked against the truth on synthetic scenes
    #: (tests/test_multiview_dense*.py).
    dense: DenseOptions | None = field(default_factory=DenseOptions)
    topics: tuple[str, ...] | None = None
    max_tf_gap_ns: int | None = None  # None: derived from the log's TF rate (ingest.sync)

    def __post_init__(self) -> None:
        if not 0 < self.see_through_fraction <= 1:
            raise InvalidInput(f"see_through_fraction must be in (0, 1], got "
                               f"{self.see_through_fraction}")
        if not 0 < self.carving_noise_quantile <= 1:
            raise InvalidInput(f"carving_noise_quantile must be in (0, 1], got "
                               f"{self.carving_noise_quantile}")
        if self.max_carving_noise_m is not None and not self.max_carving_noise_m > 0:
            raise InvalidInput(f"max_carving_noise_m must be > 0, got {self.max_carving_noise_m}")


@dataclass(frozen=True)
class MultiviewRays:
    """A colour log turned into what the carver needs, and how it got there.

    ``points`` holds every reconstructed point's ε (inf: not used) and the
    reasons points were left out; ``bundles`` the rays of the used ones;
    ``carving`` the assumptions the carving rests on; ``roi`` the region.
    """

    model: SparseModel
    points: PointBounds
    bundles: list[RayBundle]
    carving: SensorAssumptions
    declared: SensorAssumptions
    roi: tuple[float, ...]
    selection: dict[str, Any]
    ingest: dict[str, Any]
    options: MultiviewOptions
    timings_s: dict[str, float]
    dense: DenseDepth | None = None


def multiview_rays(log_path: str | os.PathLike[str], *, fixed_frame: str | None = None,
                   roi: Sequence[float] | None = None,
                   assumptions: SensorAssumptions | None = None,
                   options: MultiviewOptions | None = None) -> MultiviewRays:
    """Read, select, reconstruct and bound the points of a colour-image log (no carving yet).

    Raises :class:`InvalidInput` for too few usable views, views that do not
    overlap, a missing ROI, or when no point survives the error model.
    """
    a = assumptions or SensorAssumptions()
    opts = options or MultiviewOptions()
    t0 = time.perf_counter()
    with open_view_log(log_path, fixed_frame, opts.topics,
                       max_tf_gap_ns=opts.max_tf_gap_ns) as src:
        views, selection = select_views(src.views(), opts.selection)
        ingest = src.report.to_dict()
        scene_roi = src.report.scene.roi if src.report.scene else None
    box = roi if roi is not None else scene_roi
    if box is None:
        raise InvalidInput(f"{log_path}: no region of interest: give one (roi) or record it in "
                           "the log's scan2cage.scene metadata")
    box = validate_roi(box, 3)
    if len(views) < 2:
        raise InvalidInput(f"{log_path}: {len(views)} usable view(s) after selection "
                           f"({selection['frames_seen']} read, "
                           f"{ingest['messages_skipped_total']} skipped: "
                           f"{ingest['messages_skipped']}); multi-view bounds need at least 2")
    t_read = time.perf_counter() - t0
    model = reconstruct(views, opts.sfm)
    t1 = time.perf_counter()
    points, carving, bundles = _bounded_points(model, opts, a)
    timings = {"read_and_select": t_read, **model.report["timings_s"],
               "point_errors": time.perf_counter() - t1}
    dense = None
    if opts.dense is not None:
        t2 = time.perf_counter()
        dense = dense_depth(model, box, opts.dense, carving.pose_error_translation,
                            a.pose_error_rotation + model.extra_pose_error_rad,
                            _noise_cap(opts, a), opts.see_through_fraction,
                            reach_m=_carver_reach(a))
        timings["dense_depth"] = time.perf_counter() - t2
        if dense.bundles:
            least = _floor_noise(dense.eps, a)
            carving = dataclasses.replace(carving, range_noise=min(carving.range_noise, least)
                                          if bundles else least)
    if not bundles and not (dense and dense.bundles):
        dense_note = (f"; no dense depth either ({dense.report['pixels_kept']} pixels kept, "
                      f"dropped: {dense.report['pixels_dropped']}, skipped: "
                      f"{dense.report['skipped']})" if dense else "")
        raise InvalidInput(f"{log_path}: none of the {len(model.points)} reconstructed points "
                           f"is usable under the error model (rejected: {points.rejected})"
                           + dense_note)
    return MultiviewRays(model, points, bundles, carving, a, box, selection, ingest, opts,
                         timings, dense)


def carve(rays: MultiviewRays, *, z_cut: float | None = None) -> Bounds:
    """P⁻ and P⁺ from the rays, by the range-data carver, with the reconstruction report and
    the observed surface (``Bounds.surface``: every return a point element, the triangles of
    neighbouring dense pixels) for the finger-radius C-space."""
    t0 = time.perf_counter()
    carver = VolumeCarver(rays.roi, rays.carving, z_cut=z_cut, surface_reach=0.0)
    for bundle in rays.bundles:
        carver.add(bundle)
    # a dense pixel lies on its grid pixel's ray: no lateral (snapping) error, only the poses'
    dense_pose = (rays.carving.pose_error_translation,
                  rays.declared.pose_error_rotation + rays.model.extra_pose_error_rad)
    for bundle in rays.dense.bundles if rays.dense else []:
        carver.add(bundle, pose_error=dense_pose)
    bounds = carver.bounds()
    timings = {**rays.timings_s, "carving": time.perf_counter() - t0}
    timings["total"] = sum(timings.values())
    stats = {**bounds.stats, "ingest": rays.ingest, "fixed_frame": rays.ingest["fixed_frame"],
             "multiview": _report(rays), "timings_s": {**bounds.stats["timings_s"], **timings}}
    return dataclasses.replace(bounds, stats=stats)


def multiview_bounds(log_path: str | os.PathLike[str], *, fixed_frame: str | None = None,
                     roi: Sequence[float] | None = None,
                     assumptions: SensorAssumptions | None = None,
                     options: MultiviewOptions | None = None,
                     z_cut: float | None = None) -> Bounds:
    """P⁻ and P⁺ inside ``roi`` (default: the log's scene metadata) from a colour-image log:
    :func:`multiview_rays` then :func:`carve`. ``stats["multiview"]`` is the report."""
    return carve(multiview_rays(log_path, fixed_frame=fixed_frame, roi=roi,
                                assumptions=assumptions, options=options), z_cut=z_cut)


def _bounded_points(model: SparseModel, opts: MultiviewOptions, a: SensorAssumptions
                    ) -> tuple[PointBounds, SensorAssumptions, list[RayBundle]]:
    """The points kept for carving, the carver's assumptions and the rays."""
    e_t = a.pose_error_translation + model.extra_pose_error_m
    e_r = a.pose_error_rotation + model.extra_pose_error_rad
    owner = model.track_point
    points = bound_points(model, opts.errors, e_t, e_r)
    points = points.drop(points.eps > _noise_cap(opts, a), owner, "ε above max_carving_noise_m")
    if points.usable.any():
        quantile = np.quantile(points.eps[points.usable], opts.carving_noise_quantile)
        points = points.drop(points.eps > quantile, owner, "ε above carving_noise_quantile")
    contour = seen_through(ray_bundles(model, points, opts.max_grid_side)[0], points.points,
                           points.eps, opts.see_through_fraction)
    points = points.drop(contour, owner, "seen through by another camera")
    bundles, lateral = ray_bundles(model, points, opts.max_grid_side)
    kept = points.eps[points.usable]
    carving = dataclasses.replace(  # every ray carries its own ε; this is the least of them
        a, range_noise=_floor_noise(kept, a),
        pose_error_translation=e_t, pose_error_rotation=e_r + lateral)
    return points, carving, bundles


def _floor_noise(eps: np.ndarray, a: SensorAssumptions) -> float:
    """The carver's declared ε: the least ray's ε, kept below t/2 (the assumptions' check).
    Every ray carries its own ε ≥ this floor, so any smaller floor is as sound."""
    if not len(eps):
        return 0.0
    return min(float(eps.min()), 0.5 * a.min_thickness * (1 - ROUNDING_SLACK))


def _carver_reach(a: SensorAssumptions) -> float:
    """How far beyond the ROI a ray may still carve: the carver's padding (ρ rounded up to
    voxels, + 2 voxels; + 1 for the grid's rounding) plus ρ."""
    v = a.voxel_size
    return (math.ceil(a.min_feature_radius / v) + 3) * v + a.min_feature_radius


def _noise_cap(opts: MultiviewOptions, a: SensorAssumptions) -> float:
    """The largest ε a carved ray may have: the option, default 2·t. Above t/2 a ray carves
    but certifies nothing, so the cap only drops rays that carve little."""
    return (opts.max_carving_noise_m if opts.max_carving_noise_m is not None
            else 2 * a.min_thickness)


def _report(rays: MultiviewRays) -> dict[str, Any]:
    model, points, opts = rays.model, rays.points, rays.options
    kept = points.eps[points.usable]
    quantiles = ({f"p{q}": float(np.percentile(kept, q)) for q in (10, 50, 90)}
                 | {"max": float(kept.max())}) if len(kept) else {}
    return {
        "selection": rays.selection,
        "reconstruction": {k: v for k, v in model.report.items() if k != "timings_s"},
        "error_model": opts.errors.to_dict(),
        "filters": {"see_through_fraction": opts.see_through_fraction,
                    "max_carving_noise_m": opts.max_carving_noise_m,
                    "carving_noise_quantile": opts.carving_noise_quantile,
                    "max_grid_side": opts.max_grid_side},
        "declared_pose_error": {"translation_m": rays.declared.pose_error_translation,
                                "rotation_rad": rays.declared.pose_error_rotation},
        "carving_assumptions": rays.carving.to_dict(),
        "points_reconstructed": len(model.points), "points_used": len(kept),
        "points_rejected": points.rejected, "point_error_m": quantiles,
        "rays": int(sum(np.isfinite(b.ranges).sum() for b in rays.bundles)),
        "cameras_with_rays": len(rays.bundles),
        "keypoint_bound_px_max": float(np.max(opts.errors.pixel_bounds(
            model.track_scale[points.used]), initial=0.0)),
        "dense": rays.dense.report if rays.dense else None,
        "note": ("each ray is carved with its own point's ε (point_error_m); "
                 "carving_assumptions.range_noise is the smallest of them"),
    }
