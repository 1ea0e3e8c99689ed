"""Objects on a support plane, for 3D logs that record no region of interest.

The returns of every frame, in the fixed frame (z up), are searched for the
largest plane (Open3D's RANSAC ``segment_plane``); it must be within
``max_tilt_deg`` of horizontal, and it becomes the height cut (the table top
plus its inlier distance: the table enters as the height cut's split of the
scene, see :mod:`~scan2cage.perception.volume`). The returns above it are
clustered (Open3D's DBSCAN): **objects are assumed apart by more than
``cluster_gap``** — two objects closer than that are one object, a stated
assumption printed with the others. Each cluster of at least ``min_points``
returns is an object whose region of interest is its box grown by ``margin``
on every side and reaching down below the cut. Nothing here is a soundness
claim: the bounds inside each ROI are computed as for a hand-made ROI.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from scan2cage.errors import InvalidInput

__all__ = ["SceneObjectOptions", "SceneObjects", "find_objects"]


@dataclass(frozen=True)
class SceneObjectOptions:
    """How the support plane and the objects on it are found (metres, degrees)."""

    plane_distance: float = 0.01  # RANSAC inlier distance; also the cut above the plane
    cluster_gap: float = 0.02  # objects are apart by more than this (DBSCAN radius)
    min_points: int = 50  # fewer returns than this are no object
    margin: float = 0.03  # the ROI around each object's returns
    max_tilt_deg: float = 10.0  # the plane must be this close to horizontal
    seed: int = 0  # RANSAC's random draws


@dataclass(frozen=True)
class SceneObjects:
    """The support plane (z = ``plane_z`` at the returns) and the objects above it, largest
    first, each as (ROI, number of returns)."""

    plane_z: float
    tilt_deg: float
    plane_inliers: int
    objects: list[tuple[tuple[float, ...], int]]
    options: SceneObjectOptions
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def z_cut(self) -> float:
        """The height cut: the plane plus its inlier distance, so the table's returns fall
        below it."""
        return self.plane_z + self.options.plane_distance

    def to_dict(self) -> dict[str, Any]:
        return {"plane_z_m": self.plane_z, "tilt_deg": self.tilt_deg,
                "plane_inliers": self.plane_inliers, "z_cut_m": self.z_cut,
                "objects": [{"roi": list(roi), "returns": n} for roi, n in self.objects],
                "assumption": f"objects stand on the largest plane and are apart by more "
                              f"than {self.options.cluster_gap:g} m",
                "options": asdict(self.options)}


def find_objects(points: np.ndarray, options: SceneObjectOptions | None = None,
                 where: str = "the returns") -> SceneObjects:
    """The support plane and the objects on it among ``points`` ((n, 3), fixed frame, z up).

    Raises InvalidInput (naming ``where``) when there is no plane, when it is tilted, or
    when nothing stands on it.
    """
    import open3d as o3d

    o = options or SceneObjectOptions()
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < max(3, o.min_points):
        raise InvalidInput(f"{where}: {len(pts)} returns: too few to find a support plane")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.utility.random.seed(o.seed)
    plane, inliers = cloud.segment_plane(o.plane_distance, 3, 1000)
    normal = np.asarray(plane[:3], dtype=float)
    normal /= np.linalg.norm(normal)
    tilt = math.degrees(math.acos(min(1.0, abs(normal[2]))))
    if tilt > o.max_tilt_deg:
        raise InvalidInput(f"{where}: the largest plane is tilted {tilt:.1f}° from horizontal "
                           f"(more than {o.max_tilt_deg:g}°): no support plane to put objects "
                           f"on; give --roi, or a fixed frame whose z is up (--fixed-frame)")
    plane_z = float(np.median(pts[inliers, 2]))
    above = pts[pts[:, 2] > plane_z + 2 * o.plane_distance]
    objects: list[tuple[tuple[float, ...], int]] = []
    if len(above):
        labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above))
                            .cluster_dbscan(o.cluster_gap, o.min_points))
        for k in range(labels.max(initial=-1) + 1):
            member = above[labels == k]
            if len(member) < o.min_points:
                continue
            lo, hi = member.min(axis=0) - o.margin, member.max(axis=0) + o.margin
            lo[2] = plane_z - o.margin
            objects.append(((*lo.tolist(), *hi.tolist()), len(member)))
    objects.sort(key=lambda item: -item[1])
    if not objects:
        raise InvalidInput(f"{where}: nothing stands on the support plane at z = {plane_z:.3f} "
                           f"m (no cluster of {o.min_points} returns more than "
                           f"{2 * o.plane_distance:g} m above it); give --roi")
    return SceneObjects(plane_z, tilt, len(inliers), objects, o)
