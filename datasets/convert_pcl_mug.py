"""Convert PCL's organised stereo cloud of a mug on a table to a ROS 2 MCAP.

The log holds one organised PointCloud2 (x y z rgb, NaN = no depth) on
``/camera/points`` in frame ``camera`` (x right, y down, z forward, sensor
at the origin), a ``/tf_static`` transform table → camera, and a
``scan2cage.scene`` metadata record. The ``table`` frame comes from a RANSAC
plane fit (open3d ``segment_plane``, seeded): z along the table normal
towards the camera, x along the camera's x projected onto the table, origin
below the centre of the mug (the largest cluster standing on the table).
The ROI is the mug's box grown by ``margin`` on every side, from
``margin`` below the table top; ``support_plane_z`` = 0 marks the table top.

Usage: ``python datasets/convert_pcl_mug.py table_scene_mug_stereo_textured.pcd mug.mcap``
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from scan2cage.errors import InvalidInput
from scan2cage.ingest.writer import Ros2LogWriter

__all__ = ["convert", "main", "read_organised_pcd", "table_frame"]

PLANE_DISTANCE_M = 0.01  # RANSAC inlier distance
CLUSTER_EPS_M = 0.02  # DBSCAN neighbourhood for the object on the table
MAX_OBJECT_HEIGHT_M = 0.3


def read_organised_pcd(src: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) float32 points (NaN = no depth) and (H, W, 3) uint8 colours of a PCD.

    open3d keeps the points in file order when NaNs are kept; the header's
    WIDTH and HEIGHT give the grid.
    """
    header = {}
    with open(src, "rb") as stream:
        for raw in stream:
            words = raw.decode("ascii", "replace").split()
            if words and not words[0].startswith("#"):
                header[words[0]] = words[1:]
            if words and words[0] == "DATA":
                break
    try:
        width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
    except (KeyError, IndexError, ValueError) as err:
        raise InvalidInput(f"{src}: PCD header without WIDTH/HEIGHT ({err})") from err
    cloud = o3d.io.read_point_cloud(str(src), remove_nan_points=False,
                                    remove_infinite_points=False)
    points = np.asarray(cloud.points)
    if height < 2 or len(points) != width * height:
        raise InvalidInput(f"{src}: {len(points)} points read; expected an organised "
                           f"{width}×{height} cloud")
    colours = (np.round(np.asarray(cloud.colors) * 255).astype(np.uint8)
               if cloud.has_colors() else np.zeros_like(points, dtype=np.uint8))
    return (points.astype(np.float32).reshape(height, width, 3),
            colours.reshape(height, width, 3))


def table_frame(points: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict]:
    """The 4×4 pose of the table frame in the camera frame, the object's points in the table
    frame, and a description of the fit."""
    valid = points[np.isfinite(points).all(axis=1)].astype(np.float64)
    o3d.utility.random.seed(seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(valid))
    (a, b, c, d), inliers = cloud.segment_plane(PLANE_DISTANCE_M, 3, 1000)
    normal, offset = np.array([a, b, c]), d
    if offset < 0:  # make the camera (the origin) lie on the positive side
        normal, offset = -normal, -offset
    height = valid @ normal + offset
    above = valid[(height > PLANE_DISTANCE_M) & (height < MAX_OBJECT_HEIGHT_M)]
    labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above))
                        .cluster_dbscan(CLUSTER_EPS_M, 20))
    if not np.any(labels >= 0):
        raise InvalidInput("no object found standing on the fitted table plane")
    obj = above[labels == np.argmax(np.bincount(labels[labels >= 0]))]
    centre = obj.mean(axis=0)
    origin = centre - (centre @ normal + offset) * normal
    x_axis = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    x_axis /= np.linalg.norm(x_axis)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x_axis, np.cross(normal, x_axis), normal], axis=1)
    pose[:3, 3] = origin
    in_table = (obj - origin) @ pose[:3, :3]
    info = {"plane_camera": [float(v) for v in (*normal, offset)],
            "plane_inliers": len(inliers), "object_points": len(obj)}
    return pose, in_table, info


def convert(src: str | os.PathLike[str], dst: str | os.PathLike[str],
            margin: float = 0.03, scene_metadata: bool = True) -> dict:
    """Write ``dst`` from the PCD ``src``; returns the scene metadata (written unless
    ``scene_metadata`` is False: a recording as a robot makes it, with no ROI)."""
    points, colours = read_organised_pcd(src)
    height, width = points.shape[:2]
    table_in_camera, mug, info = table_frame(points.reshape(-1, 3))
    camera_in_table = np.linalg.inv(table_in_camera)
    lower, upper = mug.min(axis=0) - margin, mug.max(axis=0) + margin
    lower[2] = -margin
    rgb = colours.reshape(-1, 3).astype(np.uint32)
    packed = ((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).view(np.float32)
    record = np.empty(height * width, dtype=[("xyz", "<f4", 3), ("rgb", "<f4")])
    record["xyz"], record["rgb"] = points.reshape(-1, 3), packed
    stamp = {"sec": 1, "nanosec": 0}
    scene = {
        "fixed_frame": "table",
        "roi": ",".join(f"{v:.4f}" for v in (*lower, *upper)),
        "dimension": "3",
        "support_plane_z": "0.0",
        "source": Path(src).name,
        "table_fit": f"RANSAC plane, inlier distance {PLANE_DISTANCE_M} m, "
                     f"{info['plane_inliers']} inliers; object {info['object_points']} points",
    }
    with Ros2LogWriter(dst) as log:
        if scene_metadata:
            log.add_metadata("scan2cage.scene", scene)
        quaternion = Rotation.from_matrix(camera_in_table[:3, :3]).as_quat()
        log.write("/tf_static", "tf2_msgs/msg/TFMessage", {"transforms": [{
            "header": {"stamp": stamp, "frame_id": "table"}, "child_frame_id": "camera",
            "transform": {
                "translation": dict(zip("xyz", camera_in_table[:3, 3].tolist(), strict=True)),
                "rotation": dict(zip("xyzw", quaternion.tolist(), strict=True))},
        }]}, 1_000_000_000)
        log.write("/camera/points", "sensor_msgs/msg/PointCloud2", {
            "header": {"stamp": stamp, "frame_id": "camera"},
            "height": height, "width": width,
            "fields": [{"name": n, "offset": 4 * i, "datatype": 7, "count": 1}
                       for i, n in enumerate(("x", "y", "z", "rgb"))],
            "is_bigendian": False, "point_step": 16, "row_step": 16 * width,
            "data": record.tobytes(), "is_dense": False,
        }, 1_000_000_000)
    return scene


def main(argv: list[str] | None = None) -> None:
    """Command line: ``convert_pcl_mug.py SRC DST [--margin M]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", type=Path, help="organised PCD file")
    parser.add_argument("dst", type=Path, help="output MCAP")
    parser.add_argument("--margin", type=float, default=0.03, help="ROI margin in metres")
    args = parser.parse_args(argv)
    scene = convert(args.src, args.dst, args.margin)
    print(f"wrote {args.dst}: ROI {scene['roi']} in frame {scene['fixed_frame']}")


if __name__ == "__main__":
    main()
