"""A transform buffer from ``/tf`` and ``/tf_static``: time-interpolated, chained through the tree.

Each child frame has one parent. Dynamic edges interpolate between samples
(linear translation, quaternion slerp) and are held constant for at most
``tolerance_ns`` beyond their first or last sample; further out, and for
frames not linked, ``lookup`` raises MissingTransform. Poses are 4×4
matrices mapping points of the source frame into the target frame.

Example:
    >>> buf = TransformBuffer(tolerance_ns=0)
    >>> buf.add("map", "base", 0, (0.0, 0, 0), (0, 0, 0, 1.0))
    >>> buf.add("map", "base", 10, (1.0, 0, 0), (0, 0, 0, 1.0))
    >>> buf.add("base", "laser", 0, (0, 0, 0.5), (0, 0, 0, 1.0), static=True)
    >>> buf.lookup("map", "laser", 5)[:3, 3].tolist()
    [0.5, 0.0, 0.5]
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scan2cage.errors import MissingTransform
from scan2cage.ingest.fields import stamp_ns

__all__ = ["TransformBuffer", "pose_matrix", "quaternion_matrix", "rotate", "slerp"]


def quaternion_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion ``(x, y, z, w)`` (normalised first).

    >>> quaternion_matrix((0, 0, 1, 0)).round(12).tolist()[0]
    [-1.0, 0.0, 0.0]
    """
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def pose_matrix(translation: Sequence[float], quaternion: Sequence[float]) -> np.ndarray:
    """4×4 pose from a translation and a quaternion ``(x, y, z, w)``."""
    pose = np.eye(4)
    pose[:3, :3] = quaternion_matrix(quaternion)
    pose[:3, 3] = translation
    return pose


