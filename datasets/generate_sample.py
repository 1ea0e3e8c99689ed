"""Generate the bundled synthetic sample set ``datasets/sample/`` deterministically.

Every log is seeded, so a rerun writes the same messages, ground truth and
metadata (the bytes may differ with other library versions). Run from the
repository root:

    python datasets/generate_sample.py              # all logs into datasets/sample/
    python datasets/generate_sample.py --only key_ring8_posenoise.mcap --out /tmp/x

See ``datasets/README.md`` for what each file holds.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache, partial
from pathlib import Path

import numpy as np

from scan2cage.synthetic import objects2d, objects3d
from scan2cage.synthetic.logs import (
    NO_PLANAR_POSE_NOISE,
    LogSummary,
    Tabletop,
    write_color_log,
    write_depth_log,
    write_lidar3d_log,
    write_planar_log,
)
from scan2cage.synthetic.sensors import PinholeCamera, PlanarLidar, RangeNoise, SphericalLidar
from scan2cage.synthetic.viewpoints import PoseNoise, random_poses, ring_poses

SAMPLE_DIR = Path(__file__).resolve().parent / "sample"
SIZE_BUDGET_BYTES = 20 * 1024 * 1024

NOISE_2D = RangeNoise(sigma_m=0.001, bound_m=0.003, dropout_rate=0.01)
MEDIUM_NOISE_2D = RangeNoise(sigma_m=0.0007, bound_m=0.002, dropout_rate=0.01)
LOW_NOISE_2D = RangeNoise(sigma_m=0.0004, bound_m=0.001, dropout_rate=0.01)
FINE_NOISE_2D = RangeNoise(sigma_m=0.0002, bound_m=0.0006, dropout_rate=0.01)
FINE_LIDAR = PlanarLidar(angle_increment=math.radians(0.1))
NOISE_3D = RangeNoise(sigma_m=0.001, bound_m=0.003, dropout_rate=0.005)
SCAN_HEIGHT_M = 0.2  # planar lidar height above the floor
STAND = Tabletop(x=0.40, y=-0.10, z=0.75, yaw=0.5)  # tabletop placement of the 3D objects
SMALL_CAMERA = PinholeCamera(width=320, height=240, fx=262.5, fy=262.5, cx=159.5, cy=119.5)


@dataclass(frozen=True)
class Sample:
    """One bundled log: file name, one-line description, and how to write it."""

    name: str
    description: str
    write: Callable[[Path], LogSummary]


@cache
def _object3d(name: str) -> objects3d.Object3D:
    return objects3d.make_object3d(name)


def _centre3d(name: str) -> np.ndarray:
    """World centre of the placed object's bounding box (what the cameras look at)."""
    bounds = _object3d(name).placed(STAND.x, STAND.y, STAND.z, STAND.yaw).bounds
    return bounds.mean(axis=0)


def _planar(name: str, poses_of: Callable[[np.ndarray], list[np.ndarray]],
            placement: tuple[float, float, float], seed: int, views: str,
            pose_noise: PoseNoise = NO_PLANAR_POSE_NOISE, noise: RangeNoise = NOISE_2D,
            lidar: PlanarLidar | None = None) -> Callable[[Path], LogSummary]:
    def write(path: Path) -> LogSummary:
        centre = np.array([placement[0], placement[1], SCAN_HEIGHT_M])
        extra = {"lidar": lidar} if lidar is not None else {}
        return write_planar_log(path, objects2d.make_object2d(name), poses_of(centre),
                                placement=placement, noise=noise, pose_noise=pose_noise,
                                seed=seed, views=views, **extra)
    return write


def _ring(radius: float, count: int, elevation_deg: float = 0.0, start_deg: float = 0.0):
    return lambda centre: ring_poses(centre, radius, count, elevation_deg, start_deg)


def _random(seed: int, count: int, radius: tuple[float, float], jitter: float):
    return lambda centre: random_poses(centre, count, np.random.default_rng(seed), radius,
                                       aim_jitter_m=jitter)


