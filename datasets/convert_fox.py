"""Convert the instant-ngp fox photos (``images/*.jpg`` + ``transforms.json``) to a ROS 2 MCAP.

Each photo becomes a ``sensor_msgs/CompressedImage`` (the JPEG bytes as they
are) on ``/camera/image_raw/compressed`` with a ``sensor_msgs/CameraInfo``
(plumb_bob k1 k2 p1 p2) on ``/camera/camera_info`` and a ``/tf`` transform
world → camera at the same stamp (one photo a second). ``transform_matrix``
is camera-to-world in OpenGL/NeRF axes (x right, y up, z backwards); ROS's
optical frame is x right, y down, z forward, so its rotation is the NeRF one
times diag(1, -1, -1). The scale is COLMAP's (arbitrary): the scene metadata
says so. ``cx``/``cy`` come from COLMAP, whose top-left pixel centre is at
(0.5, 0.5); ROS puts it at (0, 0), so CameraInfo gets them minus 0.5.

Usage: ``python datasets/convert_fox.py path/to/fox fox.mcap``
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from scan2cage.errors import InvalidInput
from scan2cage.ingest.camera import COLMAP_PIXEL_OFFSET
from scan2cage.ingest.writer import Ros2LogWriter

__all__ = ["NERF_TO_OPTICAL", "camera_info", "convert", "main", "optical_pose"]

NERF_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])  # flips y and z of the camera axes
_PERIOD_NS = 1_000_000_000


def optical_pose(transform_matrix: list[list[float]]) -> np.ndarray:
    """4×4 camera-to-world pose in the ROS optical convention from a NeRF ``transform_matrix``.

    >>> optical_pose(np.eye(4).tolist())[:3, 2].tolist()  # the camera looks along -z of NeRF
    [0.0, 0.0, -1.0]
    """
    pose = np.asarray(transform_matrix, dtype=float)
    if pose.shape != (4, 4):
        raise InvalidInput(f"transform_matrix of shape {pose.shape}; expected 4×4")
    out = pose.copy()
    out[:3, :3] = pose[:3, :3] @ NERF_TO_OPTICAL
    return out


def camera_info(meta: dict, header: dict) -> dict:
    """A CameraInfo message (dict) from transforms.json's intrinsics (ROS pixel centres).

    >>> camera_info({"fl_x": 2.0, "fl_y": 2.0, "cx": 320.0, "cy": 240.0, "w": 640, "h": 480},
    ...             {})["k"][2::3][:2]
    [319.5, 239.5]
    """
    cx, cy = meta["cx"] - COLMAP_PIXEL_OFFSET, meta["cy"] - COLMAP_PIXEL_OFFSET
    k = [meta["fl_x"], 0.0, cx, 0.0, meta["fl_y"], cy, 0.0, 0.0, 1.0]
    return {
        "header": header, "height": int(meta["h"]), "width": int(meta["w"]),
        "distortion_model": "plumb_bob",
        "d": [float(meta.get(n, 0.0)) for n in ("k1", "k2", "p1", "p2", "k3")],
        "k": k, "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        "p": [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def convert(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> int:
    """Write ``dst`` from the folder ``src`` holding transforms.json; returns the image count."""
    src = Path(src)
    try:
        meta = json.loads((src / "transforms.json").read_text())
        frames = meta["frames"]
    except (OSError, ValueError, KeyError) as err:
        raise InvalidInput(f"{src}: no readable transforms.json with frames ({err})") from err
    with Ros2LogWriter(dst) as log:
        log.add_metadata("scan2cage.scene", {
            "fixed_frame": "world", "dimension": "3",
            "scale": "arbitrary (COLMAP reconstruction units, not metres)",
            "source": "instant-ngp fox sample (NVIDIA Source Code License, non-commercial)",
        })
        for i, frame in enumerate(frames):
            stamp_ns = (i + 1) * _PERIOD_NS
            header = {"stamp": {"sec": stamp_ns // _PERIOD_NS, "nanosec": 0},
                      "frame_id": "camera"}
            pose = optical_pose(frame["transform_matrix"])
            quaternion = Rotation.from_matrix(pose[:3, :3]).as_quat()
            log.write("/tf", "tf2_msgs/msg/TFMessage", {"transforms": [{
                "header": {**header, "frame_id": "world"}, "child_frame_id": "camera",
                "transform": {
                    "translation": dict(zip("xyz", pose[:3, 3].tolist(), strict=True)),
                    "rotation": dict(zip("xyzw", quaternion.tolist(), strict=True))},
            }]}, stamp_ns)
            log.write("/camera/camera_info", "sensor_msgs/msg/CameraInfo",
                      camera_info(meta, header), stamp_ns)
            jpeg = (src / frame["file_path"]).read_bytes()
            log.write("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                      {"header": header, "format": "jpeg", "data": jpeg}, stamp_ns)
    return len(frames)


def main(argv: list[str] | None = None) -> None:
    """Command line: ``convert_fox.py SRC_DIR DST``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", type=Path, help="folder with transforms.json and images/")
    parser.add_argument("dst", type=Path, help="output MCAP")
    args = parser.parse_args(argv)
    print(f"{convert(args.src, args.dst)} images written to {args.dst}")


if __name__ == "__main__":
    main()
