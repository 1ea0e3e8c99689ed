"""Depth images with distortion against analytic rays (forward models written out here)."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from scan2cage.errors import UnsupportedMessage
from scan2cage.ingest.camera import CameraModel, camera_model_from_info
from scan2cage.ingest.depthimage import read_depth_image

K = np.array([[300.0, 0.0, 31.5], [0.0, 310.0, 23.5], [0.0, 0.0, 1.0]])
W, H = 64, 48


def plumb_bob(x, y, k1, k2, p1, p2, k3):
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def image(depth, encoding, bigendian=False, pad=0):
    kind = {"16UC1": "u2", "32FC1": "f4"}[encoding]
    raw = depth.astype((">" if bigendian else "<") + kind)
    h, w = depth.shape
    step = raw.itemsize * w + pad
    rows = np.zeros((h, step), np.uint8)
    rows[:, : raw.itemsize * w] = raw.view(np.uint8).reshape(h, -1)
    return NS(header=NS(stamp=NS(sec=4, nanosec=0), frame_id="cam_optical"), height=h, width=w,
              encoding=encoding, is_bigendian=int(bigendian), step=step, data=rows.tobytes())


@pytest.mark.parametrize(("encoding", "bigendian", "pad"),
                         [("16UC1", False, 0), ("16UC1", True, 6), ("32FC1", False, 4)])
def test_plumb_bob_rays_hit_a_plane_at_its_depth(encoding, bigendian, pad):
    d = (-0.25, 0.08, 0.001, -0.002, 0.01)
    camera = CameraModel(W, H, K, "plumb_bob", d)
    depth = np.full((H, W), 2000.0 if encoding == "16UC1" else 2.0)
    depth[5, 7] = 0.0
    if encoding == "32FC1":
        depth[6, 9] = np.nan
    bundle = read_depth_image(image(depth, encoding, bigendian, pad), camera, np.eye(4), "/d#0")
    assert bundle.image_shape == (H, W) and len(bundle.ranges) == H * W
    no_return = np.isnan(bundle.ranges).reshape(H, W)
    assert no_return[5, 7] and no_return.sum() == (2 if encoding == "32FC1" else 1)
    points = (bundle.directions * bundle.ranges[:, None]).reshape(H, W, 3)
    ok = ~no_return
    assert np.allclose(points[ok][:, 2], 2.0, atol=1e-9)
    xd, yd = plumb_bob(points[..., 0] / points[..., 2], points[..., 1] / points[..., 2], *d)
    v, u = np.mgrid[0:H, 0:W]
    assert np.allclose((K[0, 0] * xd + K[0, 2])[ok], u[ok], atol=1e-6)
    assert np.allclose((K[1, 1] * yd + K[1, 2])[ok], v[ok], atol=1e-6)
    assert np.allclose(np.linalg.norm(bundle.directions, axis=1), 1.0)
    assert len(bundle.triangles) == 2 * (H - 1) * (W - 1)


def test_equidistant_rays_match_the_fisheye_model():
    k4 = (0.05, -0.01, 0.002, -0.0005)
    camera = CameraModel(W, H, K, "equidistant", k4)
    rays = camera.pixel_rays()
    theta = np.arccos(rays[..., 2])
    phi = np.arctan2(rays[..., 1], rays[..., 0])
    theta_d = theta * (1 + k4[0] * theta**2 + k4[1] * theta**4 + k4[2] * theta**6
                       + k4[3] * theta**8)
    v, u = np.mgrid[0:H, 0:W]
    assert np.allclose(K[0, 0] * theta_d * np.cos(phi) + K[0, 2], u, atol=1e-6)
    assert np.allclose(K[1, 1] * theta_d * np.sin(phi) + K[1, 2], v, atol=1e-6)


def test_pose_and_range_limit():
    camera = CameraModel(W, H, K)
    depth = np.full((H, W), 3.0)
    depth[0, :] = 30.0
    pose = np.array([[0, 0, 1, 1.0], [-1, 0, 0, 2.0], [0, -1, 0, 0.5], [0, 0, 0, 1]])
    bundle = read_depth_image(image(depth, "32FC1"), camera, pose, "/d#0", max_range=10.0)
    assert np.isposinf(bundle.ranges.reshape(H, W)[0]).all()  # beyond the reach: none within
    centre = np.ravel_multi_index((23, 31), (H, W))  # not the principal point exactly
    ray = np.array([(31 - 31.5) / 300, (23 - 23.5) / 310, 1.0])
    want = pose[:3, :3] @ (ray * 3.0) + pose[:3, 3]
    got = bundle.origin + bundle.directions[centre] * bundle.ranges[centre]
    assert np.allclose(got, want, atol=1e-12)


def test_size_mismatch_and_wrong_encoding_are_unsupported():
    camera = CameraModel(W + 1, H, K)
    with pytest.raises(UnsupportedMessage, match="64×48 but its CameraInfo is 65×48"):
        read_depth_image(image(np.ones((H, W)), "32FC1"), camera, np.eye(4), "/d#0")
    msg = image(np.ones((H, W)), "32FC1")
    msg.encoding = "rgb8"
    with pytest.raises(UnsupportedMessage, match="not depth"):
        read_depth_image(msg, CameraModel(W, H, K), np.eye(4), "/d#0")


def test_camera_info_checks():
    def info(**kw):
        base = dict(width=W, height=H, distortion_model="plumb_bob", d=[0.1, 0, 0, 0, 0],
                    k=K.ravel().tolist(), binning_x=0, binning_y=0,
                    roi=NS(x_offset=0, y_offset=0, width=0, height=0))
        base.update(kw)
        return NS(**base)
    model = camera_model_from_info(info(), "/info#0")
    assert model.d[0] == 0.1 and model.colmap_camera()[0] == "OPENCV"
    ros1 = NS(**{k.upper() if k in ("d", "k") else k: v for k, v in vars(info()).items()})
    assert np.array_equal(camera_model_from_info(ros1, "/info#0").k, K)
    with pytest.raises(UnsupportedMessage, match="uncalibrated"):
        camera_model_from_info(info(k=[0.0] * 9), "/info#0")
    with pytest.raises(UnsupportedMessage, match="binning"):
        camera_model_from_info(info(binning_x=2), "/info#0")
    with pytest.raises(UnsupportedMessage, match="distortion model"):
        camera_model_from_info(info(distortion_model="fov"), "/info#0")


def test_pixels_without_an_undistorted_ray_are_left_out():
    """With k1 = -1 the radial map r(1 - r²) peaks at 0.385: pixels beyond it have no ray."""
    k = np.array([[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]])
    camera = CameraModel(W, H, k, "plumb_bob", (-1.0, 0.0, 0.0, 0.0, 0.0))
    v, u = np.mgrid[0:H, 0:W]
    radius = np.hypot((u - 31.5) / 40, (v - 23.5) / 40)
    reachable = radius < 2 / (3 * np.sqrt(3)) - 1e-3
    bundle = read_depth_image(image(np.full((H, W), 1.0), "32FC1"), camera, np.eye(4), "/d#0")
    assert bundle.image_shape is None
    assert reachable.sum() <= len(bundle.ranges) < H * W
    assert np.isfinite(bundle.directions).all() and np.isfinite(bundle.ranges).all()
    assert bundle.triangles.max() < len(bundle.ranges)
    points = bundle.directions * bundle.ranges[:, None]
    assert np.allclose(points[:, 2], 1.0)
    assert np.hypot(points[:, 0], points[:, 1]).max() < 1 / np.sqrt(3)  # before the fold
