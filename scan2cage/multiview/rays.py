"""Triangulated points → one RayBundle per camera, so carving and P⁻ run as for range data.

Each camera's observations become returns on an image-organised grid of
rays: the pixel centres of a *virtual pinhole camera* with the view's focal
lengths and principal point (no distortion), scaled down so that its longer
side has at most ``max_side`` pixels. A keypoint's ray (through the real,
possibly distorted camera model) goes to the nearest virtual pixel; the
return there has range (X̂ − c)·d along that pixel's ray d and range noise ε
(|X̂ − S| bounds the along-ray error too); all other pixels are "no return".
The grid is what lets the carver's direction maps use pixel-sized cells.

The lateral error — the surface point S is up to k·σ·θ·d off the keypoint
ray, and the keypoint ray is up to the snapping angle off d — acts like a
rotation of that ray about the camera: :func:`ray_bundles` returns the
largest such angle, which the carving adds to the rotation error it assumes.
Two keypoints in one virtual pixel keep the nearer point (the shorter free
segment). ``triangles`` are the Delaunay triangles of the keypoints in the
image (neighbouring rays).

Example:
    >>> from scan2cage.ingest.camera import CameraModel
    >>> from scan2cage.ingest.colourimage import CameraView
    >>> from scan2cage.multiview.sfm import SparseModel
    >>> from scan2cage.multiview.uncertainty import PointBounds
    >>> cam = CameraModel(100, 100, np.array([[100.0, 0, 49.5], [0, 100, 49.5], [0, 0, 1]]))
    >>> view = CameraView(5, "/cam#0", "c", np.zeros((100, 100, 3), np.uint8), cam, np.eye(4))
    >>> pixels = np.array([[49.6, 49.4], [60, 50], [50, 60], [60, 60]])
    >>> points = np.c_[(pixels - 49.5) / 100, np.ones(4)] * 2.0  # at depth 2 m
    >>> model = SparseModel((view,), np.eye(4)[None], points, np.arange(5), np.zeros(4, int),
    ...                     pixels, np.full(4, 2.0), "known_poses")
    >>> bounds = PointBounds(points, np.full(4, 0.01), np.ones(4, bool), np.zeros(4), {})
    >>> (bundle,), lateral = ray_bundles(model, bounds)
    >>> bundle.image_shape, int(np.isfinite(bundle.ranges).sum()), len(bundle.triangles)
    ((100, 100), 4, 2)
    >>> bool(lateral < 0.5 * np.sqrt(2) / 100)  # snapping: at most half a pixel diagonal
    True
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import Delaunay, QhullError

from scan2cage.ingest.camera import CameraModel
from scan2cage.ingest.records import RayBundle
from scan2cage.multiview.sfm import SparseModel
from scan2cage.multiview.uncertainty import PointBounds

__all__ = ["ray_bundles", "virtual_pinhole"]


def virtual_pinhole(camera: CameraModel, max_side: int) -> CameraModel:
    """The undistorted pinhole camera with ``camera``'s intrinsics, scaled to ≤ ``max_side`` px.

    >>> cam = CameraModel(1920, 1080, np.array([[1000.0, 0, 959.5], [0, 1000, 539.5], [0, 0, 1]]))
    >>> v = virtual_pinhole(cam, 960)
    >>> v.width, v.height, float(v.k[0, 0]), float(v.k[0, 2])
    (960, 540, 500.0, 479.5)
    """
    s = min(1.0, max_side / max(camera.width, camera.height))
    k = camera.k.copy()
    k[0, 0], k[1, 1], k[0, 1] = s * k[0, 0], s * k[1, 1], s * k[0, 1]
    k[0, 2] = s * (k[0, 2] + 0.5) - 0.5  # pixel centres sit at integers before and after
    k[1, 2] = s * (k[1, 2] + 0.5) - 0.5
    return CameraModel(math.ceil(camera.width * s), math.ceil(camera.height * s), k, "none", ())


def ray_bundles(model: SparseModel, bounds: PointBounds, max_side: int = 1024
                ) -> tuple[list[RayBundle], float]:
    """One image-organised RayBundle per view with used observations, and the largest lateral
    error angle (radians) of any return: k·σ·θ plus the snapping angle."""
    owner = model.track_point
    usable = bounds.used & np.isfinite(bounds.eps[owner])
    bundles, lateral = [], 0.0
    for v in np.unique(model.track_view[usable]):
        obs = np.flatnonzero(usable & (model.track_view == v))
        view, pose = model.views[v], model.poses[v]
        grid = virtual_pinhole(view.camera, max_side)
        rays = view.camera.rays(model.track_pixel[obs])  # optical frame
        k = grid.k
        with np.errstate(divide="ignore", invalid="ignore"):
            x = k[0, 0] * rays[:, 0] / rays[:, 2] + k[0, 1] * rays[:, 1] / rays[:, 2] + k[0, 2]
            y = k[1, 1] * rays[:, 1] / rays[:, 2] + k[1, 2]
        col, row = np.round(x), np.round(y)
        inside = ((rays[:, 2] > 0) & (col >= 0) & (col < grid.width) & (row >= 0)
                  & (row < grid.height))
        obs, rays = obs[inside], rays[inside]
        pixel = (row[inside] * grid.width + col[inside]).astype(np.int64)
        pixel_rays = grid.pixel_rays().reshape(-1, 3)
        origin = pose[:3, 3].copy()
        directions = np.einsum("ij,kj->ik", pixel_rays, pose[:3, :3])  # no BLAS threads
        along = np.einsum("ij,ij->i", bounds.points[owner[obs]] - origin, directions[pixel])
        nearest = np.lexsort((along, pixel))  # per pixel, the nearest point first
        first = np.ones(len(nearest), dtype=bool)
        first[1:] = pixel[nearest][1:] != pixel[nearest][:-1]
        keep = nearest[first & (along[nearest] > 0)]
        if len(keep) == 0:
            continue
        snap = np.arccos(np.clip(np.einsum("ij,ij->i", rays[keep], pixel_rays[pixel[keep]]),
                                 -1.0, 1.0))
        lateral = max(lateral, float(np.max(bounds.angle[obs[keep]] + snap)))
        ranges = np.full(len(directions), np.nan)
        noise = np.full(len(directions), np.nan)
        ranges[pixel[keep]] = along[keep]
        noise[pixel[keep]] = bounds.eps[owner[obs[keep]]]
        cols, rows = pixel[keep] % grid.width, pixel[keep] // grid.width
        bundles.append(RayBundle(
            stamp_ns=view.stamp_ns, source=view.source, origin=origin, directions=directions,
            ranges=ranges, triangles=pixel[keep][_image_triangles(np.c_[cols, rows])],
            max_range=float(np.max(along[keep] + noise[pixel[keep]])),
            image_shape=(grid.height, grid.width), range_noise=noise))
    return bundles, lateral


def _image_triangles(pixels: np.ndarray) -> np.ndarray:
    """(t, 3) Delaunay triangles of points in the image; none if they are degenerate."""
    if len(pixels) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    try:
        return Delaunay(pixels).simplices.astype(np.int64)
    except QhullError:  # all keypoints on one line
        return np.zeros((0, 3), dtype=np.int64)
