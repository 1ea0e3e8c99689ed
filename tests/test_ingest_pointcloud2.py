"""PointCloud2 → RayBundle: layouts checked against points packed independently with struct."""

from __future__ import annotations

import struct
from types import SimpleNamespace as NS

import numpy as np
import pytest
from ingest_helpers import REALDATA
from scipy.spatial.transform import Rotation

from scan2cage.errors import UnsupportedMessage
from scan2cage.ingest.neighbours import direction_triangles
from scan2cage.ingest.pointcloud2 import cloud_points, read_pointcloud2
from scan2cage.ingest.source import open_log

STRUCT = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}


def packed_cloud(points, datatype, bigendian, point_step, offsets, height=1, row_pad=0,
                 extra_field=True):
    """A PointCloud2 built point by point with struct, independent of numpy dtypes."""
    order = ">" if bigendian else "<"
    width = len(points) // height
    row_step = point_step * width + row_pad
    data = bytearray(row_step * height)
    for i, p in enumerate(points):
        row, col = divmod(i, width)
        base = row * row_step + col * point_step
        for value, offset in zip(p, offsets, strict=True):
            struct.pack_into(order + STRUCT[datatype], data, base + offset, value)
    fields = [NS(name=n, offset=o, datatype=datatype, count=1)
              for n, o in zip("xyz", offsets, strict=True)]
    if extra_field:
        fields.insert(1, NS(name="intensity", offset=point_step - 1, datatype=2, count=1))
    return NS(header=NS(stamp=NS(sec=1, nanosec=2), frame_id="lidar"), height=height,
              width=width, fields=fields, is_bigendian=bigendian, point_step=point_step,
              row_step=row_step, data=bytes(data), is_dense=False)


@pytest.mark.parametrize(("datatype", "bigendian", "step", "offsets"), [
    (7, False, 12, (0, 4, 8)),     # plain float32
    (7, True, 32, (16, 4, 24)),    # big-endian, padded, fields out of order
    (8, False, 40, (0, 8, 16)),    # float64, padded
    (8, True, 25, (1, 9, 17)),     # float64 big-endian at odd offsets
    (3, False, 7, (0, 2, 4)),      # int16
    (5, True, 13, (8, 0, 4)),      # int32 big-endian
    (1, False, 4, (0, 1, 2)),      # int8
    (6, False, 12, (0, 4, 8)),     # uint32
])
def test_layouts_decode_to_the_packed_points(datatype, bigendian, step, offsets):
    rng = np.random.default_rng(datatype + step)
    if datatype in (7, 8):
        points = rng.normal(size=(12, 3)).tolist()
    else:
        points = rng.integers(1, 100, size=(12, 3)).tolist()
    msg = packed_cloud(points, datatype, bigendian, step, offsets, height=3, row_pad=5)
    got, valid = cloud_points(msg)
    want = np.array(points, dtype=np.float32 if datatype == 7 else np.float64)
    assert valid.all()
    assert np.array_equal(got, want.astype(np.float64))


def test_no_return_points_and_organised_triangles():
    points = [[1, 0, 0], [1, 1, 0], [1, 2, 0],
              [2, 0, 1], [0, 0, 0], [2, 2, 1],
              [3, 0, 2], [3, 1, np.nan], [3, 2, np.inf]]
    msg = packed_cloud(points, 7, False, 16, (0, 4, 8), height=3)
    rotation = Rotation.from_euler("z", 0.5)
    pose = np.eye(4)
    pose[:3, :3] = rotation.as_matrix()
    pose[:3, 3] = (1.0, 2.0, 3.0)
    bundle = read_pointcloud2(msg, pose, "/points#0", max_range=50.0)
    kept = np.array([0, 1, 2, 3, 5, 6])  # the all-zero, NaN and inf points are no return
    p = np.array(points, dtype=float)[kept]
    assert np.allclose(bundle.ranges, np.linalg.norm(p, axis=1))
    assert np.allclose(bundle.origin + bundle.directions * bundle.ranges[:, None],
                       rotation.apply(p) + np.array([1.0, 2.0, 3.0]))
    # Cell triangles (a, b, c), (b, d, c) of the 3×3 grid; only (0, 1, 3) has no missing
    # point, and grid points 0, 1, 3 are rays 0, 1, 3.
    assert bundle.triangles.tolist() == [[0, 1, 3]]
    assert bundle.max_range == 50.0 and bundle.image_shape is None


