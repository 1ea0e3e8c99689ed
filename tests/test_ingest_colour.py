"""Colour images: raw encodings, JPEG/PNG through Pillow, and the fox photos' conversion."""

from __future__ import annotations

import io
import json
from types import SimpleNamespace as NS

import numpy as np
import pytest
from convert_fox import convert
from ingest_helpers import REALDATA, camera_info, header, tf_message, transform
from PIL import Image as PILImage

from scan2cage.errors import InvalidInput, UnsupportedMessage
from scan2cage.ingest.colourimage import decode_colour
from scan2cage.ingest.loader import open_view_log
from scan2cage.ingest.source import open_log
from scan2cage.ingest.writer import Ros2LogWriter

RGB = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3) * 7


def raw(pixels, encoding, pad=2):
    h, w = pixels.shape[:2]
    flat = pixels.reshape(h, -1)
    rows = np.zeros((h, flat.shape[1] + pad), np.uint8)
    rows[:, : flat.shape[1]] = flat
    return NS(header=NS(stamp=NS(sec=0, nanosec=0), frame_id="cam"), height=h, width=w,
              encoding=encoding, is_bigendian=0, step=rows.shape[1], data=rows.tobytes())


def test_raw_encodings():
    assert np.array_equal(decode_colour(raw(RGB, "rgb8")), RGB)
    assert np.array_equal(decode_colour(raw(RGB[..., ::-1].copy(), "bgr8")), RGB)
    rgba = np.concatenate([RGB, np.full((2, 3, 1), 255, np.uint8)], axis=2)
    assert np.array_equal(decode_colour(raw(rgba, "rgba8")), RGB)
    grey = RGB[..., 0].copy()
    assert np.array_equal(decode_colour(raw(grey, "mono8")), np.repeat(grey[..., None], 3, 2))
    with pytest.raises(UnsupportedMessage, match="yuv422"):
        decode_colour(raw(RGB, "yuv422"))


def test_png_is_exact_and_jpeg_is_close():
    yy, xx = np.mgrid[0:32, 0:48]
    smooth = np.stack([xx * 5, yy * 7, (xx + yy) * 3], -1).astype(np.uint8)
    for fmt, tolerance in (("png", 0), ("jpeg", 12)):
        buffer = io.BytesIO()
        PILImage.fromarray(smooth).save(buffer, format=fmt.upper(), quality=95)
        got = decode_colour(NS(format=fmt, data=buffer.getvalue()))
        assert got.shape == (32, 48, 3) and got.dtype == np.uint8
        assert np.abs(got.astype(int) - smooth).max() <= tolerance
    with pytest.raises(UnsupportedMessage, match="cannot be decoded"):
        decode_colour(NS(format="jpeg", data=b"not a jpeg"))


def test_fox_photos_convert_with_optical_poses(tmp_path):
    fox = REALDATA / "fox"
    meta = json.loads((fox / "transforms.json").read_text())
    path = tmp_path / "fox.mcap"
    assert convert(fox, path) == 20
    with open_view_log(path) as log:
        views = list(log.views())
        report = log.report
    assert len(views) == 20 and report.fixed_frame == "world"
    assert report.skipped == {}
    for view, frame in zip(views, meta["frames"], strict=True):
        nerf = np.array(frame["transform_matrix"])
        assert view.image.shape == (1920, 1080, 3)
        assert np.allclose(view.pose[:3, 3], nerf[:3, 3], atol=1e-9)
        # ROS optical axes: x right = NeRF x, y down = -NeRF y, z forward = -NeRF z.
        for axis, sign in ((0, 1), (1, -1), (2, -1)):
            assert np.allclose(view.pose[:3, axis], sign * nerf[:3, axis], atol=1e-6)
        # COLMAP's principal point, in ROS pixels (centre of the top-left pixel at 0, 0)
        assert np.allclose(view.camera.k, [[meta["fl_x"], 0, meta["cx"] - 0.5],
                                           [0, meta["fl_y"], meta["cy"] - 0.5], [0, 0, 1]])
    assert views[0].camera.d[:4] == (meta["k1"], meta["k2"], meta["p1"], meta["p2"])
    with open_log(path) as log:
        first = next(iter(log.messages(["/camera/image_raw/compressed"])))
    assert first.message.data == (fox / meta["frames"][0]["file_path"]).read_bytes()


def test_image_and_camera_info_of_different_size_are_counted_skips(tmp_path):
    path = tmp_path / "mismatch.mcap"
    png = io.BytesIO()
    PILImage.fromarray(np.zeros((4, 6, 3), np.uint8)).save(png, format="PNG")
    k = np.array([[5.0, 0, 3], [0, 5, 2], [0, 0, 1]])
    with Ros2LogWriter(path) as log:
        log.write("/tf_static", "tf2_msgs/msg/TFMessage",
                  tf_message(transform("world", "cam", 0, (0, 0, 0))), 0)
        for i, width in enumerate((6, 7, 6)):
            log.write("/cam/camera_info", "sensor_msgs/msg/CameraInfo",
                      camera_info(i, "cam", width, 4, k), i)
            log.write("/cam/image/compressed", "sensor_msgs/msg/CompressedImage",
                      {"header": header(i, "cam"), "format": "png", "data": png.getvalue()}, i)
    with open_view_log(path) as log:
        views = list(log.views())
        report = log.report
    assert [v.source for v in views] == ["/cam/image/compressed#0", "/cam/image/compressed#2"]
    assert report.skipped == {
        "/cam/image/compressed: image in 'cam' is #×# but its CameraInfo is #×#": 1}
    assert "6×4 but its CameraInfo is 7×4" in next(iter(report.skip_examples.values()))


def test_images_without_camera_info_are_not_usable(tmp_path):
    path = tmp_path / "noinfo.mcap"
    with Ros2LogWriter(path) as log:
        log.write("/cam/image/compressed", "sensor_msgs/msg/CompressedImage",
                  {"header": header(0, "cam"), "format": "png", "data": b""}, 0)
    with pytest.raises(InvalidInput, match="no CameraInfo"):
        open_view_log(path)