def rotate(vectors: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(n, 3) vectors turned by a 4×4 pose's rotation (a contiguous 3×3 keeps matmul fast).

    >>> rotate(np.array([[1.0, 0, 0]]), pose_matrix((5, 5, 5), (0, 0, 1, 0))).round(12).tolist()
    [[-1.0, 0.0, 0.0]]
    """
    return vectors @ np.ascontiguousarray(np.asarray(pose, dtype=float)[:3, :3].T)


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions, along the shorter arc.

    >>> slerp(np.array([0, 0, 0, 1.0]), np.array([0, 0, 1.0, 0]), 0.5).round(6).tolist()
    [0.0, 0.0, 0.707107, 0.707107]
    """
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: normalised linear interpolation is exact to ~1e-7
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


@dataclass
class _Edge:
    """The samples of one child frame's pose in its parent, in time order."""

    parent: str
    static: bool
    times: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    rotations: list[np.ndarray] = field(default_factory=list)


class TransformBuffer:
    """Poses between frames from TF samples; ``tolerance_ns`` bounds the hold beyond the data."""

    def __init__(self, tolerance_ns: int = 10_000_000):
        self.tolerance_ns = int(tolerance_ns)
        self._edges: dict[str, _Edge] = {}

    @property
    def frames(self) -> set[str]:
        """Every frame named so far."""
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def add(self, parent: str, child: str, stamp: int, translation: Sequence[float],
            quaternion: Sequence[float], static: bool = False) -> None:
        """Add one sample: the pose of ``child`` in ``parent`` at ``stamp`` (ns).

        A child that changes parent, or becomes static, starts a new history.
        """
        parent, child = parent.lstrip("/"), child.lstrip("/")
        q = np.asarray(quaternion, dtype=float)
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or norm < 1e-9 or not np.all(np.isfinite(translation)):
            raise MissingTransform(
                f"transform {parent} -> {child} at {stamp} ns is not finite or has a zero "
                f"quaternion: t={list(translation)}, q={list(quaternion)}"
            )
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:
            edge = self._edges[child] = _Edge(parent, static)
        if static:
            edge.times[:] = [0]
            edge.translations[:] = [np.asarray(translation, dtype=float)]
            edge.rotations[:] = [q / norm]
            return
        at = bisect.bisect_right(edge.times, stamp)
        edge.times.insert(at, int(stamp))
        edge.translations.insert(at, np.asarray(translation, dtype=float))
        edge.rotations.insert(at, q / norm)

    def add_message(self, message: Any, static: bool = False) -> list[str]:
        """Add every transform of a decoded ``tf2_msgs/TFMessage`` (ROS 1 or ROS 2).

        Returns the reasons for the transforms left out (non-finite values).
        """
        rejected = []
        for ts in message.transforms:
            tr, rot = ts.transform.translation, ts.transform.rotation
            parent, child = ts.header.frame_id, ts.child_frame_id
            try:
                self.add(parent, child, stamp_ns(ts.header.stamp), (tr.x, tr.y, tr.z),
                         (rot.x, rot.y, rot.z, rot.w), static)
            except MissingTransform:
                rejected.append(f"unusable transform {parent} -> {child} (not finite)")
        return rejected

    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors, up to the root."""
        chain = [frame]
        while chain[-1] in self._edges:
            chain.append(self._edges[chain[-1]].parent)
            if len(chain) > len(self._edges) + 1:
                raise MissingTransform(f"the TF tree has a cycle through {chain[-1]}")
        return chain

    def root(self, frame: str) -> str:
        """The root of the tree that holds ``frame``."""
        return self._chain(frame.lstrip("/"))[-1]

    def _path(self, target: str, source: str, stamp: int) -> tuple[list[str], list[str]]:
        """The chains from ``source`` and ``target`` up to (not including) their common frame."""
        up_source, up_target = self._chain(source), self._chain(target)
        common = next((f for f in up_source if f in set(up_target)), None)
        if common is None:
            raise MissingTransform(
                f"no chain of transforms links {source} to {target} at {stamp} ns; "
                f"{source} is under {up_source[-1]}, {target} under {up_target[-1]}; "
                f"known frames: {sorted(self.frames)}"
            )
        return up_source[: up_source.index(common)], up_target[: up_target.index(common)]

    def _edge_pose(self, child: str, stamp: int) -> np.ndarray:
        edge = self._edges[child]
        times = edge.times
        if edge.static:
            return pose_matrix(edge.translations[0], edge.rotations[0])
        at = bisect.bisect_left(times, stamp)
        if at < len(times) and times[at] == stamp:
            return pose_matrix(edge.translations[at], edge.rotations[at])
        if 0 < at < len(times):
            t0, t1 = times[at - 1], times[at]
            alpha = (stamp - t0) / (t1 - t0)
            translation = (1 - alpha) * edge.translations[at - 1] + alpha * edge.translations[at]
            return pose_matrix(translation, slerp(edge.rotations[at - 1], edge.rotations[at],
                                                  alpha))
        nearest = 0 if at == 0 else len(times) - 1
        if abs(times[nearest] - stamp) <= self.tolerance_ns:
            return pose_matrix(edge.translations[nearest], edge.rotations[nearest])
        raise MissingTransform(
            f"transform {edge.parent} -> {child} is known from {times[0]} to {times[-1]} ns "
            f"({len(times)} samples), not at {stamp} ns (tolerance {self.tolerance_ns} ns); "
            f"known frames: {sorted(self.frames)}"
        )

    def lookup(self, target: str, source: str, stamp: int) -> np.ndarray:
        """4×4 pose of ``source`` in ``target`` at ``stamp`` ns: ``p_target = T @ p_source``."""
        target, source = target.lstrip("/"), source.lstrip("/")
        from_source, from_target = self._path(target, source, stamp)
        common_source = np.eye(4)
        for child in from_source:
            common_source = self._edge_pose(child, stamp) @ common_source
        common_target = np.eye(4)
        for child in from_target:
            common_target = self._edge_pose(child, stamp) @ common_target
        return np.linalg.solve(common_target, common_source)

    def ready(self, target: str, source: str, stamp: int) -> bool:
        """True when the frames are linked and every dynamic edge between them has a
        sample at or after ``stamp``, so later samples cannot change ``lookup``'s answer."""
        target, source = target.lstrip("/"), source.lstrip("/")
        try:
            from_source, from_target = self._path(target, source, stamp)
        except MissingTransform:
            return False
        return all(self._edges[c].static or self._edges[c].times[-1] >= stamp
                   for c in from_source + from_target)

    def prune_before(self, stamp: int) -> None:
        """Forget dynamic samples older than ``stamp``, keeping the last one before it."""
        for edge in self._edges.values():
            keep_from = bisect.bisect_right(edge.times, stamp) - 1
            if keep_from > 0 and not edge.static:
                del edge.times[:keep_from]
                del edge.translations[:keep_from]
                del edge.rotations[:keep_from]

    def sample_count(self) -> int:
        """Samples held (for memory checks)."""
        return sum(len(e.times) for e in self._edges.values())