def test_unorganised_cloud_gets_a_spherical_delaunay_triangulation():
    """Random directions in a cap: the triangles tile a disk and have empty circumcircles."""
    rng = np.random.default_rng(7)
    d = rng.normal(size=(200, 3)) * (0.3, 0.3, 0.0) + (0.0, 0.0, 1.0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    msg = packed_cloud((d * rng.uniform(1, 5, size=(200, 1))).tolist(), 8, False, 24,
                       (0, 8, 16), extra_field=False)
    bundle = read_pointcloud2(msg, np.eye(4), "/points#0")
    tri, u = bundle.triangles, bundle.directions
    assert np.allclose(u, d, atol=1e-12)
    assert set(tri.ravel()) == set(range(200))
    # Empty circumcircle on the sphere: no direction beyond a triangle's plane.
    a, b, c = u[tri[:, 0]], u[tri[:, 1]], u[tri[:, 2]]
    normal = np.cross(b - a, c - a)
    normal *= np.sign(np.sum(normal * a, axis=1))[:, None]
    beyond = (u @ normal.T) - np.sum(normal * a, axis=1)
    assert beyond.max() < 1e-9
    # A triangulated disk: each edge in one or two triangles, Euler characteristic 1.
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    assert set(uses) <= {1, 2}
    assert 200 - len(uses) + len(tri) == 1
    assert len(direction_triangles(d[:2])) == 0


def test_bad_layouts_are_unsupported():
    msg = packed_cloud([[1, 2, 3]], 7, False, 12, (0, 4, 8), extra_field=False)
    msg.fields = msg.fields[:2]
    with pytest.raises(UnsupportedMessage, match="missing"):
        read_pointcloud2(msg, np.eye(4), "/p#0")
    msg = packed_cloud([[1, 2, 3]], 7, False, 12, (0, 4, 8), extra_field=False)
    msg.data = msg.data[:-1]
    with pytest.raises(UnsupportedMessage, match=r"/p#0.*bytes"):
        read_pointcloud2(msg, np.eye(4), "/p#0")
    msg = packed_cloud([[1, 2, 3]], 7, False, 12, (0, 4, 8), extra_field=False)
    msg.fields[2].datatype = 9
    with pytest.raises(UnsupportedMessage, match="datatype 9"):
        read_pointcloud2(msg, np.eye(4), "/p#0")


def test_ouster_frames_of_the_ros1_log():
    """The real 64×2048 Ouster clouds: count returns independently from the raw bytes."""
    with open_log(REALDATA / "pointcloudset" / "test.mcap") as log:
        assert log.profile == "ros1"
        clouds = list(log.messages(["/os1_cloud_node/points"]))
    assert [m.index for m in clouds] == [0, 1]
    for m in clouds:
        msg = m.message
        assert (msg.height, msg.width, msg.point_step) == (64, 2048, 48)
        raw = np.frombuffer(msg.data, dtype=np.uint8).reshape(-1, 48)
        xyz = raw[:, :12].copy().view("<f4")
        expected = int(np.count_nonzero(np.any(xyz != 0, axis=1) & np.isfinite(xyz).all(1)))
        assert 40_000 < expected < 60_000
        bundle = read_pointcloud2(msg, np.eye(4), m.source)
        assert len(bundle.ranges) == expected
        assert np.isfinite(bundle.ranges).all() and bundle.ranges.min() > 0.3
        ranges = np.linalg.norm(xyz[np.any(xyz != 0, axis=1)].astype(float), axis=1)
        assert np.allclose(bundle.ranges, ranges, rtol=1e-12)
        assert len(bundle.triangles) > 0 and bundle.triangles.max() < expected
