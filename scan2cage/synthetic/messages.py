"""ROS 2 message dicts for the simulated sensors, ready for ``Ros2LogWriter.write``.

Stamps are integer nanoseconds; lengths metres. No-return conventions:
LaserScan ranges keep REP 117 (NaN dropout, ±inf out of range); 32FC1
depth keeps the same values (REP 118), 16UC1 depth writes 0; organised
clouds write NaN points.

Example:
    >>> header(1_500_000_000, "laser")
    {'stamp': {'sec': 1, 'nanosec': 500000000}, 'frame_id': 'laser'}
"""

from __future__ import annotations

import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.synthetic.sensors import PinholeCamera, PlanarLidar
from scan2cage.synthetic.viewpoints import pose_to_translation_quaternion

__all__ = [
    "DEPTH_ENCODINGS",
    "camera_info",
    "compressed_image",
    "depth_image",
    "header",
    "laser_scan",
    "organised_cloud",
    "rgb_image",
    "tf_message",
]

DEPTH_ENCODINGS = ("32FC1", "16UC1")
_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


def header(stamp_ns: int, frame_id: str) -> dict:
    """A std_msgs/Header."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def tf_message(stamp_ns: int, transforms: list[tuple[str, str, np.ndarray]]) -> dict:
    """A tf2_msgs/TFMessage of (parent, child, 4×4 child→parent pose) triples.

    >>> tf_message(0, [("world", "base_link", np.eye(4))])["transforms"][0]["child_frame_id"]
    'base_link'
    """
    out = []
    for parent, child, pose in transforms:
        (tx, ty, tz), (qx, qy, qz, qw) = pose_to_translation_quaternion(pose)
        out.append({"header": header(stamp_ns, parent), "child_frame_id": child,
                    "transform": {"translation": {"x": tx, "y": ty, "z": tz},
                                  "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}})
    return {"transforms": out}


def laser_scan(stamp_ns: int, frame_id: str, lidar: PlanarLidar, ranges: np.ndarray,
               scan_time_s: float) -> dict:
    """A sensor_msgs/LaserScan; beams are simultaneous (time_increment 0).

    >>> msg = laser_scan(0, "laser", PlanarLidar(), np.ones(1081), 0.1)
    >>> len(msg["ranges"]), msg["range_max"]
    (1081, 4.0)
    """
    if len(ranges) != lidar.beam_count:
        raise InvalidInput(f"LaserScan: {len(ranges)} ranges for {lidar.beam_count} beams")
    angles = lidar.angles()
    return {"header": header(stamp_ns, frame_id),
            "angle_min": float(angles[0]), "angle_max": float(angles[-1]),
            "angle_increment": lidar.angle_increment, "time_increment": 0.0,
            "scan_time": scan_time_s, "range_min": lidar.range_min,
            "range_max": lidar.range_max,
            "ranges": np.asarray(ranges, dtype=np.float32).tolist(), "intensities": []}


def camera_info(stamp_ns: int, frame_id: str, camera: PinholeCamera) -> dict:
    """A sensor_msgs/CameraInfo for an undistorted pinhole camera (plumb_bob, d = 0).

    >>> camera_info(0, "cam", PinholeCamera())["p"][:4]
    [525.0, 0.0, 319.5, 0.0]
    """
    k = camera.k()
    p = np.hstack([k, np.zeros((3, 1))])
    return {"header": header(stamp_ns, frame_id), "height": camera.height,
            "width": camera.width, "distortion_model": "plumb_bob", "d": [0.0] * 5,
            "k": k.ravel().tolist(), "r": np.eye(3).ravel().tolist(), "p": p.ravel().tolist(),
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def depth_image(stamp_ns: int, frame_id: str, depth_m: np.ndarray, encoding: str) -> dict:
    """A depth sensor_msgs/Image: 32FC1 metres (REP 118 non-finite values) or 16UC1 millimetres.

    >>> depth_image(0, "cam", np.array([[1.2344, np.nan]]), "16UC1")["data"]
    b'\\xd2\\x04\\x00\\x00'
    """
    height, width = depth_m.shape
    if encoding == "32FC1":
        pixels = depth_m.astype("<f4")
    elif encoding == "16UC1":
        ok = np.isfinite(depth_m) & (depth_m > 0) & (depth_m < 65.5345)
        pixels = np.where(ok, np.round(np.where(ok, depth_m, 0.0) * 1000.0), 0).astype("<u2")
    else:
        raise InvalidInput(f"depth encoding {encoding!r}: expected one of {DEPTH_ENCODINGS}")
    return {"header": header(stamp_ns, frame_id), "height": height, "width": width,
            "encoding": encoding, "is_bigendian": 0, "step": width * pixels.itemsize,
            "data": pixels.tobytes()}


def rgb_image(stamp_ns: int, frame_id: str, rgb: np.ndarray) -> dict:
    """An rgb8 sensor_msgs/Image from an (H, W, 3) uint8 array."""
    height, width, _ = rgb.shape
    return {"header": header(stamp_ns, frame_id), "height": height, "width": width,
            "encoding": "rgb8", "is_bigendian": 0, "step": 3 * width,
            "data": np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()}


def compressed_image(stamp_ns: int, frame_id: str, data: bytes, image_format: str) -> dict:
    """A sensor_msgs/CompressedImage (``image_format`` "jpeg" or "png")."""
    return {"header": header(stamp_ns, frame_id), "format": image_format, "data": bytes(data)}


def organised_cloud(stamp_ns: int, frame_id: str, points: np.ndarray) -> dict:
    """An organised sensor_msgs/PointCloud2 (x, y, z, intensity float32) from (rows, cols, 3).

    NaN points are no returns; their intensity is 0, the others' 1.

    >>> cloud = organised_cloud(0, "lidar", np.zeros((2, 3, 3)))
    >>> cloud["height"], cloud["width"], cloud["point_step"], len(cloud["data"])
    (2, 3, 16, 96)
    """
    rows, cols, _ = points.shape
    valid = np.isfinite(points).all(axis=-1)
    packed = np.empty((rows, cols, 4), dtype="<f4")
    packed[..., :3] = points
    packed[..., 3] = valid.astype(np.float32)
    fields = [{"name": n, "offset": 4 * i, "datatype": _FLOAT32, "count": 1}
              for i, n in enumerate(("x", "y", "z", "intensity"))]
    return {"header": header(stamp_ns, frame_id), "height": rows, "width": cols,
            "fields": fields, "is_bigendian": False, "point_step": 16, "row_step": 16 * cols,
            "data": packed.tobytes(), "is_dense": bool(valid.all())}
