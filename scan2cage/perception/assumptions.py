"""The named sensor and shape assumptions every bound rests on, validated once and reported.

The bounds are sound exactly when these hold (see ``docs`` of :mod:`planar` and
:mod:`volume` for how each one is used):

* every range is within ``range_noise`` (ε) of the true distance to the first
  surface along the ray — or within the ray's own bound ε_i when its record
  carries one (``range_noise`` of a RayBundle / PlanarScan, e.g. a multi-view
  point's): each ray then uses max(ε, ε_i) (:func:`ray_noise`);
* the object is a union of closed discs / balls of radius ``min_feature_radius``
  (ρ): convex parts curve with radius ≥ ρ, nothing is thinner than 2ρ (concave
  corners are allowed, sharp convex corners are not);
* every surface point lies on a disc / ball of diameter ``min_thickness`` (t)
  inside the object (walls at least t thick, convex radius ≥ t/2);
* the logged sensor pose is within ``pose_error_translation`` metres and
  ``pose_error_rotation`` radians of the true one;
* (``surface_continuity``, used only for the barriers that fingers with a
  radius cannot cross, :mod:`~scan2cage.perception.surface`) between two
  neighbouring returns of one scan closer than ``neighbour_gap`` the true
  surface is one connected arc (3D: patch) within the sagitta of radius ρ
  of their chord (triangle).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from scan2cage.errors import InvalidInput

__all__ = ["MEANINGS", "NUMERIC_MARGIN", "SensorAssumptions", "ray_noise"]

#: What each assumption states, in one line (the reports print it beside the value).
MEANINGS: dict[str, str] = {
    "range_noise": "every range error is at most ε (m)",
    "min_thickness": "the object is a union of balls of diameter t: walls ≥ t thick and convex "
                     "corners rounded with radius ≥ t/2 (m)",
    "min_feature_radius": "convex parts curve with radius ≥ ρ; no sharp convex corner (m)",
    "neighbour_gap": "neighbouring returns farther apart than this are not one surface (m)",
    "pose_error_translation": "the logged sensor position is within this of the true one (m)",
    "pose_error_rotation": "the logged sensor orientation is within this of the true one (rad)",
    "no_return_is_free": "a ray without a return within range (+inf, REP 117/118) proves "
                         "its whole range free; invalid (NaN) readings never carve",
    "surface_continuity": "neighbouring returns closer than the neighbour gap lie on one "
                          "connected surface within the sagitta of radius ρ of their chord "
                          "(finger barriers)",
    "voxel_size": "grid cell of the carving; P⁻ rounded inwards, P⁺ outwards (m)",
}

#: Extra safety distance (metres) every construction gives away so that float
#: rounding in geometry kernels can only err on the safe side.
NUMERIC_MARGIN = 1e-9


@dataclass(frozen=True)
class SensorAssumptions:
    """The assumptions of the bounds, in metres and radians.

    >>> a = SensorAssumptions(range_noise=0.002, min_thickness=0.01)
    >>> a.to_dict()["range_noise"]
    0.002
    >>> SensorAssumptions(range_noise=0.01, min_thickness=0.015)
    Traceback (most recent call last):
    ...
    scan2cage.errors.InvalidInput: min_thickness t = 0.015 m must exceed 2·range_noise = 0.02 m ...
    """

    range_noise: float = 0.005
    min_thickness: float = 0.02
    min_feature_radius: float = 0.01
    neighbour_gap: float = 0.05
    pose_error_translation: float = 0.0
    pose_error_rotation: float = 0.0
    no_return_is_free: bool = False
    surface_continuity: bool = True
    voxel_size: float = 0.004

    def __post_init__(self) -> None:
        for name in ("range_noise", "min_thickness", "min_feature_radius", "neighbour_gap",
                     "pose_error_translation", "pose_error_rotation", "voxel_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InvalidInput(f"{name} must be a number, found {value!r}")
            if not math.isfinite(value) or value < 0:
                raise InvalidInput(f"{name} must be finite and >= 0, found {value!r}")
        for name in ("min_thickness", "min_feature_radius", "neighbour_gap", "voxel_size"):
            if getattr(self, name) <= 0:
                raise InvalidInput(f"{name} must be > 0, found {getattr(self, name)!r}")
        if self.min_thickness <= 2 * self.range_noise:
            raise InvalidInput(
                f"min_thickness t = {self.min_thickness} m must exceed 2·range_noise = "
                f"{2 * self.range_noise} m (otherwise no point is certainly inside a wall)")
        if self.pose_error_rotation >= math.pi / 4:
            raise InvalidInput(f"pose_error_rotation must be < π/4 rad, found "
                               f"{self.pose_error_rotation}")
        for name in ("no_return_is_free", "surface_continuity"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidInput(f"{name} must be a bool, found {getattr(self, name)!r}")

    def pose_margin(self, max_distance: float) -> float:
        """Largest move δ of a point within ``max_distance`` of the sensor under the pose error.

        A rigid error of rotation e_r about the sensor and translation e_t moves
        such a point, and its preimage, by at most e_t + e_r·(max_distance + e_t).

        >>> SensorAssumptions(pose_error_translation=0.01, pose_error_rotation=0.001).pose_margin(2)
        0.01201
        """
        e_t, e_r = self.pose_error_translation, self.pose_error_rotation
        return e_t + e_r * (max_distance + e_t)

    def to_dict(self) -> dict[str, Any]:
        """The assumptions as a JSON-ready dict, with units in the key docs of ``bounds.json``."""
        out = asdict(self)
        out["numeric_margin"] = NUMERIC_MARGIN
        return out


def ray_noise(a: SensorAssumptions, per_ray: np.ndarray | None, count: int,
              source: str = "frame") -> np.ndarray:
    """The range-noise bound of each of ``count`` rays: max(declared ε, the ray's own ε_i).

    ``per_ray`` is a record's optional ``range_noise`` (NaN: no bound of its
    own, the declared ε applies; inf: no bound at all, the ray carves and
    certifies nothing). Taking the larger keeps both statements true, so a
    ray with a large ε_i carves less and certifies less than the others.

    >>> a = SensorAssumptions(range_noise=0.002)
    >>> ray_noise(a, np.array([0.001, 0.004, np.nan]), 3).tolist()
    [0.002, 0.004, 0.002]
    >>> ray_noise(a, None, 2).tolist()
    [0.002, 0.002]
    """
    if per_ray is None:
        return np.full(count, float(a.range_noise))
    own = np.asarray(per_ray, dtype=float)
    if own.shape != (count,):
        raise InvalidInput(f"{source}: {count} rays need ({count},) range_noise values, "
                           f"found shape {own.shape}")
    if np.any(own < 0):
        raise InvalidInput(f"{source}: range_noise values must be >= 0 (NaN: none), found "
                           f"{float(np.nanmin(own))}")
    return np.where(np.isnan(own), a.range_noise, np.maximum(own, a.range_noise))