def _samples() -> list[Sample]:
    mug_centre = partial(_centre3d, "mug")  # lazily: meshing takes seconds
    return [
        Sample("dumbbell_ring8.mcap", "2D dumbbell, LaserScan from 8 poses on a 0.5 m ring",
               _planar("dumbbell", _ring(0.5, 8), (0.30, 0.10, 0.4), 1, "ring(8, r=0.5 m)")),
        Sample("dumbbell_fine_ring12.mcap",
               "2D dumbbell, fine LaserScan (0.1°, noise ≤ 0.6 mm) from 12 poses on a 0.3 m "
               "ring: dense and precise enough for P⁻ to close around the neck",
               _planar("dumbbell", _ring(0.3, 12), (0.30, 0.10, 0.4), 12, "ring(12, r=0.3 m)",
                       noise=FINE_NOISE_2D, lidar=FINE_LIDAR)),
        Sample("key_fine_ring12.mcap",
               "2D key with a ring hole, fine LaserScan (0.1°, noise ≤ 0.6 mm) from 12 poses on a "
               "0.3 m ring: P⁻ closes around the hole, which caging fills",
               _planar("key", _ring(0.3, 12), (0.30, 0.10, 0.4), 1, "ring(12, r=0.3 m)",
                       noise=FINE_NOISE_2D, lidar=FINE_LIDAR)),
        Sample("star_fine_ring12.mcap",
               "2D five-point star, fine LaserScan (0.1°, noise ≤ 0.6 mm) from 12 poses on a "
               "0.3 m ring",
               _planar("star", _ring(0.3, 12), (0.30, 0.10, 0.4), 14, "ring(12, r=0.3 m)",
                       noise=FINE_NOISE_2D, lidar=FINE_LIDAR)),
        Sample("u_shape_ring12.mcap", "2D U shape, LaserScan (noise ≤ 1 mm) from 12 poses on a "
               "0.45 m ring",
               _planar("u_shape", _ring(0.45, 12, start_deg=15), (0.0, 0.0, 0.3), 2,
                       "ring(12, r=0.45 m)", noise=LOW_NOISE_2D)),
        Sample("gear_random16.mcap", "2D gear, LaserScan (noise ≤ 1 mm) from 16 random poses "
               "(0.35-0.7 m)",
               _planar("gear", _random(30, 16, (0.35, 0.7), 0.03), (-0.2, 0.4, 0.0), 3,
                       "random(16, r=0.35-0.7 m, aim jitter 3 cm, seed 30)",
                       noise=LOW_NOISE_2D)),
        Sample("key_ring8_posenoise.mcap",
               "2D key (with a ring hole), 8 poses, logged TF off by ≤ 5 mm / 0.5°",
               _planar("key", _ring(0.4, 8), (0.1, -0.1, 1.0), 4, "ring(8, r=0.4 m)",
                       PoseNoise(0.005, math.radians(0.5), planar=True))),
        Sample("star_ring6.mcap", "2D five-point star, LaserScan (noise ≤ 2 mm) from 6 poses on "
               "a 0.5 m ring",
               _planar("star", _ring(0.5, 6), (0.0, 0.0, 0.0), 5, "ring(6, r=0.5 m)",
                       noise=MEDIUM_NOISE_2D)),
        Sample("peanut_ring8.mcap",
               "2D peanut (heads 24 and 28 cm across, a 7 cm neck), LaserScan (noise ≤ 3 mm) "
               "from 8 poses on a 1 m ring: P⁻ is specks, the surface barriers close C⁻",
               _planar("peanut", _ring(1.0, 8), (0.0, 0.0, 0.0), 7, "ring(8, r=1 m)")),
        Sample("l_shape_random10.mcap", "2D L shape, LaserScan from 10 random poses (0.3-0.6 m)",
               _planar("l_shape", _random(60, 10, (0.3, 0.6), 0.0), (0.5, 0.5, -0.7), 6,
                       "random(10, r=0.3-0.6 m, seed 60)")),
        Sample("mug_depth16_ring6_table.mcap",
               "3D mug on a table, 640×480 16UC1 depth from 6 poses (ring 0.5 m, 35° up)",
               lambda path: write_depth_log(
                   path, _object3d("mug"), ring_poses(mug_centre(), 0.5, 6, 35.0), stand=STAND,
                   encoding="16UC1", noise=NOISE_3D, seed=7, views="ring(6, r=0.5 m, 35°)")),
        Sample("dumbbell_depth32_ring8_table.mcap",
               "3D dumbbell lying on a table, 320×240 32FC1 depth from 8 poses (ring 0.45 m, "
               "35° up): no 3D cage, caged in the slab through its neck (the table seen beside "
               "the neck carves it)",
               lambda path: write_depth_log(
                   path, _object3d("dumbbell"), ring_poses(_centre3d("dumbbell"), 0.45, 8, 35.0),
                   stand=STAND, camera=SMALL_CAMERA, encoding="32FC1", noise=NOISE_3D, seed=8,
                   views="ring(8, r=0.45 m, 35°)")),
        Sample("torus_lidar3d_ring4_table.mcap",
               "3D torus on a table, organised PointCloud2 (120×240) from 4 poses (0.6 m, 40° up)",
               lambda path: write_lidar3d_log(
                   path, _object3d("torus"), ring_poses(_centre3d("torus"), 0.6, 4, 40.0),
                   stand=STAND, lidar=SphericalLidar(), noise=NOISE_3D, seed=9,
                   views="ring(4, r=0.6 m, 40°)")),
        Sample("l_bracket_depth16_random5_posenoise.mcap",
               "3D L-bracket on a table, 320×240 16UC1 depth from 5 random poses, TF off by "
               "≤ 3 mm / 0.5°",
               lambda path: write_depth_log(
                   path, _object3d("l_bracket"),
                   random_poses(_centre3d("l_bracket"), 5, np.random.default_rng(100),
                                (0.35, 0.55), (20.0, 60.0)),
                   stand=STAND, camera=SMALL_CAMERA, encoding="16UC1", noise=NOISE_3D,
                   pose_noise=PoseNoise(0.003, math.radians(0.5)), seed=10,
                   views="random(5, r=0.35-0.55 m, elevation 20-60°, seed 100)")),
        Sample("mug_colour_ring24_table.mcap",
               "3D mug on a table, 24 textured 640×480 JPEG views 15° apart (0.35 m, 30° up)",
               lambda path: write_color_log(
                   path, _object3d("mug"), ring_poses(mug_centre(), 0.35, 24, 30.0), stand=STAND,
                   image_format="jpeg", seed=11, views="ring(24, r=0.35 m, 30°)")),
    ]


