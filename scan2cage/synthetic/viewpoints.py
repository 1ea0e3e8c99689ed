"""Sensor poses for synthetic scans: look-at frames on rings or random shells, bounded pose noise.

Poses are 4×4 homogeneous matrices mapping sensor coordinates to world
coordinates, in the ROS body convention (x forward, y left, z up). Cameras
add ``OPTICAL_FROM_BODY`` (z forward, x right, y down; REP 103).

Example:
    >>> pose = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    >>> pose[:3, 0].round(6).tolist()  # x axis points at the target
    [-1.0, 0.0, 0.0]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from scan2cage.errors import InvalidInput

__all__ = [
    "OPTICAL_FROM_BODY",
    "PoseNoise",
    "look_at",
    "perturb_pose",
    "pose_to_translation_quaternion",
    "random_poses",
    "ring_poses",
]

# columns: the optical x, y, z axes in body coordinates
OPTICAL_FROM_BODY = np.array([[0.0, 0.0, 1.0, 0.0],
                              [-1.0, 0.0, 0.0, 0.0],
                              [0.0, -1.0, 0.0, 0.0],
                              [0.0, 0.0, 0.0, 1.0]])


def look_at(eye: Sequence[float], target: Sequence[float],
            up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Body pose at ``eye`` with x towards ``target`` and z as close to ``up`` as possible.

    >>> look_at([0, 0, 1], [0, 0, 0])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    scan2cage.errors.InvalidInput: look_at: viewing direction ... is parallel to up ...
    """
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    forward = target - eye
    if np.linalg.norm(forward) == 0:
        raise InvalidInput(f"look_at: eye {eye} equals target")
    forward /= np.linalg.norm(forward)
    left = np.cross(up, forward)
    if np.linalg.norm(left) < 1e-9:
        raise InvalidInput(f"look_at: viewing direction {forward.tolist()} is parallel to up "
                           f"{up.tolist()}; give another up vector")
    left /= np.linalg.norm(left)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = forward, left, np.cross(forward, left), eye
    return pose


def _shell_pose(center: np.ndarray, radius: float, azimuth: float, elevation: float,
                target: np.ndarray) -> np.ndarray:
    offset = radius * np.array([math.cos(azimuth) * math.cos(elevation),
                                math.sin(azimuth) * math.cos(elevation), math.sin(elevation)])
    return look_at(center + offset, target)


def ring_poses(center: Sequence[float], radius: float, count: int, elevation_deg: float = 0.0,
               start_deg: float = 0.0) -> list[np.ndarray]:
    """``count`` poses evenly spaced in azimuth on a ring around ``center``, looking at it.

    ``elevation_deg`` = 0 keeps every sensor level with the centre (planar scans).

    >>> [p[:2, 3].round(3).tolist() for p in ring_poses([0, 0, 0.2], 0.5, 2)]
    [[0.5, 0.0], [-0.5, 0.0]]
    """
    if count < 1 or radius <= 0:
        raise InvalidInput(f"ring_poses: need count ≥ 1 and radius > 0, got {count}, {radius}")
    c = np.asarray(center, dtype=float)
    elevation = math.radians(elevation_deg)
    return [_shell_pose(c, radius, math.radians(start_deg) + 2 * math.pi * k / count, elevation, c)
            for k in range(count)]


def random_poses(center: Sequence[float], count: int, rng: np.random.Generator,
                 radius: tuple[float, float] = (0.4, 0.8),
                 elevation_deg: tuple[float, float] = (0.0, 0.0),
                 aim_jitter_m: float = 0.0) -> list[np.ndarray]:
    """``count`` poses at uniform random azimuth, radius and elevation, looking near ``center``.

    The aim point is ``center`` plus a uniform offset within ``aim_jitter_m``
    (horizontal only when the elevation range is (0, 0), i.e. planar).

    >>> poses = random_poses([0, 0, 0], 3, np.random.default_rng(1), radius=(0.5, 0.5))
    >>> [round(float(np.linalg.norm(p[:3, 3])), 3) for p in poses]
    [0.5, 0.5, 0.5]
    """
    if count < 1 or not 0 < radius[0] <= radius[1]:
        raise InvalidInput(f"random_poses: need count ≥ 1 and 0 < r_min ≤ r_max, got {count}, "
                           f"{radius}")
    c = np.asarray(center, dtype=float)
    planar = elevation_deg[0] == elevation_deg[1] == 0
    poses = []
    for _ in range(count):
        azimuth = rng.uniform(0.0, 2 * math.pi)
        r = rng.uniform(*radius)
        elevation = math.radians(rng.uniform(*elevation_deg))
        jitter = rng.uniform(-1.0, 1.0, 3) * aim_jitter_m
        if planar:
            jitter[2] = 0.0
        poses.append(_shell_pose(c, r, azimuth, elevation, c + jitter))
    return poses


@dataclass(frozen=True)
class PoseNoise:
    """Bounds on the error of a logged sensor pose: |Δt| ≤ translation_m, angle(ΔR) ≤ rotation_rad.

    ``planar`` keeps the error in the xy plane (translation) and about z (rotation).
    """

    translation_m: float = 0.0
    rotation_rad: float = 0.0
    planar: bool = False

    def __post_init__(self) -> None:
        if self.translation_m < 0 or self.rotation_rad < 0 or self.rotation_rad > math.pi:
            raise InvalidInput(f"pose noise bounds must be ≥ 0 (rotation ≤ π), got "
                               f"{self.translation_m} m, {self.rotation_rad} rad")


def perturb_pose(pose: np.ndarray, noise: PoseNoise, rng: np.random.Generator) -> np.ndarray:
    """``pose @ ΔT`` with ΔT a random rigid motion within the bounds of ``noise``.

    The translation is uniform in the ball (disc when planar), the rotation
    about a uniform random axis (z when planar) by a uniform angle.

    >>> noisy = perturb_pose(np.eye(4), PoseNoise(0.01, 0.02), np.random.default_rng(0))
    >>> bool(np.linalg.norm(noisy[:3, 3]) <= 0.01)
    True
    """
    direction = rng.normal(size=3)
    if noise.planar:
        direction[2] = 0.0
    direction /= max(np.linalg.norm(direction), 1e-300)
    dim = 2 if noise.planar else 3
    offset = direction * noise.translation_m * rng.uniform() ** (1.0 / dim)
    axis = np.array([0.0, 0.0, 1.0]) if noise.planar else rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(-noise.rotation_rad, noise.rotation_rad)
    delta = np.eye(4)
    delta[:3, :3] = Rotation.from_rotvec(axis * angle).as_matrix()
    delta[:3, 3] = offset
    return pose @ delta


def pose_to_translation_quaternion(pose: np.ndarray) -> tuple[list[float], list[float]]:
    """Translation (x, y, z) and unit quaternion (x, y, z, w) of a 4×4 pose.

    >>> pose_to_translation_quaternion(np.eye(4))
    ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    """
    quat = Rotation.from_matrix(pose[:3, :3]).as_quat()
    return [float(v) for v in pose[:3, 3]], [float(v) for v in quat]
