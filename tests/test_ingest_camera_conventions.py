"""Pixel conventions between ROS and COLMAP, the cached fold radius, and readable skip reasons.

ROS (CameraInfo) puts the centre of the top-left pixel at (0, 0), COLMAP at
(0.5, 0.5). Checked against pycolmap itself: its projection of a known point,
and where its SIFT finds a blob drawn at a known ROS pixel.
"""

from __future__ import annotations

import io

import numpy as np
import pycolmap
import pytest
from ingest_helpers import camera_info, header, tf_message, transform
from PIL import Image as PILImage

from scan2cage.ingest import camera as camera_module
from scan2cage.ingest.camera import COLMAP_PIXEL_OFFSET, CameraModel, distort
from scan2cage.ingest.loader import open_view_log
from scan2cage.ingest.writer import Ros2LogWriter
from scan2cage.multiview.sfm import _colmap_camera

K = np.array([[500.0, 0.0, 319.5], [0.0, 480.0, 239.5], [0.0, 0.0, 1.0]])
POINTS = np.array([[0.1, -0.05, 1.0], [-0.3, 0.2, 0.8], [0.0, 0.0, 2.0], [0.25, 0.3, 1.2]])


def _ros_pixels(k, d, model, points):
    """Where ROS's pinhole + distortion model puts optical-frame ``points`` (pixel centres at
    integers)."""
    n = distort(points[:, :2] / points[:, 2:], np.asarray(d), model) if d else \
        points[:, :2] / points[:, 2:]
    return np.stack([k[0, 0] * n[:, 0] + k[0, 1] * n[:, 1] + k[0, 2],
                     k[1, 1] * n[:, 1] + k[1, 2]], axis=1)


@pytest.mark.parametrize(("model", "d"), [
    ("plumb_bob", ()),
    ("plumb_bob", (0.05, -0.02, 0.001, -0.0005, 0.0)),
    ("rational_polynomial", (0.05, -0.02, 0.001, -0.0005, 0.003, 0.01, 0.0, 0.002)),
    ("equidistant", (0.02, -0.01, 0.003, 0.0)),
])
def test_pycolmap_reprojects_a_known_point_half_a_pixel_from_ros(model, d):
    cam = CameraModel(640, 480, K, model, d)
    colmap = _colmap_camera(cam, 1)
    ros = _ros_pixels(K, d, model, POINTS)
    got = np.asarray(colmap.img_from_cam(POINTS))
    assert np.allclose(got, ros + COLMAP_PIXEL_OFFSET, atol=1e-9)
    # and back: the keypoint at that COLMAP pixel, minus the offset, is the ray of the point
    rays = cam.rays(got - COLMAP_PIXEL_OFFSET)
    assert np.allclose(rays, POINTS / np.linalg.norm(POINTS, axis=1, keepdims=True), atol=1e-9)


def test_image_centre_is_width_over_two_in_colmap():
    name, params = CameraModel(640, 480, K).colmap_camera()
    assert name == "OPENCV" and params[2:4] == [320.0, 240.0]


def test_sift_finds_a_blob_at_its_ros_pixel_plus_half():
    h, w = 96, 128
    v, u = np.mgrid[0:h, 0:w].astype(float)
    found = []
    for u0, v0 in ((60.0, 40.0), (47.0, 55.0)):  # ROS pixel coordinates of the blob centre
        blob = 30 + 200 * np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * 3.0**2))
        options = pycolmap.FeatureExtractionOptions()
        options.sift.max_num_features = 50
        extractor = pycolmap.FeatureExtractor.create(options, pycolmap.Device.cpu)
        keypoints, _ = extractor.extract_from_uint8_array(blob.astype(np.uint8))
        xy = np.array([(k.x, k.y) for k in keypoints]) - COLMAP_PIXEL_OFFSET
        found.append(np.linalg.norm(xy - (u0, v0), axis=1).min())
    assert max(found) < 0.05  # without the offset the blob would be 0.71 px off


def test_fold_radius_is_computed_once_per_distortion():
    camera_module._fold_radius.cache_clear()
    cam = CameraModel(64, 48, K, "plumb_bob", (0.05, -0.02, 0.001, 0.0, 0.0))
    pixels = np.array([[10.0, 20.0], [30.0, 5.5]])
    first = cam.rays(pixels)
    for _ in range(5):
        assert np.array_equal(cam.rays(pixels), first)
    CameraModel(64, 48, 2 * K, "plumb_bob", cam.d).rays(pixels)  # same distortion
    assert camera_module._fold_radius.cache_info().misses == 1


def test_undecodable_images_are_skipped_under_one_readable_reason(tmp_path):
    path = tmp_path / "garbage.mcap"
    png = io.BytesIO()
    PILImage.fromarray(np.zeros((4, 6, 3), np.uint8)).save(png, format="PNG")
    k = np.array([[5.0, 0, 3], [0, 5, 2], [0, 0, 1]])
    with Ros2LogWriter(path) as log:
        log.write("/tf_static", "tf2_msgs/msg/TFMessage",
                  tf_message(transform("world", "cam", 0, (0, 0, 0))), 0)
        for i in range(4):
            log.write("/cam/camera_info", "sensor_msgs/msg/CameraInfo",
                      camera_info(i, "cam", 6, 4, k), i)
            data = png.getvalue() if i == 0 else f"not an image {i}".encode()
            log.write("/cam/image/compressed", "sensor_msgs/msg/CompressedImage",
                      {"header": header(i, "cam"), "format": "jpeg", "data": data}, i)
    with open_view_log(path) as src:
        views = list(src.views())
        report = src.report
    assert [v.source for v in views] == ["/cam/image/compressed#0"]
    assert sum(report.skipped.values()) == 3 and len(report.skipped) == 1
    (reason, example), = report.skip_examples.items()
    for text in (reason, example):
        assert "BytesIO" not in text and " at 0x" not in text
    assert example.endswith("cannot identify image file '/cam/image/compressed#1'")