SAMPLES: dict[str, Sample] = {s.name: s for s in _samples()}


def generate(out_dir: Path = SAMPLE_DIR, only: list[str] | None = None) -> list[LogSummary]:
    """Write the sample logs (all, or the ``only`` names) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    names = only or list(SAMPLES)
    unknown = sorted(set(names) - set(SAMPLES))
    if unknown:
        raise SystemExit(f"unknown sample(s) {unknown}; known: {sorted(SAMPLES)}")
    summaries = []
    for name in names:
        start = time.perf_counter()
        summary = SAMPLES[name].write(out_dir / name)
        size = summary.path.stat().st_size
        print(f"{name:45s} {summary.frames:3d} frames {size / 1e6:7.2f} MB "
              f"{time.perf_counter() - start:6.1f} s")
        summaries.append(summary)
    total = sum(p.stat().st_size for p in out_dir.glob("*.mcap"))
    print(f"total {total / 1e6:.2f} MB in {out_dir}")
    if only is None and total > SIZE_BUDGET_BYTES:
        raise SystemExit(f"sample set is {total} bytes, over the {SIZE_BUDGET_BYTES} budget")
    return summaries


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=SAMPLE_DIR, help="output folder")
    parser.add_argument("--only", nargs="+", help="file names to (re)generate")
    args = parser.parse_args()
    generate(args.out, args.only)


if __name__ == "__main__":
    main()
