"""Dense per-view depth from posed colour views (CPU): rectified pairs, SGBM, a per-pixel ε.

Steps, for the views registered in a :class:`~scan2cage.multiview.sfm.SparseModel`:

1. *Pairs*: each view takes its ``neighbours`` best partners among the views
   whose triangulation angle at the view's sparse points lies in
   [``min_angle_deg``, ``max_angle_deg``] and which see at least
   ``min_overlap`` of those points (the sparse tracks say which view sees
   what); best = angle nearest ``target_angle_deg``. A pair serves both views.
2. *Rectification* with the known relative pose (``cv2.stereoRectify``'s rotations on
   the CameraInfo intrinsics and distortion) of copies of the images scaled to the
   longest side ``max_side``; each rectified image gets its own principal point along
   the baseline and its own size, so that it holds what its view sees of the region
   (converging wide-baseline views fall off images whose principal points are aligned),
   and a focal length below the grid's where the region's disparities would need more
   than ``max_disparities`` (coarser pixels: a larger ε, step 5). Vertical baselines are
   transposed and right-to-left ones mirrored so that ``cv2.StereoSGBM`` always sees a
   left and a right image.
3. *Matching*: SGBM both ways over the disparities of the region of interest
   (narrowed to the depths of the sparse points either view sees there ± ``depth_margin``);
   a pixel is kept when the two disparity maps agree within
   ``lr_tolerance_px`` (left-right check), its window has texture
   (grey-level deviation ≥ ``min_texture``) and every pixel within ``rim_px``
   passed these checks too.
4. *Depth on the view's own grid*: each pixel of the view's virtual pinhole
   grid (:func:`~scan2cage.multiview.rays.virtual_pinhole`) maps into the
   rectified image by a homography; the four rectified pixels around it must
   all be kept, and its disparity is the midpoint of their lowest and highest.
   The point X̂ lies exactly on the grid pixel's ray (no snapping, no lateral error).
5. *ε per pixel*, exactly as for a sparse point
   (:func:`~scan2cage.multiview.uncertainty.pair_bounds`): the stated
   assumptions are that a checked match is within Δ = ``disparity_error_px`` of the
   true disparity at its rectified pixel (with ``window_bound``: the true disparity is
   within Δ of some checked disparity in the pixel's SGBM window, whose lowest and highest
   then stand for the pixel's) and that the true disparity inside the cell of
   four pixels lies between its values at the corners; so the true match is within
   Δ + (spread of the four)/2 rectified pixels of the midpoint, i.e. within that many
   times 1/f (f: rectified focal length, the largest angle per pixel of a pinhole) of
   the partner's ray to X̂; the reference ray is the pixel's own; both poses are within
   e_t, e_r. So the baseline (through the ray angle), the depth and the pose error all
   enter. Derivation: docs/design.md, 'Dense depth ε'.
6. *Fusion*: a pixel survives when at least ``min_pairs`` pairs measured it and
   their intervals [r − ε, r + ε] share a point; assuming at most one of them is
   wrong, it gets [second-largest lower end, second-smallest upper end] (with two
   pairs: their hull). Pixels whose ε exceeds the cap
   are dropped and counted, and so are pixels on the rim of a depth region
   (a neighbour missing) or whose surface, from the fused map, is seen more
   obliquely than ``max_incidence_deg``: block matching of a foreshortened
   surface was seen ~5 px off after both checks, and rim pixels ε off.

The result is one image-organised :class:`~scan2cage.ingest.records.RayBundle`
per view with ``range_noise`` per ray, which the 3D carver takes like a depth
camera's frame. What the model cannot see is a wrong match that passes both
checks in two pairs of one pixel; textureless regions mostly fail the checks (SGBM's
uniqueness ratio) and are counted as uncovered, never filled in.

Example (the pair ranking on a ring of 8 views 45° apart, looking at the origin):
    >>> centres = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.radians(np.arange(0, 360, 45))])
    >>> angle = _angles_at(centres[0], centres, np.zeros((1, 3)))
    >>> np.degrees(angle).round(1).tolist()
    [0.0, 45.0, 90.0, 135.0, 180.0, 135.0, 90.0, 45.0]
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.ingest.camera import CameraModel
from scan2cage.ingest.records import RayBundle
from scan2cage.multiview.rays import virtual_pinhole
from scan2cage.multiview.sfm import SparseModel
from scan2cage.multiview.uncertainty import pair_bounds

__all__ = ["DenseDepth", "DenseOptions", "dense_assumptions", "dense_depth", "grid_triangles"]

_DISTORTIONS = ("plumb_bob", "rational_polynomial", "", "none")
_BOX_STEP_PX = 8  # lattice step of the rays that bound a view's window (:func:`_seen_box`)
#: rays further than this from a pair's rectified axis are not matched: the rectified image
#: would grow as tan of it (a forward-moving pair's epipole lies inside its images)
_MAX_RECTIFIED_DEG = 70.0


@dataclass(frozen=True)
class DenseOptions:
    """Pair choice, matching and error-model settings of the dense path (pixels, degrees)."""

    #: partners each view picks (a pair serves both of its views); more pairs measure more
    #: pixels twice and, with at most one wrong, narrow the fused interval: on the sample mug
    #: 8 gave an unknown fraction of 0.41 (4: 0.50)
    neighbours: int = 8
    #: triangulation angle at the view's sparse points; two partners of a view closer than
    #: this to each other count as one pair in the fusion (``_partner_groups``)
    min_angle_deg: float = 5.0
    max_angle_deg: float = 45.0
    #: wider: smaller ε, but SGBM matches less of a curved surface, and false matches grow: on
    #: the 24-view sample mug, 30° without ``rim_px`` and the all-pairs-agree rule left 5 of
    #: 370,000 kept pixels 1.1–1.6 ε off the surface; with them none of 306,000 (unknown
    #: fraction 0.55; 22° before them: 0.58)
    target_angle_deg: float = 30.0
    min_overlap: float = 0.2  # fraction of the view's sparse points the partner sees too
    max_side: int = 640  # images are matched at this longest side at most
    #: longest side of each view's output ray grid (pixels sample the full-resolution
    #: disparities, so a coarser grid loses coverage detail, not accuracy)
    grid_side: int = 320
    block_size: int = 5  # SGBM window
    uniqueness_ratio: int = 20  # SGBM: best cost this % below the second best
    #: pixels whose grey levels vary less than this (standard deviation over the SGBM
    #: window) are not matched: SGBM's smoothing fills flat regions with guesses
    min_texture: float = 4.0
    max_disparities: int = 256  # widest disparity search per pair
    #: the search covers the depths of the sparse points in the region either view sees, each
    #: way widened by this factor (all of the region when they are fewer than 10)
    depth_margin: float = 0.3
    lr_tolerance_px: float = 1.0  # left-right check
    #: a rectified pixel is kept only when every pixel within this many of it passed the
    #: checks too: on the sample mug, SGBM's fronto-parallel bias on steep surfaces left flat
    #: patches 2–3 ε in front of the surface, agreeing in two pairs, at the edge of regions
    #: that failed the checks (and a 1-pixel margin removed every one of them)
    rim_px: int = 1
    #: the assumption the per-pixel ε rests on: a match that passed the checks is within
    #: this many rectified pixels of the true one. 1 px held on the sample mug but not on
    #: other layouts of the same scene (48 views 7.5° apart: 15 kept pixels up to 5.46 ε
    #: off; 2 px: 1 at 1.06 ε; a ring with a twin 3.5° on: 2 up to 1.39 ε); 3 px held on
    #: all four (largest 0.70 ε): docs/design.md, 'Dense depth ε'
    disparity_error_px: float = 3.0
    #: pairs whose depth intervals must share a point for a pixel to be kept (≥ 2: the fused
    #: interval assumes at most one of them wrong)
    min_pairs: int = 2
    #: pixels whose surface (from the fused depth map: the cross product of the central
    #: differences) is seen more obliquely than this are dropped: block matching of a
    #: foreshortened surface is biased beyond ``disparity_error_px`` (seen: ~5 px on a table
    #: at a grazing angle, passing both checks), and so are pixels on the rim of a depth
    #: region (a neighbour missing: no surface to judge; seen: rim pixels ε off)
    max_incidence_deg: float = 85.0
    #: widen each checked disparity to the range of the checked disparities in its SGBM
    #: window (assumption A1w instead of A1: block matching may return the disparity of any
    #: point its window shows; docs/design.md, 'Dense depth ε'). Needed for blocks above 5: on
    #: the sample mug, blocks of 9 with min_texture 2 left 21 kept pixels up to 1.39 ε off
    #: without it and none with it (largest 0.89 ε), at about twice the ε. On a 48-view ring
    #: those settings need Δ = 4 px (at 3: 1 pixel 1.57 ε off; benchmarks/bench_dense_layouts.py,
    #: docs/design.md, 'Dense depth ε')
    window_bound: bool = False
    num_threads: int | None = None  # pairs matched at once; None: every CPU

    def __post_init__(self) -> None:
        if not (self.neighbours >= 1 and self.min_pairs >= 2 and self.max_side >= 32
                and self.grid_side >= 16 and self.block_size >= 1 and self.block_size % 2 == 1
                and 16 <= self.max_disparities and 0 <= self.uniqueness_ratio <= 100
                and self.rim_px >= 0
                and self.min_texture >= 0):
            raise InvalidInput(f"dense options: need neighbours ≥ 1, min_pairs ≥ 2, max_side ≥ "
                               f"32, an odd block_size, max_disparities ≥ 16, a uniqueness "
                               f"ratio in [0, 100], min_texture ≥ 0 and rim_px ≥ 0, got {self}")
        if not 0 < self.max_incidence_deg <= 90:
            raise InvalidInput(f"dense option max_incidence_deg must be in (0, 90], got "
                               f"{self.max_incidence_deg!r}")
        if not 0 < self.min_angle_deg < self.max_angle_deg < 180:
            raise InvalidInput(f"dense options: need 0 < min_angle_deg < max_angle_deg < 180, "
                               f"got {self.min_angle_deg}, {self.max_angle_deg}")
        for name in ("lr_tolerance_px", "disparity_error_px", "depth_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"dense option {name} must be finite and > 0, got {value!r}")
        if self.num_threads is not None and self.num_threads < 1:
            raise InvalidInput(f"dense option num_threads must be ≥ 1, got {self.num_threads}")

    def to_dict(self) -> dict[str, Any]:
        """The settings, JSON-ready."""
        return asdict(self)


@dataclass(frozen=True)
class DenseDepth:
    """Per-view depth maps as ray bundles, with what was kept and dropped."""

    bundles: list[RayBundle]
    eps: np.ndarray  # ε of every kept pixel, all views
    report: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Side:
    """One view of a rectified pair: its grid and what the pair measured on it."""

    view: int
    partner: int  # the pair's other view
    grid: CameraModel
    range_: np.ndarray  # (H·W,) NaN: nothing measured
    eps: np.ndarray


def dense_assumptions(options: DenseOptions) -> list[str]:
    """The assumptions every dense pixel's ε rests on, as the report states them (module
    docstring, steps 5 and 6; docs/design.md, 'Dense depth ε')."""
    where = ("of a checked disparity in its SGBM window" if options.window_bound
             else "of the true disparity at its rectified pixel")
    return [f"a match that passed the checks is within {options.disparity_error_px:g} px "
            + where,
            "inside a cell of four rectified pixels the true disparity lies between its "
            "values at the corners",
            f"of the ≥ {options.min_pairs} pairs that measured a pixel, at most one breaks "
            f"the {options.disparity_error_px:g} px bound"]

def dense_depth(model: SparseModel, roi: tuple[float, ...], options: DenseOptions,
                pose_error_m: float, pose_error_rad: float, max_eps_m: float,
                see_through_fraction: float = 0.25, reach_m: float = 0.0) -> DenseDepth:
    """Dense depth of every registered view of ``model`` (module docstring), as ray bundles.

    ``pose_error_m``/``_rad`` bound the poses' error (as for the sparse ε);
    pixels with ε above ``max_eps_m`` are dropped and counted, and so are points
    another view sees through (its free segment passes within
    ``see_through_fraction``·ε of the point and reaches more than the two ε
    beyond it, as :mod:`~scan2cage.multiview.visibility` does for sparse
    points: the signature of SGBM's edge fattening at depth discontinuities).
    Views that find no partner, and pairs that cannot be rectified, are counted skips.
    Only the pixels whose rays meet ``roi`` grown by ``reach_m`` are matched (the carver's
    reach around the region: nothing else can be carved).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    pairs, skipped = _pairs(model, options)
    t_pairs = time.process_time() - c0
    views = sorted({v for pair in pairs for v in pair})
    grids = {v: _grid(model.views[v].camera, options.max_side) for v in views}
    outputs = {v: virtual_pinhole(model.views[v].camera, options.grid_side) for v in views}
    skips: dict[str, int] = {}
    for reason in skipped.values():
        skips[reason] = skips.get(reason, 0) + 1

    crop = (*(np.asarray(roi[:3]) - reach_m), *(np.asarray(roi[3:]) + reach_m))

    clocks: list[dict[str, float]] = []

    def run(pair):
        clock: dict[str, float] = {}
        clocks.append(clock)
        return _match_pair(model, pair, grids, outputs, roi, crop, options, pose_error_m,
                           pose_error_rad, clock)

    threads = options.num_threads or os.cpu_count() or 1
    cv2.setNumThreads(1)  # parallel over pairs instead; keeps runs reproducible
    if threads > 1 and len(pairs) > 1:
        with ThreadPoolExecutor(threads) as pool:
            results = list(pool.map(run, pairs))
    else:
        results = [run(p) for p in pairs]
    t_match = time.perf_counter() - t0
    c1 = time.process_time()
    sides: dict[int, list[_Side]] = {v: [] for v in views}
    for result in results:
        if isinstance(result, str):
            skips[result] = skips.get(result, 0) + 1
            continue
        for side in result:
            sides[side.view].append(side)
    bundles, all_eps, per_view = [], [], []
    dropped = {"fewer than min_pairs agreeing pairs": 0, "ε above the cap": 0,
               "on a depth region's rim or seen at a grazing angle": 0}
    fused: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for v in views:
        grid = outputs[v]
        entry = {"view": model.views[v].source, "pairs": len(sides[v]), "pixels": 0,
                 "coverage": 0.0}
        per_view.append(entry)
        if len(sides[v]) < options.min_pairs:
            continue
        groups = _partner_groups(model, v, [s.partner for s in sides[v]], options.min_angle_deg)
        r, eps, disagree = _fuse(np.stack([s.range_ for s in sides[v]]),
                                 np.stack([s.eps for s in sides[v]]), options.min_pairs,
                                 groups)
        dropped["fewer than min_pairs agreeing pairs"] += disagree
        over = np.isfinite(r) & (eps > max_eps_m)
        dropped["ε above the cap"] += int(over.sum())
        r[over], eps[over] = np.nan, np.nan
        oblique = np.isfinite(r) & ~_faces_the_camera(r, grid, options.max_incidence_deg)
        dropped["on a depth region's rim or seen at a grazing angle"] += int(oblique.sum())
        r[oblique], eps[oblique] = np.nan, np.nan
        fused[v] = (r, eps)
    c2 = time.process_time()
    dropped["seen through by another view"] = _drop_seen_through(model, outputs, fused,
                                                                 see_through_fraction)
    c3 = time.process_time()
    for entry, v in zip(per_view, views, strict=True):
        if v not in fused:
            continue
        grid, (r, eps) = outputs[v], fused[v]
        kept = np.isfinite(r)
        entry["pixels"] = int(kept.sum())
        entry["coverage"] = float(kept.mean())
        if not kept.any():
            continue
        pose = model.poses[v]
        directions = _rotate(_grid_rays(grid), pose[:3, :3])
        bundles.append(RayBundle(
            stamp_ns=model.views[v].stamp_ns, source=model.views[v].source,
            origin=pose[:3, 3].copy(), directions=directions, ranges=r,
            triangles=grid_triangles(kept.reshape(grid.height, grid.width)),
            max_range=float(np.nanmax(r + eps)), image_shape=(grid.height, grid.width),
            range_noise=eps))
        all_eps.append(eps[kept])
    eps_all = np.concatenate(all_eps) if all_eps else np.zeros(0)
    coverage = [e["coverage"] for e in per_view]
    report = {
        "options": options.to_dict(), "assumptions": dense_assumptions(options),
        "max_eps_m": max_eps_m,
        "pairs": len(pairs), "pairs_matched": sum(not isinstance(x, str) for x in results),
        "skipped": skips, "pixels_kept": len(eps_all), "pixels_dropped": dropped,
        "views": per_view,
        "coverage": ({"min": min(coverage), "median": float(np.median(coverage)),
                      "max": max(coverage)} if coverage else {}),
        "eps_m": ({f"p{q}": float(np.percentile(eps_all, q)) for q in (10, 50, 90)}
                  | {"max": float(eps_all.max())}) if len(eps_all) else {},
        "timings_s": {"matching": t_match, "total": time.perf_counter() - t0},
        # CPU seconds per step, summed over the threads (the machine may be shared)
        "cpu_s": {"pairs": t_pairs,
                  **{k: sum(c.get(k, 0.0) for c in clocks)
                     for k in ("rectify", "sgbm", "checks", "grid")},
                  "fusion": c2 - c1, "see_through": c3 - c2,
                  "bundles": time.process_time() - c3,
                  "total": time.process_time() - c0},
    }
    return DenseDepth(bundles, eps_all, report)


def _drop_seen_through(model: SparseModel, grids: dict[int, CameraModel],
                       fused: dict[int, tuple[np.ndarray, np.ndarray]], fraction: float) -> int:
    """Remove (in place) the points of ``fused`` some other view's free segment passes through:
    within ``fraction``·ε laterally and reaching beyond the point by more than both ε. Only
    removes information, so it can never make a bound unsound. Returns how many went."""
    points = {}
    for v, (r, eps) in fused.items():
        kept = np.flatnonzero(np.isfinite(r))
        pose = model.poses[v]
        u = _rotate(_grid_rays(grids[v])[kept], pose[:3, :3])
        points[v] = (kept, pose[:3, 3] + r[kept, None] * u, eps[kept])
    flagged = {v: np.zeros(len(p[0]), dtype=bool) for v, p in points.items()}
    for w, (r_w, eps_w) in fused.items():
        grid, pose = grids[w], model.poses[w]
        rays_w = _grid_rays(grid)
        inv = np.linalg.inv(pose)
        for v, (_, x, eps) in points.items():
            if v == w or not len(x):
                continue
            local = _rotate(x, inv[:3, :3]) + inv[:3, 3]
            with np.errstate(divide="ignore", invalid="ignore"):
                col = np.round(grid.k[0, 0] * local[:, 0] / local[:, 2] + grid.k[0, 1]
                               * local[:, 1] / local[:, 2] + grid.k[0, 2])
                row = np.round(grid.k[1, 1] * local[:, 1] / local[:, 2] + grid.k[1, 2])
            ok = ((local[:, 2] > 0) & (col >= 0) & (col < grid.width) & (row >= 0)
                  & (row < grid.height))
            sel = np.flatnonzero(ok)
            pix = (row[sel] * grid.width + col[sel]).astype(np.int64)
            free = r_w[pix] - eps_w[pix]  # NaN where w measured nothing
            along = np.einsum("ij,ij->i", local[sel], rays_w[pix])
            perp = np.linalg.norm(local[sel] - along[:, None] * rays_w[pix], axis=1)
            with np.errstate(invalid="ignore"):
                through = (perp <= fraction * eps[sel]) & (along + eps[sel] < free)
            flagged[v][sel[through]] = True
    for v, (kept, _, _) in points.items():
        r, eps = fused[v]
        r[kept[flagged[v]]] = np.nan
        eps[kept[flagged[v]]] = np.nan
    return int(sum(f.sum() for f in flagged.values()))


def _faces_the_camera(ranges: np.ndarray, grid: CameraModel, max_incidence_deg: float
                      ) -> np.ndarray:
    """Pixels of the depth map whose four neighbours have depth and whose surface normal
    (cross product of the central differences) is within ``max_incidence_deg`` of the ray.

    >>> grid = CameraModel(8, 8, np.array([[80.0, 0, 3.5], [0, 80.0, 3.5], [0, 0, 1]]), "none")
    >>> d = grid.pixel_rays().reshape(-1, 3)
    >>> int(_faces_the_camera(1 / d[:, 2], grid, 80).sum())  # z = 1: all but the rim, 6 × 6
    36
    >>> bool(_faces_the_camera(1 / (d[:, 2] - 10 * d[:, 0]), grid, 80).any())  # z = 1 + 10 x
    False
    """
    h, w = grid.height, grid.width
    rays = _grid_rays(grid).reshape(h, w, 3)
    p = ranges.reshape(h, w)[..., None] * rays
    dx = np.full((h, w, 3), np.nan)
    dy = np.full((h, w, 3), np.nan)
    dx[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dy[1:-1] = p[2:] - p[:-2]
    normal = np.cross(dx, dy)
    with np.errstate(invalid="ignore"):
        cos = np.abs((normal * rays).sum(axis=-1)) / np.linalg.norm(normal, axis=-1)
        return (cos >= math.cos(math.radians(max_incidence_deg))).ravel()


def grid_triangles(kept: np.ndarray) -> np.ndarray:
    """(t, 3) flat indices of the two triangles of each 2×2 grid cell whose three pixels are kept.

    >>> grid_triangles(np.array([[True, True], [True, False]])).tolist()
    [[0, 1, 2]]
    """
    h, w = kept.shape
    idx = np.arange(h * w).reshape(h, w)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    flat = kept.ravel()
    out = []
    for tri in ((a, b, c), (b, d, c)):
        t = np.stack([x.ravel() for x in tri], axis=1)
        out.append(t[flat[t].all(axis=1)])
    return np.concatenate(out).astype(np.int64)


def _grid(camera: CameraModel, max_side: int) -> CameraModel:
    """The view's camera scaled to ≤ ``max_side`` px, distortion kept (normalised coordinates)."""
    return replace(virtual_pinhole(camera, max_side), distortion_model=camera.distortion_model,
                   d=camera.d)


def _rotate(v: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(n, 3) vectors ``v`` rotated by ``r`` (column by column: faster than matmul here)."""
    return v[:, :1] * r[:, 0] + v[:, 1:2] * r[:, 1] + v[:, 2:] * r[:, 2]


def _grid_rays(grid: CameraModel) -> np.ndarray:
    """(H·W, 3) unit rays of the undistorted pinhole ``grid`` (the bundle's rays), optical frame."""
    return grid.pixel_rays().reshape(-1, 3)


def _angles_at(centre: np.ndarray, centres: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Median angle (radians) at ``points`` between the rays to ``centre`` and to each centre."""
    a = points - centre
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = points[None] - centres[:, None]
    b /= np.linalg.norm(b, axis=2, keepdims=True)
    return np.median(np.arccos(np.clip(np.einsum("pi,vpi->vp", a, b), -1.0, 1.0)), axis=1)


def _pairs(model: SparseModel, o: DenseOptions) -> tuple[list[tuple[int, int]], dict[int, str]]:
    """Unordered view pairs to match, and the views that found no partner (with why)."""
    n = len(model.views)
    registered = np.flatnonzero(np.all(np.isfinite(model.poses.reshape(n, -1)), axis=1))
    owner = model.track_point
    seen = np.zeros((n, len(model.points)), dtype=bool)
    seen[model.track_view, owner] = True
    centres = model.poses[:, :3, 3]
    pairs: set[tuple[int, int]] = set()
    skipped: dict[int, str] = {}
    for v in registered:
        mine = np.flatnonzero(seen[v])
        if len(mine) < 3:
            skipped[int(v)] = "view has fewer than 3 sparse points"
            continue
        others = registered[registered != v]
        overlap = seen[others][:, mine].mean(axis=1)
        angle = np.degrees(_angles_at(centres[v], centres[others], model.points[mine]))
        ok = (overlap >= o.min_overlap) & (angle >= o.min_angle_deg) & (angle <= o.max_angle_deg)
        if not ok.any():
            skipped[int(v)] = "no partner view with enough overlap and baseline"
            continue
        cand = others[ok][np.argsort(np.abs(angle[ok] - o.target_angle_deg), kind="stable")]
        for w in cand[: o.neighbours]:
            pairs.add((int(min(v, w)), int(max(v, w))))
    return sorted(pairs), skipped


def _cv_camera(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    d = np.zeros(5) if not camera.d else np.asarray(camera.d, dtype=float)
    return camera.k.astype(float), d


def _grey(image: np.ndarray, grid: CameraModel) -> np.ndarray:
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    if grey.shape != (grid.height, grid.width):
        grey = cv2.resize(grey, (grid.width, grid.height), interpolation=cv2.INTER_AREA)
    return grey


def _match_pair(model: SparseModel, pair: tuple[int, int], grids: dict[int, CameraModel],
                outputs: dict[int, CameraModel], roi: tuple[float, ...],
                crop: tuple[float, ...], o: DenseOptions, e_t: float, e_r: float,
                clock: dict[str, float]) -> list[_Side] | str:
    """Both views' depth and ε on their grids from one rectified pair, or why it was skipped;
    ``clock`` gets the thread's CPU seconds per step."""
    tick = time.thread_time()
    a, b = pair
    ga, gb = grids[a], grids[b]
    if (ga.width, ga.height) != (gb.width, gb.height):
        return "pair of views with different image sizes"
    if ga.distortion_model not in _DISTORTIONS or gb.distortion_model not in _DISTORTIONS:
        return "distortion model not supported by the rectification"
    size = (ga.width, ga.height)
    pa, pb = model.poses[a], model.poses[b]
    rel = np.linalg.inv(pb) @ pa  # a's optical frame → b's
    ka, da = _cv_camera(ga)
    kb, db = _cv_camera(gb)
    r1, r2, p1, p2, _, _, _ = cv2.stereoRectify(ka, da, kb, db, size, rel[:3, :3],
                                                rel[:3, 3:].copy(),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    vertical = abs(p2[1, 3]) > abs(p2[0, 3])
    shift = p2[1, 3] if vertical else p2[0, 3]  # = −f·B when b is "right" of a
    baseline = abs(shift) / p1[0, 0]
    if not baseline > 0:
        return "pair with no baseline"
    mirror = shift > 0  # b left of a: mirror both so that a becomes the left image
    # disparity search: the depths (in a's rectified frame) of the region's corners
    inv_a = np.linalg.inv(pa)
    corners = np.array([[x, y, z] for x in roi[0::3] for y in roi[1::3] for z in roi[2::3]])
    z = (r1 @ (inv_a[:3, :3] @ corners.T + inv_a[:3, 3:]))[2]
    z_near, z_far = max(float(z.min()), 0.05 * float(z.max())), float(z.max())
    if not z_far > 0:
        return "region of interest behind the camera"
    seen = _seen_points(model, a, b, roi)
    if len(seen) >= 10:  # narrow to the pair's sparse points in the region, with a margin
        zs = (r1 @ (inv_a[:3, :3] @ seen.T + inv_a[:3, 3:]))[2]
        z_near = max(z_near, float(zs.min()) / (1 + o.depth_margin))
        z_far = min(z_far, float(zs.max()) * (1 + o.depth_margin))
        if not z_near < z_far:
            return "sparse points outside the region of interest"
    placed = _place(ga, gb, ka, da, kb, db, r1, r2, pa, pb, crop, vertical, shift < 0,
                    baseline, z_near, z_far, o)
    if isinstance(placed, str):
        return placed
    p1, p2, size, f, offset = placed

    def orient(img):
        img = img.T if vertical else img
        return np.ascontiguousarray(img[:, ::-1] if mirror else img)

    rect = []
    for view, k, d, r, p, g in ((a, ka, da, r1, p1, ga), (b, kb, db, r2, p2, gb)):
        mx, my = cv2.initUndistortRectifyMap(k, d, r, p, size, cv2.CV_32FC1)
        grey = _grey(model.views[view].image, g)
        coarser = min(g.k[0, 0], g.k[1, 1]) / f
        if coarser > 1.25:  # sampled coarser than the grid: smooth first, against aliasing
            grey = cv2.GaussianBlur(grey, (0, 0), (coarser - 1) / 2)
        rect.append(orient(cv2.remap(grey, mx, my, cv2.INTER_LINEAR, borderValue=0)))
    d_lo = math.floor(f * baseline / z_far + offset)
    d_hi = math.ceil(f * baseline / z_near + offset) + 1
    left, right = rect
    clock["rectify"], tick = time.thread_time() - tick, time.thread_time()
    span = 16 * math.ceil((d_hi - d_lo) / 16)
    # match only where the rays can reach the grown region (nothing else is carved)
    rows_l, cols_l = _window(crop, pa, r1, p1, vertical, mirror, left.shape)
    rows_r, cols_r = _window(crop, pb, r2, p2, vertical, mirror, left.shape)
    rows = (min(rows_l[0], rows_r[0]), max(rows_l[1], rows_r[1]))
    w = left.shape[1]
    disp_l = _sgbm(left, right, d_lo, span, o, rows, cols_l)
    disp_r = _sgbm(right[:, ::-1].copy(), left[:, ::-1].copy(), d_lo, span, o, rows,
                   (w - cols_r[1], w - cols_r[0]))[:, ::-1]
    clock["sgbm"], tick = time.thread_time() - tick, time.thread_time()
    disp_l = _lr_check(disp_l, disp_r, o.lr_tolerance_px, sign=-1)
    disp_r = _lr_check(disp_r, disp_l, o.lr_tolerance_px, sign=+1)
    disp_l, disp_r = _inside(disp_l, o.rim_px), _inside(disp_r, o.rim_px)
    clock["checks"], tick = time.thread_time() - tick, time.thread_time()
    sides = []
    window = o.block_size if o.window_bound else 1
    for view, r, p, disp in ((a, r1, p1, disp_l), (b, r2, p2, disp_r)):
        other = b if view == a else a
        g = outputs[view]
        rng, eps = _depth_on_grid(g, r, p, _window_range(disp, window), vertical, mirror,
                                  f, baseline, offset,
                                  model.poses[view], model.poses[other][:3, 3], o, e_t, e_r)
        sides.append(_Side(view, other, g, rng, eps))
    clock["grid"] = time.thread_time() - tick
    return sides


def _place(ga: CameraModel, gb: CameraModel, ka: np.ndarray, da: np.ndarray, kb: np.ndarray,
           db: np.ndarray, r1: np.ndarray, r2: np.ndarray, pa: np.ndarray, pb: np.ndarray,
           crop: tuple[float, ...], vertical: bool, b_right: bool, baseline: float,
           z_near: float, z_far: float, o: DenseOptions
           ) -> tuple[np.ndarray, np.ndarray, tuple[int, int], float, float] | str:
    """The rectified projections of a pair, each view's own principal point along the baseline,
    so that each rectified image holds what its view sees of ``crop`` (the rows: what both see);
    the focal length is the grids' unless the disparities of [z_near, z_far] need more than
    ``max_disparities`` or the images more than ``max_side``² pixels (then smaller: coarser
    pixels, so a larger ε through Δd/f). Returns P1, P2, the (width, height) of the rectified
    images, f, and the disparity at infinity (the two principal points' offset, oriented).

    Without this, converging wide-baseline views are rectified off their images (principal
    points aligned: a 22° pair of 360-px-wide portraits needs disparities of 300–500 px).
    """
    ax = 1 if vertical else 0  # the baseline's axis in the rectified image
    span_px = 16 * (o.max_disparities // 16) - 3  # d_hi − d_lo below rounds out by ≤ 3
    f = min(ga.k[0, 0], ga.k[1, 1], gb.k[0, 0], gb.k[1, 1],
            span_px / (baseline * (1 / z_near - 1 / z_far)))
    boxes = []
    for g, k, d, r, pose in ((ga, ka, da, r1, pa), (gb, kb, db, r2, pb)):
        box = _seen_box(g, k, d, r, pose, crop)
        if box is None:
            return "region of interest outside a view of the pair"
        boxes.append(box)
    (a_lo, a_hi), (b_lo, b_hi) = boxes
    lo = np.array([a_lo, b_lo])
    other_lo = max(a_lo[1 - ax], b_lo[1 - ax])
    other_hi = min(a_hi[1 - ax], b_hi[1 - ax])
    along = max(a_hi[ax] - a_lo[ax], b_hi[ax] - b_lo[ax])
    if not other_hi > other_lo:
        return "views of the pair do not overlap in the region of interest"
    f = min(f, o.max_side / math.sqrt(along * (other_hi - other_lo)))
    margin = o.block_size + 2
    n_along = math.ceil(f * along) + 2 * margin
    n_other = math.ceil(f * (other_hi - other_lo)) + 2 * margin
    centres = margin - f * lo[:, ax]
    ps = []
    for c in centres:
        p = np.zeros((3, 4))
        p[0, 0] = p[1, 1] = f
        p[2, 2] = 1.0
        p[ax, 2], p[1 - ax, 2] = c, margin - f * other_lo
        ps.append(p)
    ps[1][ax, 3] = -f * baseline if b_right else f * baseline
    offset = (centres[0] - centres[1]) * (1 if b_right else -1)
    size = (n_other, n_along) if vertical else (n_along, n_other)
    return ps[0], ps[1], size, float(f), float(offset)


def _seen_box(g: CameraModel, k: np.ndarray, d: np.ndarray, r: np.ndarray, pose: np.ndarray,
              crop: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray] | None:
    """The bounding box, in normalised rectified coordinates (x/z, y/z), of the view's image
    (its border) and of ``crop`` (its corners, when all are in front); when they miss (a
    corner of both behind the rectified camera: a large region, or a converging pair whose
    epipole is near the images), that of the view's rays that meet ``crop``
    (:func:`_rays_box`); None when there are none."""
    n = 32
    u = np.linspace(-0.5, g.width - 0.5, n)
    v = np.linspace(-0.5, g.height - 0.5, n)
    border = np.concatenate([np.stack([u, np.full(n, v[0])], 1),
                             np.stack([u, np.full(n, v[-1])], 1),
                             np.stack([np.full(n, u[0]), v], 1),
                             np.stack([np.full(n, u[-1]), v], 1)])
    xy = cv2.undistortPoints(border.reshape(-1, 1, 2), k, d).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))]) @ r.T
    inv = np.linalg.inv(pose)
    corners = np.array([[x, y, z] for x in crop[0::3] for y in crop[1::3] for z in crop[2::3]])
    local = (r @ (inv[:3, :3] @ corners.T + inv[:3, 3:])).T
    lo, hi = np.full(2, -np.inf), np.full(2, np.inf)
    for pts in (rays, local):
        if np.all(pts[:, 2] > 1e-9):
            q = pts[:, :2] / pts[:, 2:]
            lo, hi = np.maximum(lo, q.min(axis=0)), np.minimum(hi, q.max(axis=0))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        return _rays_box(g, k, d, r, pose, crop)
    return lo, hi


def _rays_box(g: CameraModel, k: np.ndarray, d: np.ndarray, r: np.ndarray, pose: np.ndarray,
              crop: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray] | None:
    """The bounding box, in normalised rectified coordinates (x/z, y/z), of the view's rays that
    meet ``crop`` and lie within ``_MAX_RECTIFIED_DEG`` of the rectified axis (rays further out
    need a rectified image too wide to hold); None when there are none.

    The rays are those of a lattice of the view's pixels every ``_BOX_STEP_PX`` and of its
    border, and the box grows by the largest gap between neighbouring rays (so that it holds
    the pixels between them too; a sliver thinner than the lattice may be missed: a window
    smaller than needed loses pixels, never soundness).
    """
    u = np.unique(np.append(np.arange(-0.5, g.width - 0.5, _BOX_STEP_PX), g.width - 0.5))
    v = np.unique(np.append(np.arange(-0.5, g.height - 0.5, _BOX_STEP_PX), g.height - 0.5))
    uu, vv = np.meshgrid(u, v)
    xy = cv2.undistortPoints(np.stack([uu, vv], -1).reshape(-1, 1, 2), k, d).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    world = rays @ pose[:3, :3].T
    lo_c, hi_c = np.asarray(crop[:3], float), np.asarray(crop[3:], float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo_c - pose[:3, 3]) / world
        t2 = (hi_c - pose[:3, 3]) / world
    inside = (pose[:3, 3] >= lo_c) & (pose[:3, 3] <= hi_c)
    flat = world == 0  # a ray parallel to a pair of faces: between them or never
    t_in = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=1)
    t_out = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=1)
    rect = rays @ r.T
    keep = (t_out >= np.maximum(t_in, 0.0)) & (rect[:, 2] >= math.cos(math.radians(
        _MAX_RECTIFIED_DEG)))
    q = np.full((len(rect), 2), np.nan)
    q[keep] = rect[keep, :2] / rect[keep, 2:]
    if not keep.any():
        return None
    q = q.reshape(len(v), len(u), 2)
    gap = np.nanmax(np.concatenate([
        np.abs(q[:, 1:] - q[:, :-1]).reshape(-1, 2), np.abs(q[1:] - q[:-1]).reshape(-1, 2)]),
        axis=0)
    gap = np.where(np.isfinite(gap), gap, 0.0)
    lo, hi = np.nanmin(q, axis=(0, 1)) - gap, np.nanmax(q, axis=(0, 1)) + gap
    if not np.all(hi > lo):
        return None
    return lo, hi


def _seen_points(model: SparseModel, a: int, b: int, roi: tuple[float, ...]) -> np.ndarray:
    """The sparse points inside ``roi`` that view ``a`` or view ``b`` observes (both: too
    narrow, the shared points of a wide pair can all lie on the background)."""
    owner = model.track_point
    both = np.unique(owner[(model.track_view == a) | (model.track_view == b)])
    x = model.points[both]
    return x[np.all((x >= roi[:3]) & (x <= roi[3:]), axis=1)]


def _window(box: tuple[float, ...], pose: np.ndarray, r: np.ndarray, p: np.ndarray,
            vertical: bool, mirror: bool, shape: tuple[int, ...]
            ) -> tuple[tuple[int, int], tuple[int, int]]:
    """Rows and columns [start, stop) of the oriented rectified image that the box
    projects into (its corners' bounding box: the box is convex); all of the image
    when a corner is not in front of the camera."""
    h, w = shape
    corners = np.array([[x, y, z] for x in box[0::3] for y in box[1::3] for z in box[2::3]])
    inv = np.linalg.inv(pose)
    rect = (r @ (inv[:3, :3] @ corners.T + inv[:3, 3:])).T
    if not np.all(rect[:, 2] > 1e-9):
        return (0, h), (0, w)
    x = p[0, 0] * rect[:, 0] / rect[:, 2] + p[0, 2]
    y = p[1, 1] * rect[:, 1] / rect[:, 2] + p[1, 2]
    if vertical:
        x, y = y, x
    if mirror:
        x = (w - 1) - x
    margin = 2  # the rectified pixel holding a corner, and its bilinear neighbour
    rows = (max(math.floor(y.min()) - margin, 0), min(math.ceil(y.max()) + margin + 1, h))
    cols = (max(math.floor(x.min()) - margin, 0), min(math.ceil(x.max()) + margin + 1, w))
    return rows, cols


def _sgbm(left: np.ndarray, right: np.ndarray, d_lo: int, span: int, o: DenseOptions,
          rows: tuple[int, int], cols: tuple[int, int]) -> np.ndarray:
    """Disparity (pixels, float) of ``left`` against ``right`` in [d_lo, d_lo + span) on the
    window ``rows`` × ``cols`` of ``left``; NaN outside it and where SGBM found none.

    SGBM leaves the first minDisparity + numDisparities columns unmatched, so the
    right image is shifted by ``d_lo`` and both get ``span`` more columns on the left
    (image content where there is some, else the edge repeated): every column of the
    window is searched.
    """
    out = np.full(left.shape, np.nan, dtype=np.float32)
    (r0, r1), (c0, c1) = rows, cols
    if r1 <= r0 or c1 <= c0:
        return out
    block = o.block_size
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=span, blockSize=block, P1=8 * block * block,
        P2=32 * block * block, disp12MaxDiff=-1, uniquenessRatio=o.uniqueness_ratio,
        speckleWindowSize=0, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    x = np.arange(c0 - span, c1)
    w = left.shape[1]
    lp = np.ascontiguousarray(left[r0:r1, np.clip(x, 0, w - 1)])
    rp = np.ascontiguousarray(right[r0:r1, np.clip(x - d_lo, 0, w - 1)])
    raw = matcher.compute(lp, rp)[:, span:].astype(np.float32) / 16.0
    win = left[r0:r1, c0:c1]
    raw[(raw < 0) | (win == 0) | (_texture(win, block) < o.min_texture)] = np.nan
    out[r0:r1, c0:c1] = raw + d_lo
    return out


def _texture(img: np.ndarray, block: int) -> np.ndarray:
    """Standard deviation of the grey levels over each pixel's ``block``² window."""
    f = img.astype(np.float32)
    mean = cv2.boxFilter(f, -1, (block, block))
    square = cv2.boxFilter(f * f, -1, (block, block))
    return np.sqrt(np.maximum(square - mean * mean, 0.0))


def _lr_check(disp: np.ndarray, other: np.ndarray, tol: float, sign: int) -> np.ndarray:
    """``disp`` where the other image's disparity at the matched pixel agrees within ``tol``.

    ``sign`` −1: ``disp`` is the left image's (match at x − d), +1 the right's (x + d).
    """
    h, w = disp.shape
    x = np.arange(w)[None, :] + sign * np.nan_to_num(disp, nan=0.0)
    xi = np.round(x).astype(np.int64)
    inside = np.isfinite(disp) & (xi >= 0) & (xi < w)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    back = np.full((h, w), np.nan, dtype=np.float32)
    back[inside] = other[rows[inside], xi[inside]]
    with np.errstate(invalid="ignore"):
        return np.where(inside & (np.abs(back - disp) <= tol), disp, np.nan)


def _inside(disp: np.ndarray, margin: int) -> np.ndarray:
    """``disp`` where every pixel within ``margin`` (a (2·margin + 1)² square) has a
    disparity that passed the checks too; NaN elsewhere."""
    if margin <= 0:
        return disp
    k = 2 * margin + 1
    whole = cv2.erode(np.isfinite(disp).astype(np.uint8), np.ones((k, k), np.uint8),
                      borderValue=0) > 0
    return np.where(whole, disp, np.nan)


def _window_range(disp: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest checked disparity in each checked pixel's ``window``² square
    (NaN where ``disp`` is): the disparities its SGBM window shows."""
    if window <= 1:
        return disp, disp
    finite = np.isfinite(disp)
    kernel = np.ones((window, window), np.uint8)
    # in float64, as the disparities are: a float32 copy could round a bound inwards
    lo = cv2.erode(np.where(finite, disp, np.inf).astype(np.float64), kernel)
    hi = cv2.dilate(np.where(finite, disp, -np.inf).astype(np.float64), kernel)
    return np.where(finite, lo, np.nan), np.where(finite, hi, np.nan)


def _depth_on_grid(grid: CameraModel, r: np.ndarray, p: np.ndarray,
                   disp: tuple[np.ndarray, np.ndarray],
                   vertical: bool, mirror: bool, f: float, baseline: float, offset: float,
                   pose: np.ndarray, partner: np.ndarray, o: DenseOptions, e_t: float,
                   e_r: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Range along each output grid pixel's ray and its ε (NaN: none) from a rectified
    disparity map given as its lowest and highest value per pixel (:func:`_window_range`;
    ``r``, ``p``: the rectifying rotation and projection)."""
    rays = _grid_rays(grid)
    rect = _rotate(rays, r)  # in the rectified frame
    with np.errstate(divide="ignore", invalid="ignore"):
        x = p[0, 0] * rect[:, 0] / rect[:, 2] + p[0, 2]
        y = p[1, 1] * rect[:, 1] / rect[:, 2] + p[1, 2]
    if vertical:
        x, y = y, x
    d_lo, d_hi = disp
    h, w = d_lo.shape
    if mirror:
        x = (w - 1) - x
    x0, y0 = np.floor(x), np.floor(y)
    ok = (rect[:, 2] > 0) & (x0 >= 0) & (x0 < w - 1) & (y0 >= 0) & (y0 < h - 1)
    i, j = y0[ok].astype(np.int64), x0[ok].astype(np.int64)
    corners = ((i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1))
    lo = np.stack([d_lo[c] for c in corners]).min(axis=0)  # NaN if any of the four is missing
    hi = np.stack([d_hi[c] for c in corners]).max(axis=0)
    # the true disparity at (x, y) lies in [lo − Δ, hi + Δ] (docs/design.md, 'Dense depth ε')
    err = o.disparity_error_px + (hi - lo) / 2
    blend = (lo + hi) / 2 - offset  # the disparity f·B/depth
    good = np.isfinite(blend) & (blend > err)
    idx = np.flatnonzero(ok)[good]
    rng = np.full(len(rays), np.nan)
    eps = np.full(len(rays), np.nan)
    if not len(idx):
        return rng, eps
    depth = f * baseline / blend[good]  # along the rectified optical axis
    along = depth / rect[idx, 2]  # rays are unit: range along the grid pixel's ray
    centre = pose[:3, 3]
    u_i = _rotate(rays[idx], pose[:3, :3])
    point = centre + along[:, None] * u_i
    to = point - partner
    d_j = np.linalg.norm(to, axis=1)
    zero = np.zeros(len(idx))
    bound = pair_bounds(zero, zero, along, d_j, u_i, to / d_j[:, None], zero, err[good] / f,
                        e_t, e_r)
    fin = np.isfinite(bound)
    rng[idx[fin]] = along[fin]
    eps[idx[fin]] = bound[fin]
    return rng, eps


def _partner_groups(model: SparseModel, view: int, partners: list[int], min_angle_deg: float
                    ) -> list[int]:
    """A group label per partner of ``view``: partners closer than ``min_angle_deg`` to each
    other (the median angle at the view's sparse points, the pair rule's) are one group.

    Two such partners see the view's pixels almost alike, so their pairs go wrong alike: on
    a ring with a twin of each view 3.5° on, two twin pairs agreed 66 mm off the surface
    (docs/design.md, 'Dense depth ε'). The fusion counts a group as one measurement.
    """
    points = model.points[np.unique(model.track_point[model.track_view == view])]
    centres = model.poses[partners, :3, 3]
    label = list(range(len(partners)))
    if len(points) == 0:
        return label
    close = np.degrees(np.stack([_angles_at(c, centres, points) for c in centres])) < min_angle_deg

    def root(i: int) -> int:
        while label[i] != i:
            i = label[i]
        return i

    for i, j in zip(*np.nonzero(np.triu(close, 1)), strict=True):
        label[root(int(j))] = root(int(i))
    return [root(i) for i in range(len(partners))]


def _fuse(ranges: np.ndarray, eps: np.ndarray, min_pairs: int, groups: list[int] | None = None
          ) -> tuple[np.ndarray, np.ndarray, int]:
    """Per pixel measured by pairs of k ≥ ``min_pairs`` groups (``groups``: a label per
    pair, default each pair its own) whose intervals [r − ε, r + ε] share a point, the union
    over the groups of the intersection of the other groups' intervals; and how many
    measured pixels were dropped (too few groups, or intervals with no common point).

    Under the assumption that at most one group's pairs break the disparity bound, the
    truth lies in the intersection of all intervals outside one group, for some group, so in
    that union (one pair per group: [second-largest lower end, second-smallest upper end];
    with two: the hull). Disjoint intervals break the assumption (two groups wrong, or the
    wrong one is unknown): dropped. docs/design.md, 'Dense depth ε'.
    """
    groups = list(range(len(ranges))) if groups is None else groups
    label = np.asarray(groups)
    measured = np.isfinite(ranges)
    lo = np.where(measured, ranges - eps, -np.inf)
    hi = np.where(measured, ranges + eps, np.inf)
    names = np.unique(label)
    count = np.stack([measured[label == g].any(axis=0) for g in names]).sum(axis=0)
    keep = (count >= min_pairs) & (lo.max(axis=0) <= hi.min(axis=0))
    h_lo = np.min([lo[label != g].max(axis=0, initial=-np.inf) for g in names], axis=0)
    h_hi = np.max([hi[label != g].min(axis=0, initial=np.inf) for g in names], axis=0)
    h_lo, h_hi = np.where(keep, h_lo, np.nan), np.where(keep, h_hi, np.nan)
    return (h_lo + h_hi) / 2, (h_hi - h_lo) / 2, int(np.sum(measured.any(axis=0) & ~keep))
