"""The soundness audit in 3D: the bounds and every caging claim checked against the true solid.

Bounds: random samples of the region of interest, with their true occupancy
from open3d's ray-casting scene (independent of the code that built the
bounds), check P⁻ ⊆ P ⊆ P⁺ for the
voxel bounds as carved and for the family's convex pieces. A sample within
the ground truth's surface tolerance of its surface is not counted (the mesh
is that far from the ideal shape the bounds assume, or within float32 rounding of it);
every other violating
sample fails the audit, and the violation is reported as the volume it stands
for (ROI volume × violating share).

Claims: each formation the family reports as caging (its representative and
formations sampled in its set) must keep every finger out of the true solid's
interior (touching its surface is allowed, as in 2D),
and is checked against T, convex pieces of the true mesh proved inside it
(the simplification the family itself used): d*_T ≤ d*_P (Lemma 1), so a
claim T confirms holds for P. T is smaller than P, so a claim T does not
confirm is reported as *unconfirmed* (not as broken). The yield counts T's
caging sets that hold a confirmed representative. T is only built when there
is a claim to check; otherwise ``true_sets`` is None (not computed, not 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import open3d as o3d
import open3d.core as o3c
import trimesh

from scan2cage.app.audit import AuditResult, claim_holds, claimed_formations
from scan2cage.cage.cagemap import CageMap
from scan2cage.geometry.family import ShapeFamily
from scan2cage.perception.grid import GridSet

__all__ = ["audit_spatial"]

_FLOAT32_SLACK = 1e-6


def _scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3c.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    return scene


def _occupied(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray) -> np.ndarray:
    """Which points lie inside the closed mesh (open3d's occupancy: ray parity, 3 rays)."""
    pts = o3c.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    return scene.compute_occupancy(pts, nsamples=3).numpy() > 0.5


def _strictly_inside(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray,
                     tolerance: float) -> np.ndarray:
    """Inside the mesh and farther than ``tolerance`` from its surface."""
    dist = scene.compute_distance(o3c.Tensor(np.asarray(points, dtype=np.float32))).numpy()
    return _occupied(scene, points) & (dist > tolerance)


def _in_grid(gs: GridSet, points: np.ndarray) -> np.ndarray:
    """Which ``points`` lie in a set voxel of ``gs`` (False outside the grid)."""
    grid = gs.grid
    idx = np.floor((points - grid.origin) / grid.cell).astype(int)
    ok = np.all((idx >= 0) & (idx < np.asarray(grid.shape)), axis=1)
    out = np.zeros(len(points), dtype=bool)
    out[ok] = gs.mask[tuple(idx[ok].T)]
    return out


def _in_pieces(family_pieces, points: np.ndarray) -> np.ndarray:
    out = np.zeros(len(points), dtype=bool)
    for piece in family_pieces:
        out |= piece.contains(points)
    return out


def audit_spatial(family_map: CageMap | None, truth: trimesh.Trimesh, family: ShapeFamily,
                  carved: tuple[GridSet, GridSet], roi: tuple[float, ...],
                  solve_truth: Callable[[], CageMap], *, surface_tolerance: float = 0.0,
                  points: int = 40_000, samples: int = 6, seed: int = 0,
                  finger_radius: float = 0.0) -> AuditResult:
    """Check the 3D family's bounds and caging claims against the true solid ``truth``.

    ``carved`` is (P⁻, P⁺) as voxels, ``family`` the convex pieces caged;
    ``solve_truth`` cages T (module docstring) with the family's fingers.
    With ``finger_radius`` r > 0 the family's pieces and claims are about finger
    centres: they are checked against truth ⊕ B(r) (inside the truth or within r of
    it, by open3d's distances), ``solve_truth`` must cage T ⊕ B(r) held inside it, and
    samples at distance r from the surface join the checks.
    """
    rng = np.random.default_rng(seed)
    r = float(finger_radius)
    lo, hi = np.asarray(roi[:3], dtype=float), np.asarray(roi[3:], dtype=float)
    surface = trimesh.sample.sample_surface(truth, points // 4, seed=seed)[0]
    shell = np.empty((0, 3))
    if r > 0:  # points of truth ⊕ B(r) near its boundary, where C⁺ must still reach
        turn = rng.standard_normal((points // 4, 3))
        shell = surface + r * (1 - 1e-6) * turn / np.linalg.norm(turn, axis=1)[:, None]
    pts = np.vstack([lo + (hi - lo) * rng.random((points, 3)), surface, shell])
    weight = float(np.prod(hi - lo)) / points  # volume one ROI sample stands for
    scene = _scene(truth)
    # open3d works in float32: occupancy within ~1e-7 of the scene's size of the surface is
    # rounding, so samples that close to it are not counted either
    tolerance = max(surface_tolerance, _FLOAT32_SLACK * float(np.linalg.norm(hi - lo)))
    inside = _occupied(scene, pts)
    on_surface = np.zeros(len(pts), dtype=bool)
    on_surface[points:points + len(surface)] = True  # on the closed solid: count as inside
    # in C-space: within r of the truth (the shell samples are, by construction)
    distance = scene.compute_distance(o3c.Tensor(pts.astype(np.float32))).numpy()
    inside_c = inside | on_surface | (distance <= r)
    signed = np.where(inside & ~on_surface, -distance, distance)  # < 0 inside the solid

    def violations(mask: np.ndarray, offset: float = 0.0) -> tuple[int, float]:
        """Violating samples farther than the surface tolerance from the boundary (of the
        truth, or of truth ⊕ B(offset)): their count and the ROI volume they stand for."""
        idx = np.flatnonzero(mask & (np.abs(signed - offset) > tolerance))
        return len(idx), float(np.count_nonzero(idx < points)) * weight

    containment = {}
    for name, in_lo, in_hi, grown in (
            ("carved", _in_grid(carved[0], pts), _in_grid(carved[1], pts), 0.0),
            ("simplified", _in_pieces(family.inner, pts), _in_pieces(family.outer, pts), r)):
        true_in = inside_c if grown > 0 else inside | on_surface
        n_lo, v_lo = violations(in_lo & ~true_in, grown)
        n_hi, v_hi = violations(true_in & ~in_hi, grown)
        containment[name] = {"inner_outside_truth": v_lo, "truth_outside_outer": v_hi,
                             "inner_samples_outside_truth": n_lo,
                             "truth_samples_outside_outer": n_hi}
    contained = all(c["inner_samples_outside_truth"] == 0 and c["truth_samples_outside_outer"] == 0
                    for c in containment.values())

    failures, unconfirmed, checked = [], 0, 0
    kept: dict[int, float] = {}  # T's set id → best family margin / its margin (the yield)
    true_map = None
    for s in family_map.caging_sets if family_map is not None else ():
        for x, claimed, kind in claimed_formations(family_map, s, samples, rng):
            checked += 1
            clear = not _strictly_inside(scene, x, tolerance).any()  # touching is allowed
            if r > 0:  # a finger centre closer than r to the truth: the finger is in it
                near = scene.compute_distance(o3c.Tensor(x.astype(np.float32))).numpy()
                clear = clear and bool(np.all(near >= r - tolerance))
            if true_map is None:
                true_map = solve_truth()
            q = true_map.query(x)
            if not clear:
                failures.append({"set": s.id, "kind": kind, "formation": x.tolist(),
                                 "claimed_max_dispersion": claimed,
                                 "true_max_dispersion": None, "true_caging": False,
                                 "fingers_clear_of_truth": False})
            elif not claim_holds(q, claimed, family_map, true_map):
                unconfirmed += 1
            elif kind == "representative" and q.caging_set is not None:
                t = next(c for c in true_map.caging_sets if c.id == q.caging_set)
                kept[t.id] = max(kept.get(t.id, 0.0),
                                 s.margin / t.margin if t.margin > 0 else math.inf)
    return AuditResult(
        passed=not failures and contained, formations_checked=checked,
        failures=tuple(failures), true_sets=len(true_map.caging_sets) if true_map else None,
        true_sets_found=len(kept), margin_kept=dict(sorted(kept.items())), truth_tolerance_m=0.0,
        rechecked_exact=0, containment=containment, bounds_tolerance=0.0,
        bounds_contain_truth=contained, units="m³",
        unconfirmed=unconfirmed,
        true_stats={"samples": len(pts), "samples_inside": int(inside.sum()),
                    "checked_against": "convex pieces proved inside the true mesh"
                    if true_map else "no claim to check"})
