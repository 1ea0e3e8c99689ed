"""Dense depth's error assumption (Δ) on other camera layouts of the sample mug's scene.

The per-pixel ε of dense depth rests on a stated assumption, ``disparity_error_px``
(Δ: a match that passed the checks is within Δ rectified pixels of the true one,
docs/design.md, 'Dense depth ε'). It is checked against the truth on synthetic scenes
only, and it depends on the layout: Δ = 1 px held on the stock 24-view ring but not on a
48-view ring. Before changing a dense-depth default, run this on every layout: a
setting is sound here only when the ``beyond ε`` column is 0 everywhere.

Layouts (the sample's textured mug on its table, 640×480 JPEG views, exact poses):
``stock`` the bundled log (24 views 15° apart on a 0.35 m ring, 30° up); ``ring48``
48 views 7.5° apart; ``twin12`` / ``twin16`` 12 / 16 views and a twin of each 3.5° on,
with view selection off so near-identical views pair too. Generated logs are kept in
``--work`` (rendering is not timed). Each row: the pixels kept, how many lie farther
from the true surface than their ε (count and share), the largest distance / ε, the
median ε, the median coverage per view, and the dense stage's time.

    python3 benchmarks/bench_dense_layouts.py [--layouts stock ring48 twin12 twin16]
        [--options '{}' '{"disparity_error_px": 2}' ...] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "tests"), str(REPO / "datasets")]

from generate_sample import STAND, _centre3d, _object3d  # noqa: E402
from multiview_helpers import Truth  # noqa: E402

from scan2cage.app.edge import quiet_library_logs  # noqa: E402
from scan2cage.ingest.loader import open_view_log  # noqa: E402
from scan2cage.multiview.dense import DenseOptions  # noqa: E402
from scan2cage.multiview.pipeline import MultiviewOptions, multiview_rays  # noqa: E402
from scan2cage.multiview.selection import ViewSelection  # noqa: E402
from scan2cage.perception.assumptions import SensorAssumptions  # noqa: E402
from scan2cage.synthetic.logs import write_color_log  # noqa: E402
from scan2cage.synthetic.viewpoints import ring_poses  # noqa: E402

SAMPLE = REPO / "datasets" / "sample" / "mug_colour_ring24_table.mcap"
VOXEL = 0.004  # run's default for this log
#: layout name: (views on the ring, a twin ring 3.5° on, view selection off)
LAYOUTS = {"ring48": (48, False), "twin12": (12, True), "twin16": (16, True)}
ALL_VIEWS = ViewSelection(min_baseline_m=0.0, min_angle_deg=0.0)


def layout_log(name: str, work: Path) -> Path:
    """The log of layout ``name``, rendered into ``work`` once (the stock one is bundled)."""
    if name == "stock":
        return SAMPLE
    count, twin = LAYOUTS[name]
    path = work / f"mug_{name}.mcap"
    if not path.exists():
        centre = _centre3d("mug")
        poses = ring_poses(centre, 0.35, count, 30.0)
        if twin:
            poses += ring_poses(centre, 0.35, count, 30.0, start_deg=3.5)
        write_color_log(path, _object3d("mug"), poses, stand=STAND, image_format="jpeg",
                        seed=11, views=name)
    return path


def measure(log: Path, selection: ViewSelection, dense: DenseOptions) -> dict[str, float]:
    """Dense depth of ``log`` with ``dense``, checked pixel by pixel against the truth."""
    with open_view_log(log) as src:
        truth = Truth(src.report.ground_truth)
    g = truth.generation["assumptions"]
    a = SensorAssumptions(range_noise=0.0, min_thickness=g["min_wall_thickness_m"],
                          min_feature_radius=g["min_feature_radius_m"], voxel_size=VOXEL)
    rays = multiview_rays(log, assumptions=a,
                          options=MultiviewOptions(selection=selection, dense=dense))
    points, eps = [], []
    for b in rays.dense.bundles:
        kept = np.isfinite(b.ranges)
        points.append(b.origin + b.ranges[kept, None] * b.directions[kept])
        eps.append(b.range_noise[kept])
    points, eps = np.concatenate(points), np.concatenate(eps)
    distance = truth.distance(points)
    ratio = distance / eps
    beyond = distance > eps + truth.tolerance
    report = rays.dense.report
    return {"kept": len(points), "beyond": int(beyond.sum()), "max_ratio": float(ratio.max()),
            "eps_mm": float(np.median(eps) * 1000), "coverage": report["coverage"]["median"],
            "seconds": report["timings_s"]["total"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", nargs="+", default=["stock", *LAYOUTS],
                        choices=["stock", *LAYOUTS])
    parser.add_argument("--options", nargs="+", default=["{}"],
                        help="DenseOptions overrides, one JSON object per variant")
    parser.add_argument("--work", type=Path, default=None,
                        help="folder for the rendered layouts (default: a temporary one)")
    args = parser.parse_args()
    quiet_library_logs()
    variants = [json.loads(text) for text in args.options]
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        print(f"{'layout':8s} {'kept':>8s} {'beyond ε':>9s} {'share':>9s} {'max d/ε':>8s} "
              f"{'ε p50':>8s} {'cov p50':>8s} {'time':>7s}  options")
        for name in args.layouts:
            log = layout_log(name, work)
            selection = ViewSelection() if name == "stock" else ALL_VIEWS
            for overrides in variants:
                row = measure(log, selection, DenseOptions(**overrides))
                print(f"{name:8s} {row['kept']:8d} {row['beyond']:9d} "
                      f"{row['beyond'] / max(row['kept'], 1):9.2e} {row['max_ratio']:8.2f} "
                      f"{row['eps_mm']:6.2f}mm {row['coverage']:8.3f} {row['seconds']:6.1f}s  "
                      f"{json.dumps(overrides)}", flush=True)


if __name__ == "__main__":
    main()
