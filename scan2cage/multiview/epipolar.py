"""How well the logged poses explain the image matches: epipolar errors in pixels.

For a match (x₁ in view 1, x₂ in view 2) the rays d₁, d₂ through the
keypoints (world frame, from each view's camera model and TF pose) and the
baseline b = c₂ − c₁ must be coplanar if the poses are right. The error is
the angle of each ray from the epipolar plane spanned by b and the other
ray, times the focal length in pixels, averaged over the two views. It is
the criterion for "the TF poses are too noisy to triangulate with":
the median over all verified matches (see :mod:`~scan2cage.multiview.sfm`).

Example:
    >>> from scan2cage.ingest.camera import CameraModel
    >>> from scan2cage.ingest.colourimage import CameraView
    >>> cam = CameraModel(100, 100, np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]]))
    >>> a = CameraView(0, "a", "c", np.zeros((100, 100, 3), np.uint8), cam, np.eye(4))
    >>> pose = np.eye(4); pose[0, 3] = 0.1
    >>> b = CameraView(0, "b", "c", a.image, cam, pose)
    >>> # a point at (0, 0, 1): pixel (50, 50) in a, (40, 50) in b; then 1 px off the epipolar line
    >>> pair_epipolar_errors(a, b, np.array([[50.0, 50], [50, 50]]),
    ...                      np.array([[40.0, 50], [40, 51]])).round(2).tolist()
    [0.0, 1.0]
"""

from __future__ import annotations

import numpy as np

from scan2cage.ingest.colourimage import CameraView

__all__ = ["pair_epipolar_errors"]


def _world_rays(view: CameraView, pixels: np.ndarray) -> np.ndarray:
    return view.camera.rays(pixels) @ view.pose[:3, :3].T


def pair_epipolar_errors(view1: CameraView, view2: CameraView, pixels1: np.ndarray,
                         pixels2: np.ndarray) -> np.ndarray:
    """(k,) epipolar errors (pixels) of matched keypoints under the views' poses; NaN if the
    baseline is zero (pure rotation: nothing to check) or a ray is undefined."""
    baseline = view2.pose[:3, 3] - view1.pose[:3, 3]
    if np.linalg.norm(baseline) == 0:
        return np.full(len(pixels1), np.nan)
    d1, d2 = _world_rays(view1, pixels1), _world_rays(view2, pixels2)
    errors = []
    for ray, other, view in ((d2, d1, view2), (d1, d2, view1)):
        normal = np.cross(baseline, other)
        norm = np.linalg.norm(normal, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            sine = np.abs(np.einsum("ij,ij->i", normal, ray)) / norm
        focal = 0.5 * (view.camera.k[0, 0] + view.camera.k[1, 1])
        errors.append(np.arcsin(np.clip(sine, 0.0, 1.0)) * focal)
    return 0.5 * (errors[0] + errors[1])
