"""Multi-view bounds speed (issue 6): 24 views of 640×480 to bounds, per stage, on 2 cores.

Log: the bundled ``datasets/sample/mug_colour_ring24_table.mcap`` (24 textured
JPEG views 15° apart on a 0.35 m ring, 30° up, exact poses), or the same
scene rendered into a temporary file if the sample is missing (rendering is
not timed). For each view count (evenly spaced subsets) the table shows the
time of each stage — SIFT extraction, matching (with geometric
verification), triangulation with the TF poses held fixed, carving — the
registered views, the points reconstructed and used, the mean and largest
reprojection error and the unknown fraction of the ROI. Each view count runs
twice: sparse points only, and with the dense per-view depth maps
(:mod:`scan2cage.multiview.dense`; the ``dense`` column is its time, then its
median coverage per view and median ε). Target (issue 15): 24 views in under
60 s in total, unknown fraction ≤ 0.5 with dense depth.

    python3 benchmarks/bench_multiview.py [--views 8 16 24] [--fine] [--no-sparse-only]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from scan2cage.multiview.dense import DenseOptions
from scan2cage.multiview.pipeline import MultiviewOptions, multiview_bounds
from scan2cage.multiview.selection import ViewSelection
from scan2cage.multiview.sfm import SfmOptions
from scan2cage.perception.assumptions import SensorAssumptions

SAMPLE = (Path(__file__).resolve().parents[1] / "datasets" / "sample"
          / "mug_colour_ring24_table.mcap")
MUG = SensorAssumptions(range_noise=0.0, min_thickness=0.012, min_feature_radius=0.005,
                        voxel_size=0.002)  # the mug's declared wall and fillet radius


def _log(folder: Path) -> Path:
    if SAMPLE.exists():
        return SAMPLE
    import sys

    sys.path.insert(0, str(SAMPLE.parents[1]))
    from generate_sample import SAMPLES

    path = folder / SAMPLE.name
    t0 = time.perf_counter()
    SAMPLES[SAMPLE.name].write(path)
    print(f"rendered {path.name} in {time.perf_counter() - t0:.1f} s (not timed below)")
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, nargs="+", default=[8, 16, 24])
    parser.add_argument("--fine", action="store_true",
                        help="SIFT on the upsampled image (first_octave -1): more points, slower")
    parser.add_argument("--no-sparse-only", action="store_true",
                        help="skip the rows without dense depth")
    args = parser.parse_args()
    sfm = SfmOptions(first_octave=-1 if args.fine else 0, num_threads=2)
    header = (f"{'views':>5} {'extract':>8} {'match':>7} {'triang':>7} {'points':>7} "
              f"{'dense':>7} {'carve':>7} {'total':>7} {'reg':>4} {'pts':>6} {'used':>6} "
              f"{'reproj':>12} {'unknown':>8} {'cover':>6} {'ε p50':>7}  path")
    with tempfile.TemporaryDirectory() as tmp:
        log = _log(Path(tmp))
        print(f"log: {log.name}; SIFT first_octave {sfm.first_octave}, extraction on 1 thread, "
              "matching on 2; "
              f"voxel {MUG.voxel_size} m, ρ {MUG.min_feature_radius} m, t {MUG.min_thickness} m")
        print(header)
        print("-" * len(header))
        for n in args.views:
            for dense in ([DenseOptions()] if args.no_sparse_only else [None, DenseOptions()]):
                options = MultiviewOptions(selection=ViewSelection(max_views=n), sfm=sfm,
                                           dense=dense)
                t0, c0 = time.perf_counter(), time.process_time()
                bounds = multiview_bounds(log, assumptions=MUG, options=options)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                s, mv = bounds.stats, bounds.stats["multiview"]
                rec, t = mv["reconstruction"], s["timings_s"]
                reproj = rec["reprojection_error_px"]
                points_s = t["pose_check"] + t["point_errors"] + t["read_and_select"]
                d = mv["dense"]
                cover = f"{d['coverage']['median']:6.3f}" if d and d["coverage"] else f"{'-':>6}"
                eps = (f"{1000 * d['eps_m']['p50']:5.2f}mm" if d and d["eps_m"]
                       else f"{'-':>7}")
                print(f"{rec['views']:5d} {t['extraction']:8.2f} {t['matching']:7.2f} "
                      f"{t['triangulation']:7.2f} {points_s:7.2f} "
                      f"{t.get('dense_depth', 0.0):7.2f} {t['carving']:7.2f} "
                      f"{wall:7.2f} {rec['views_registered']:4d} {rec['points']:6d} "
                      f"{mv['points_used']:6d} {reproj['mean']:5.2f}/{reproj['max']:5.2f}px "
                      f"{s['unknown_fraction']:8.3f} {cover} {eps}  {rec['path']}")
                print(f"      CPU {cpu:.1f} s (wall/CPU {wall / cpu:.2f})" + (
                    "; dense CPU s: " + ", ".join(f"{k} {v:.2f}" for k, v in d["cpu_s"].items())
                    + f"; {d['pairs']} pairs, {d['pixels_kept']} pixels kept, dropped "
                    f"{sum(d['pixels_dropped'].values())}" if d else ""))
    print("times in seconds; 'points' = reading, pose check, ε and filters; "
          "reproj = mean/max reprojection error; cover = median dense coverage per view; "
          "the machine may be shared: compare CPU seconds and the wall/CPU ratio")


if __name__ == "__main__":
    main()
