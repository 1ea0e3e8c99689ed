"""Synthetic MCAP logs, read back independently (mcap + mcap_ros2 only) and checked on geometry."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import open3d as o3d
import pytest
import shapely
import trimesh
from PIL import Image
from shapely.geometry import shape
from synthetic_helpers import object3d, read_log, stamp_ns, world_from

from scan2cage.errors import InvalidInput
from scan2cage.synthetic import objects2d
from scan2cage.synthetic.logs import (
    LATENCY_NS,
    START_NS,
    Tabletop,
    flatten_record,
    write_color_log,
    write_depth_log,
    write_lidar3d_log,
    write_planar_log,
)
from scan2cage.synthetic.sensors import (
    RAYCAST_TOLERANCE_M,
    PinholeCamera,
    PlanarLidar,
    RangeNoise,
    SphericalLidar,
)
from scan2cage.synthetic.viewpoints import PoseNoise, look_at, ring_poses

NOISE = RangeNoise(sigma_m=0.001, bound_m=0.002, dropout_rate=0.02)
PLACEMENT = (0.3, -0.2, 0.7)
LIDAR = PlanarLidar(angle_increment=math.radians(0.5))
STAND = Tabletop(x=0.2, y=0.1, z=0.75, yaw=0.3)
CAMERA = PinholeCamera(width=96, height=72, fx=90.0, fy=90.0, cx=47.5, cy=35.5)
POSE_NOISE_2D = PoseNoise(0.004, math.radians(0.5), planar=True)


def planar_poses(count: int = 4) -> list[np.ndarray]:
    return ring_poses([PLACEMENT[0], PLACEMENT[1], 0.2], 0.45, count)


def tabletop_poses(count: int = 2) -> list[np.ndarray]:
    centre = [STAND.x, STAND.y, STAND.z + 0.05]
    return ring_poses(centre, 0.4, count, elevation_deg=35.0, start_deg=20.0)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic_logs")
    out = {
        "planar": write_planar_log(folder / "planar.mcap", objects2d.key(), planar_poses(),
                                   placement=PLACEMENT, lidar=LIDAR, noise=NOISE, seed=5),
        "planar_noisy": write_planar_log(folder / "planar_noisy.mcap", objects2d.key(),
                                         planar_poses(), placement=PLACEMENT, lidar=LIDAR,
                                         noise=NOISE, pose_noise=POSE_NOISE_2D, seed=5),
        "depth16": write_depth_log(folder / "depth16.mcap", object3d("mug"), tabletop_poses(),
                                   stand=STAND, camera=CAMERA, encoding="16UC1", noise=NOISE,
                                   seed=6),
        "depth32": write_depth_log(folder / "depth32.mcap", object3d("torus"), tabletop_poses(),
                                   stand=Tabletop(STAND.x, STAND.y, STAND.z, table=False),
                                   camera=CAMERA, encoding="32FC1", noise=NOISE,
                                   pose_noise=PoseNoise(0.003, math.radians(0.3)), seed=7),
        "lidar": write_lidar3d_log(folder / "lidar.mcap", object3d("l_bracket"),
                                   tabletop_poses(),
                                   stand=STAND, lidar=SphericalLidar(azimuth_count=60,
                                                                     elevation_count=40),
                                   noise=NOISE, seed=8),
        "colour": write_color_log(folder / "colour.mcap", object3d("dumbbell"),
                                  tabletop_poses(), stand=STAND, camera=CAMERA, seed=9),
    }
    return {k: (v, read_log(v.path)) for k, v in out.items()}


def test_planar_log_channels_and_schemas(logs):
    summary, log = logs["planar"]
    assert log.profile == "ros2"
    assert log.channels == {"/tf_static": ("tf2_msgs/msg/TFMessage", "cdr"),
                            "/tf": ("tf2_msgs/msg/TFMessage", "cdr"),
                            "/scan": ("sensor_msgs/msg/LaserScan", "cdr")}
    assert all("offered_qos_profiles" in m for m in log.channel_metadata.values())
    assert len(log.of("/scan")) == len(log.of("/tf")) == summary.frames == 4
    assert len(log.of("/tf_static")) == 1


def test_header_stamps_match_the_tf_and_log_times(logs):
    for key in ("planar", "depth16", "lidar", "colour"):
        _, log = logs[key]
        tf_stamps = [stamp_ns(m.transforms[0].header) for _, m in log.of("/tf")]
        assert tf_stamps == [START_NS + i * 100_000_000 for i in range(len(tf_stamps))]
        data_topics = [t for t in log.channels if t not in ("/tf", "/tf_static")]
        for topic in data_topics:
            stamps = [stamp_ns(m.header) for _, m in log.of(topic)]
            assert stamps == tf_stamps
            assert [t for t, _ in log.of(topic)] == [s + LATENCY_NS for s in stamps]


def test_planar_log_metadata_and_attachments(logs):
    _, log = logs["planar"]
    scene = log.metadata["scan2cage.scene"]
    assert set(scene) == {"fixed_frame", "roi", "dimension"}
    assert scene["fixed_frame"] == "world" and scene["dimension"] == "2"
    roi = [float(v) for v in scene["roi"].split(",")]
    truth_type, truth_data = log.attachments["ground_truth.geojson"]
    assert truth_type == "application/geo+json"
    truth = shape(json.loads(truth_data))
    expected = objects2d.key().placed(*PLACEMENT)
    assert truth.symmetric_difference(expected).area < 1e-12
    xmin, ymin, xmax, ymax = truth.bounds
    assert len(roi) == 4
    assert roi[0] <= xmin - 0.05 + 1e-4 and roi[2] >= xmax + 0.05 - 1e-4
    assert roi[1] <= ymin - 0.05 + 1e-4 and roi[3] >= ymax + 0.05 - 1e-4
    generation = log.generation()
    assert log.metadata["scan2cage.generation"] == flatten_record(generation)
    flat = log.metadata["scan2cage.generation"]
    for key in ("object.name", "seed", "range_noise.sigma_m", "range_noise.bound_m",
                "range_noise.dropout_rate", "views.count", "views.true_sensor_poses",
                "object.min_feature_radius_m", "object.min_wall_thickness_m",
                "object.params.fillet_radius", "pose_noise.translation_m",
                "pose_noise.rotation_rad", "sensor.angle_increment", "sensor.range_max",
                "placement.yaw", "assumptions.range_noise_bound_m"):
        assert key in flat, key
    assert flat["object.name"] == "key" and json.loads(flat["seed"]) == 5
    assert generation["assumptions"]["range_noise_bound_m"] == NOISE.bound_m + RAYCAST_TOLERANCE_M
    assert log.attachments["generation.json"][0] == "application/json"


def laser_points(log, topic="/scan"):
    """(returns in world, ranges, laser origin) for every scan, through the decoded TF."""
    out = []
    for _, scan in log.of(topic):
        pose = world_from(log, scan.header.frame_id, stamp_ns(scan.header))
        r = np.asarray(scan.ranges, dtype=float)
        angles = scan.angle_min + scan.angle_increment * np.arange(len(r))
        ok = np.isfinite(r) & (r >= scan.range_min) & (r < scan.range_max)
        local = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
        world = (pose[:3, :3] @ (r[ok, None] * local[ok]).T).T + pose[:3, 3]
        out.append((world, r, pose))
    return out


def test_planar_returns_lie_on_the_true_boundary(logs):
    _, log = logs["planar"]
    truth = shape(json.loads(log.attachments["ground_truth.geojson"][1]))
    bound = NOISE.bound_m + RAYCAST_TOLERANCE_M
    returns = 0
    for world, ranges, pose in laser_points(log):
        assert pose[2, 3] == pytest.approx(0.2)  # the scan plane height
        d = shapely.distance(truth.boundary, shapely.points(world[:, :2]))
        assert d.max() <= bound
        returns += len(world)
        assert np.isnan(ranges).any() or len(ranges) < 50  # dropouts are NaN
    assert returns > 100


def test_planar_pose_noise_is_within_the_declared_bounds(logs):
    _, log = logs["planar_noisy"]
    generation = log.generation()
    truth = shape(json.loads(log.attachments["ground_truth.geojson"][1]))
    t_max, a_max = POSE_NOISE_2D.translation_m, POSE_NOISE_2D.rotation_rad
    assert generation["assumptions"]["pose_error_translation_m"] == t_max
    worst_excess = 0.0
    for (world, ranges, pose), true in zip(laser_points(log), generation["views"]
                                           ["true_sensor_poses"], strict=True):
        true = np.asarray(true).reshape(4, 4)
        shift = np.linalg.norm(pose[:3, 3] - true[:3, 3])
        angle = math.acos(np.clip((np.trace(true[:3, :3].T @ pose[:3, :3]) - 1) / 2, -1, 1))
        assert shift <= t_max + 1e-9 and angle <= a_max + 1e-9
        r = ranges[np.isfinite(ranges)]
        d = shapely.distance(truth.boundary, shapely.points(world[:, :2]))
        bound = NOISE.bound_m + RAYCAST_TOLERANCE_M + t_max + a_max * r
        assert (d <= bound).all()
        worst_excess = max(worst_excess, float(d.max()) - NOISE.bound_m)
    assert worst_excess > 0  # the logged poses really are off


def depth_points(log):
    """World points of every depth image (16UC1 or 32FC1), via CameraInfo and the decoded TF."""
    infos = {stamp_ns(m.header): m for _, m in log.of("/camera/depth/camera_info")}
    out = []
    for _, image in log.of("/camera/depth/image_raw"):
        stamp = stamp_ns(image.header)
        k = np.asarray(infos[stamp].k).reshape(3, 3)
        dtype, scale = {"16UC1": ("<u2", 0.001), "32FC1": ("<f4", 1.0)}[image.encoding]
        z = np.frombuffer(bytes(image.data), dtype).reshape(image.height, image.width) * scale
        v, u = np.nonzero(np.isfinite(z) & (z > 0))
        rays = np.linalg.inv(k) @ np.vstack([u, v, np.ones_like(u)])
        local = rays * z[v, u]
        pose = world_from(log, image.header.frame_id, stamp)
        out.append(((pose[:3, :3] @ local).T + pose[:3, 3], np.linalg.norm(local, axis=0)))
    return out


def distances_to_mesh(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def truth_mesh(log) -> trimesh.Trimesh:
    media, data = log.attachments["ground_truth.ply"]
    assert media == "application/x-ply"
    return trimesh.load(io.BytesIO(data), file_type="ply")


def test_depth_16uc1_points_lie_on_the_object_or_the_table(logs):
    _, log = logs["depth16"]
    generation = log.generation()
    bound = generation["range_error_bound_m"]
    assert bound > NOISE.bound_m + 0.0005  # quantisation is declared
    mesh = truth_mesh(log)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(object3d("mug").mesh.volume, rel=1e-6)
    on_object = 0
    for world, _ in depth_points(log):
        d_object = distances_to_mesh(mesh, world)
        d_table = np.abs(world[:, 2] - STAND.z)
        assert (np.minimum(d_object, d_table) <= bound + 1e-6).all()
        on_object += int((d_object <= bound + 1e-6).sum())
    assert on_object > 200
    assert generation["support_plane_z_m"] == STAND.z
    roi = [float(v) for v in log.metadata["scan2cage.scene"]["roi"].split(",")]
    assert len(roi) == 6 and roi[2] < STAND.z < roi[5]
    assert all(lo <= b for lo, b in zip(roi[:3], mesh.bounds[0], strict=True))
    assert all(hi >= b for hi, b in zip(roi[3:], mesh.bounds[1], strict=True))


def test_depth_32fc1_with_pose_noise_keeps_rep118_codes_and_bounds(logs):
    _, log = logs["depth32"]
    generation = log.generation()
    mesh = truth_mesh(log)
    t_max, a_max = 0.003, math.radians(0.3)
    for world, ranges in depth_points(log):
        d = distances_to_mesh(mesh, world)
        assert (d <= generation["range_error_bound_m"] + t_max + a_max * ranges + 1e-6).all()
    _, image = log.of("/camera/depth/image_raw")[0]
    z = np.frombuffer(bytes(image.data), "<f4")
    assert np.isnan(z).any() and np.isposinf(z).any()  # dropouts NaN, misses +inf (no table)


def test_lidar3d_log_is_an_organised_cloud_on_the_surfaces(logs):
    _, log = logs["lidar"]
    assert log.channels["/lidar/points"] == ("sensor_msgs/msg/PointCloud2", "cdr")
    mesh = truth_mesh(log)
    bound = log.generation()["range_error_bound_m"]
    for _, cloud in log.of("/lidar/points"):
        assert (cloud.height, cloud.width, cloud.point_step, cloud.row_step) == (40, 60, 16, 960)
        assert [(f.name, f.offset, f.datatype) for f in cloud.fields] == [
            ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7)]
        assert not cloud.is_bigendian and not cloud.is_dense
        points = np.frombuffer(bytes(cloud.data), "<f4").reshape(40, 60, 4)[..., :3]
        valid = np.isfinite(points).all(axis=-1)
        assert 0 < valid.sum() < valid.size
        pose = world_from(log, cloud.header.frame_id, stamp_ns(cloud.header))
        world = points[valid].astype(float) @ pose[:3, :3].T + pose[:3, 3]
        d = np.minimum(distances_to_mesh(mesh, world), np.abs(world[:, 2] - STAND.z))
        assert (d <= bound + 1e-6).all()


def test_colour_log_has_images_camera_info_and_truth(logs):
    _, log = logs["colour"]
    assert log.channels["/camera/color/image_raw/compressed"][0] == \
        "sensor_msgs/msg/CompressedImage"
    assert log.channels["/camera/color/camera_info"][0] == "sensor_msgs/msg/CameraInfo"
    for _, msg in log.of("/camera/color/image_raw/compressed"):
        assert msg.format == "jpeg"
        image = np.asarray(Image.open(io.BytesIO(bytes(msg.data))))
        assert image.shape == (CAMERA.height, CAMERA.width, 3)
        assert image.std() > 20  # textured
    _, info = log.of("/camera/color/camera_info")[0]
    assert np.asarray(info.k).reshape(3, 3)[0, 0] == CAMERA.fx and info.distortion_model == \
        "plumb_bob"
    assert world_from(log, "camera_color_optical_frame", START_NS).shape == (4, 4)
    assert truth_mesh(log).is_watertight


def test_same_seed_gives_identical_bytes(tmp_path):
    key = objects2d.key()
    a, b, c = (tmp_path / f"{n}.mcap" for n in "abc")
    write_planar_log(a, key, planar_poses(2), placement=PLACEMENT, noise=NOISE,
                     pose_noise=POSE_NOISE_2D, seed=1)
    write_planar_log(b, key, planar_poses(2), placement=PLACEMENT, noise=NOISE,
                     pose_noise=POSE_NOISE_2D, seed=1)
    write_planar_log(c, key, planar_poses(2), placement=PLACEMENT, noise=NOISE,
                     pose_noise=POSE_NOISE_2D, seed=2)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    small = PinholeCamera(width=32, height=24, fx=30.0, fy=30.0, cx=15.5, cy=11.5)
    d, e = tmp_path / "d.mcap", tmp_path / "e.mcap"
    for path in (d, e):
        write_depth_log(path, object3d("torus"), tabletop_poses(1), stand=STAND, camera=small,
                        noise=NOISE, seed=3)
    assert d.read_bytes() == e.read_bytes()


def test_log_writers_reject_bad_input(tmp_path):
    key = objects2d.key()
    tilted = look_at([0.5, 0.0, 0.5], [0.0, 0.0, 0.0])
    with pytest.raises(InvalidInput, match="vertical"):
        write_planar_log(tmp_path / "a.mcap", key, [tilted])
    with pytest.raises(InvalidInput, match="planar pose noise"):
        write_planar_log(tmp_path / "b.mcap", key, planar_poses(1), pose_noise=PoseNoise(0.01))
    with pytest.raises(InvalidInput, match="at least one"):
        write_planar_log(tmp_path / "c.mcap", key, [])
    with pytest.raises(InvalidInput, match="encoding"):
        write_depth_log(tmp_path / "d.mcap", object3d("torus"), tabletop_poses(1),
                        encoding="mono8")
    with pytest.raises(InvalidInput, match="image format"):
        write_color_log(tmp_path / "e.mcap", object3d("torus"), tabletop_poses(1),
                        image_format="bmp")
    assert not list(tmp_path.iterdir())  # nothing half-written
