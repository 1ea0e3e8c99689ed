"""Caging in a plane: the scan plane of a 2D log (``plane``) or a slab of 3D bounds (``slice``).

The stages of :class:`~scan2cage.app.run_context.CagingSpace`: ``slice`` picks
the plane (and for 3D bounds cuts the slab, written to slice/); ``cspace`` turns
the grid bounds into polygons and, for fingers of radius r > 0, into the family
of finger centres C⁻ ⊆ P ⊕ B(r) ⊆ C⁺; ``simplify`` simplifies it soundly
(family_inner/outer.geojson); then the family and P⁻ alone are caged, audited
against the true polygon (the 3D truth's section at the slice height) and drawn.
"""

from __future__ import annotations

import io
import json
from typing import Any, NamedTuple

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from scan2cage.api import cage, family_from_polygons
from scan2cage.app.audit import audit_planar
from scan2cage.app.config import LogFacts, RunConfig
from scan2cage.app.result import (
    CageRecord,
    CagingSpaceRecord,
    FamilyRecord,
    FingerRadiusRecord,
    SetsSummary,
)
from scan2cage.app.run_context import (
    FINGER_MODEL,
    RunContext,
    Stage,
    check_truth,
    truth_in_roi,
    warn_pruned,
)
from scan2cage.cage.budget import RUN_ROADMAP_VERTICES, RUN_WIDEN_MAX, RUN_WIDEN_STEP
from scan2cage.cage.cagemap import CageMap
from scan2cage.cage.dispersion import make_dispersion
from scan2cage.cage.roadmap import vertex_count
from scan2cage.cage.solver import SolverOptions
from scan2cage.cells.planar import build_planar_complex
from scan2cage.errors import InvalidInput
from scan2cage.geometry.planar import check_polygonal, polygon_to_geojson
from scan2cage.geometry.simplify_planar import PlanarSimplification, simplify_bounds
from scan2cage.output import cage_json, save_cagemap
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.grid import grid_polygons
from scan2cage.report.verdict import failure_summary

__all__ = ["PlanarSpace"]

_PANELS = 10
#: The audit checks claims against the truth simplified inside by this fraction of its
#: size first (sound: see scan2cage.app.audit); the exact truth only for claims failing there.
_AUDIT_TRUTH_TOLERANCE = 5e-4
#: C⁻ area cut off by C⁺ below this share of C⁺ is float noise of the polygon operations.
_CUT_AREA_NOISE = 1e-9


def _geojson_writer(geom: BaseGeometry, name: str) -> dict[str, Any]:
    polys = [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and not p.is_empty]
    doc = polygon_to_geojson(MultiPolygon(polys))
    doc["features"][0]["properties"] = {"bound": name, "units": "m"}
    return doc


def _truth_polygon(attachments: dict[str, bytes], z: float | None,
                   roi: tuple[float, ...], slab: tuple[float, float] | None = None
                   ) -> BaseGeometry | None:
    """The true shape in the plane: the 2D ground truth, or for a slice the 3D one's bodies
    that meet the (3D) ``roi`` (``truth_in_roi``) in the ``slab`` (lo, hi) projected
    (:func:`~scan2cage.perception.slicing.slab_projection`; exact), or their section at z
    when the slab has no thickness."""
    if z is None and "ground_truth.geojson" in attachments:
        obj = json.loads(attachments["ground_truth.geojson"])
        geom = obj.get("geometry", obj) if obj.get("type") == "Feature" else obj
        return check_polygonal([shapely.geometry.shape(geom)], "ground_truth.geojson")
    if z is not None and "ground_truth.ply" in attachments:
        import trimesh

        from scan2cage.perception.slicing import mesh_section, slab_projection

        mesh = truth_in_roi(trimesh.load(io.BytesIO(attachments["ground_truth.ply"]),
                                         file_type="ply"), roi)
        lo, hi = slab if slab is not None else (z, z)
        shape = slab_projection(mesh, lo, hi) if hi > lo else mesh_section(mesh, z)
        where = f"slab z ∈ [{lo:.4g}, {hi:.4g}] m" if hi > lo else f"section at z = {z:.4g} m"
        parts = [p for p in shapely.get_parts(shape) if isinstance(p, Polygon) and p.area > 0]
        return check_polygonal(parts, f"ground_truth.ply {where}") if parts else None
    return None


def _slice_height(bounds: Bounds, cfg: RunConfig) -> tuple[float, str]:
    """The slice height asked for, or halfway up the object: between the z-cut (else P⁺'s
    lowest layer) and P⁺'s highest layer, the slab kept above the floor and inside the ROI.
    (Halfway to the ROI's top missed short objects: the ROI reaches well above them.)"""
    if cfg.slice_height is not None:
        return float(cfg.slice_height), cfg.sources["slice_height"]
    zmin, zmax = bounds.roi[2], bounds.roi[5]
    half = cfg.slice_thickness / 2
    grid = bounds.outer.grid
    layers = np.flatnonzero(np.asarray(bounds.outer.mask).any(axis=(0, 1)))
    cut = cfg.z_cut is not None and zmin < cfg.z_cut < zmax
    floor = cfg.z_cut if cut else zmin
    if len(layers):
        top = min(zmax, grid.origin[2] + grid.cell * (layers[-1] + 1))
        low = floor if cut else max(zmin, grid.origin[2] + grid.cell * layers[0])
        what = ("halfway between the z-cut and the top of P⁺" if cut else
                "halfway up P⁺'s height range")
    else:
        top, low, what = zmax, floor, "middle of the ROI's height above the floor"
    z = (low + top) / 2
    z = min(max(z, floor + half), zmax - half)
    return z, f"derived ({what}, the slab inside the ROI above the floor)"


def _plot_sets(path, inner, outer, cm: CageMap | None, title: str, box,
               finger_radius: float = 0.0) -> None:
    """The caging sets with the widest margins (at most _PANELS: plotting is slow);
    ``inner``/``outer`` are the object's bounds, the fingers discs of ``finger_radius``."""
    from scan2cage.report.plot_planar import plot_caging_sets

    sets = cm.caging_sets if cm else ()
    if len(sets) > _PANELS:
        title += f"; the {_PANELS} widest margins shown"
    plot_caging_sets(path, inner, outer, sets[:_PANELS], title=title, bounds=box,
                     finger_radius=finger_radius)


class RoadmapFit(NamedTuple):
    """C⁻/C⁺ simplified, and the roadmap's vertex count at the first and the last tolerance
    (0 when no widening was allowed)."""

    simplified: PlanarSimplification
    first_vertices: int
    vertices: int


def simplify_for_roadmap(inner: BaseGeometry, outer: BaseGeometry, tolerance: float,
                         fingers: int, dispersion: str, margin: float,
                         widen: bool = True) -> RoadmapFit:
    """:func:`simplify_bounds` at ``tolerance``, widened (by RUN_WIDEN_STEP, at most
    RUN_WIDEN_MAX times; only when ``widen``) while the roadmap of ``fingers`` fingers would
    have more than RUN_ROADMAP_VERTICES vertices: the solver's work follows that count
    (C(n + φ − 1, φ) for n cells), so φ = 3 on a finely simplified outline runs for minutes.
    Every tolerance is sound (C⁻ inscribed, C⁺ circumscribed); a wider one loses margin."""
    symmetric = make_dispersion(dispersion, fingers).symmetric
    simple = simplify_bounds(inner, outer, tolerance)
    size = first = _roadmap_vertices(simple, fingers, symmetric, margin) if widen else 0
    top = tolerance * RUN_WIDEN_MAX * (1 + 1e-9)
    while widen and size > RUN_ROADMAP_VERTICES and tolerance * RUN_WIDEN_STEP <= top:
        tolerance *= RUN_WIDEN_STEP
        simple = simplify_bounds(inner, outer, tolerance)
        size = _roadmap_vertices(simple, fingers, symmetric, margin)
    return RoadmapFit(simple, first, size)


def _roadmap_vertices(simple: PlanarSimplification, fingers: int, symmetric: bool,
                      margin: float) -> int:
    """The roadmap's vertex count for the simplified family (0: C⁻ empty). The cells are
    built only when a quick estimate (2 triangles per vertex, 8 for the box) could exceed
    the budget; below it the estimate is returned."""
    if simple.inner.is_empty:
        return 0
    vertices = sum(int(shapely.get_num_coordinates(g)) for g in (simple.inner, simple.outer))
    estimate = vertex_count(2 * vertices + 8, fingers, symmetric)
    if estimate <= RUN_ROADMAP_VERTICES:
        return estimate
    cells = build_planar_complex(family_from_polygons(simple.inner, simple.outer), margin)
    return vertex_count(cells.n_cells, fingers, symmetric)


class PlanarSpace:
    """The ``plane`` (a 2D log's bounds) or a ``slice`` of 3D bounds, stage by stage."""

    def __init__(self, path: str, bounds: Bounds, cfg: RunConfig, facts: LogFacts,
                 attachments: dict[str, bytes], run: RunContext, *,
                 attempt_3d: dict[str, Any] | None = None) -> None:
        self.path, self.bounds, self.cfg, self.facts = path, bounds, cfg, facts
        self.attachments, self.run = attachments, run
        self.attempt_3d = attempt_3d  # what 3D caging found before the slice (None: not tried)
        self.r = cfg.finger_radius
        self.planar = bounds  # the 2D bounds caged (the slab's, for a slice)
        self.z: float | None = None  # the slice height (None: the plane of a 2D log)
        self.raw: tuple[BaseGeometry, ...] = ()  # (P⁻, P⁺) as carved, polygons
        self.cs: tuple[BaseGeometry, ...] = ()  # (C⁻, C⁺); the bounds at r = 0
        self.inner = self.outer = None  # the family caged: C⁻, C⁺ simplified
        self.box = np.zeros((2, 2))  # the plot extent
        self.family_map: CageMap | None = None
        self.inner_map: CageMap | None = None
        self.truth: BaseGeometry | None = None

    def family_stages(self) -> tuple[Stage, ...]:
        return (("slice", self.slice), ("cspace", self.cspace), ("simplify", self.simplify))

    def slice(self) -> None:
        """The plane caged in: the scan plane's height, or a slab cut at the slice height."""
        if self.path == "plane":
            from scan2cage.perception.planar import scan_plane_height

            z_plane, z_source = scan_plane_height(self.bounds.stats)  # where answers lie
            self.run.record(caging_space=CagingSpaceRecord("plane", 2, z_plane, z_source))
            return
        from scan2cage.perception.slicing import slice_bounds
        from scan2cage.report.bounds_files import write_bounds

        self.z, z_source = _slice_height(self.bounds, self.cfg)
        self.planar = slice_bounds(self.bounds, self.z, self.cfg.slice_thickness)
        write_bounds(self.planar, self.run.tmp / "slice")
        self.run.record(caging_space=CagingSpaceRecord("slice", 2, self.z, z_source,
                                                       self.cfg.slice_thickness,
                                                       self.attempt_3d))

    def cspace(self) -> None:
        """Exact grid polygons; C⁻ ⊆ P ⊕ B(r) ⊆ C⁺ for the finger radius (P at r = 0)."""
        roi, r, run = self.planar.roi, self.r, self.run
        if r > max(roi[2] - roi[0], roi[3] - roi[1]):
            raise InvalidInput(f"finger radius {r} m is larger than the region of "
                               f"interest {list(roi)}")
        self.raw = (grid_polygons(self.planar.inner, roi), grid_polygons(self.planar.outer, roi))
        run.record(finger_radius=FingerRadiusRecord(r, self.cfg.sources["finger_radius"],
                                                    FINGER_MODEL[self.path]))
        if r == 0:
            self.cs = self.raw
            return
        from scan2cage.perception.cspace_planar import planar_cspace

        if self.planar.surface is None:
            why = (self.planar.stats.get("surface_barriers") or {}).get(
                "none", "the bounds kept no surface")
            run.warn("cspace", f"no surface barriers in this caging space ({why}): C⁻ is P⁻ "
                               "dilated by the finger radius alone")
        cs = planar_cspace(*self.raw, r, self.planar.surface)
        run.record(cspace=cs.stats)
        if self.planar.surface is not None and not cs.stats.get("elements_used"):
            tol = (self.bounds.stats.get("surface") or {}).get("tolerance_m") or {}
            spread = f"{tol.get('min', 0):.3g}–{tol.get('max', 0):.3g} m"
            run.warn("cspace", (
                f"no surface element bars a finger in the slab: an element counts where its "
                f"tolerance w is below r = {r:g} m and it stays w inside the "
                f"{self.cfg.slice_thickness:g} m slab (the 3D elements' w: {spread})"
                if self.path == "slice" else
                f"no surface element bars a finger: an element counts where its tolerance w "
                f"is below r = {r:g} m, and the elements' w is {spread} (range noise, the "
                f"chord's sagitta and the pose error at its range add up to w)"))
        if cs.stats.get("inner_area_cut_to_outer_m2", 0.0) > _CUT_AREA_NOISE * cs.outer.area:
            run.warn("cspace", f"{cs.stats['inner_area_cut_to_outer_m2']:.3g} m² of C⁻ lay "
                               "outside C⁺ and was cut off: the scan contradicts an assumption "
                               "somewhere")
        self.cs = (cs.inner, cs.outer)

    def simplify(self) -> None:
        """Simplify C⁻/C⁺ soundly; write family_inner/outer.geojson (the family caged)."""
        simple = self._simplified()
        for note in simple.notes:
            self.run.warn("simplify", note)
        inner, outer = self.inner, self.outer = simple.inner, simple.outer
        for name, geom in (("inner", inner), ("outer", outer)):
            (self.run.tmp / f"family_{name}.geojson").write_text(
                json.dumps(_geojson_writer(geom, name)))
        self.run.record(family=FamilyRecord(
            {"inner_area_m2": inner.area, "outer_area_m2": outer.area,
             "bound_gap": (1 - inner.area / outer.area) if outer.area > 0 else None},
            simplify=simple.to_dict()))
        plotted = outer if not outer.is_empty else self.cs[1]
        self.box = np.asarray(shapely.bounds(plotted)).reshape(2, 2)

    def _simplified(self) -> PlanarSimplification:
        """C⁻/C⁺ simplified (:func:`simplify_for_roadmap`), a widened tolerance said."""
        cfg = self.cfg
        widen = cfg.sources["simplify_tolerance"].startswith("derived")
        fit = simplify_for_roadmap(*self.cs, cfg.simplify_tolerance, cfg.fingers,
                                   cfg.dispersion, cfg.margin, widen)
        first, tolerance = cfg.simplify_tolerance, fit.simplified.tolerance_m
        if tolerance != first:
            self.run.warn("simplify", f"simplification tolerance widened from {first:.3g} m "
                                      f"to {tolerance:.3g} m: at {first:.3g} m the roadmap of "
                                      f"{cfg.fingers} fingers would have {fit.first_vertices:,} "
                                      f"vertices, now {fit.vertices:,} (at most "
                                      f"{RUN_ROADMAP_VERTICES:,} wanted); --simplify-tolerance "
                                      "sets it")
        return fit.simplified

    def _solve(self, shape: BaseGeometry, outer: BaseGeometry | None = None) -> CageMap:
        cfg = self.cfg
        return cage(family_from_polygons(shape, outer), cfg.fingers, cfg.dispersion,
                    cfg.ceiling, SolverOptions(rel_tol=cfg.rel_tol), margin=cfg.margin)

    def cage(self) -> None:
        """The family's caging sets (none when C⁻ is empty); cagemap.npz and cage.json."""
        if self.inner.is_empty:
            what = "C⁻ (P⁻ and the surface barriers, dilated)" if self.r else "P⁻"
            self.run.warn("cage", f"{what} is empty: nothing is certainly object, so no "
                                  "formation cages every shape of the family (0 caging sets)")
            return
        self.family_map = self._solve(self.inner, self.outer)
        warn_pruned(self.family_map, self.run)
        save_cagemap(self.family_map, self.run.tmp / "cagemap.npz")
        (self.run.tmp / "cage.json").write_text(json.dumps(
            cage_json(self.family_map, {"inner": "family_inner.geojson",
                                        "outer": "family_outer.geojson"}), indent=1))

    def cage_inner(self) -> None:
        """P⁻ (C⁻) alone as an exact shape; records both maps' caging sets."""
        if not self.inner.is_empty:
            self.inner_map = self._solve(self.inner)
        cells = self.family_map.stats["cells"] if self.family_map else 0
        self.run.record(cage=CageRecord(SetsSummary.of(self.family_map, self.outer),
                                        SetsSummary.of(self.inner_map, self.inner), cells))

    def audit(self) -> None:
        """Audit the claims and every bound pair against the truth; the truth's caging sets."""
        slab = None
        if self.z is not None:
            from scan2cage.perception.slicing import slab_region

            half = self.cfg.slice_thickness / 2
            low, high = slab_region(self.bounds, self.z - half, self.z + half)
            slab = (float(low[2]), float(high[2]))
        truth = self.truth = check_truth(
            lambda: _truth_polygon(self.attachments, self.z, self.bounds.roi, slab),
            self.facts, self.cfg, self.run)
        if truth is None:
            return
        declared = (self.facts.generation or {}).get("assumptions") or {}
        lo_x, lo_y, hi_x, hi_y = truth.bounds
        audit, true_map = audit_planar(
            self.family_map, truth, self._solve,
            bounds={"carved": self.raw, "cspace": self.cs, "simplified": (self.inner, self.outer)},
            filled=("cspace", "simplified"),
            finger_radius=self.r, cspace_pairs=("cspace", "simplified"),
            surface_tolerance=float(declared.get("surface_tolerance_m", 0.0)),
            truth_tolerance=_AUDIT_TRUTH_TOLERANCE * max(hi_x - lo_x, hi_y - lo_y),
            samples=self.cfg.audit_samples)
        self.run.record(audit=audit)
        (self.run.tmp / "truth.geojson").write_text(json.dumps(_geojson_writer(truth, "truth")))
        what = f"true shape ⊕ B({self.r:g} m)" if self.r > 0 else "true shape"
        _plot_sets(self.run.tmp / "truth_caging_sets.png", truth, None, true_map,
                   f"{what} (simplified inside by {audit.truth_tolerance_m:.2g} m): "
                   f"{len(true_map.caging_sets)} caging sets", self.box, self.r)
        if not audit.passed:
            self.run.warn("audit", failure_summary(audit.to_dict()))

    def figures(self) -> None:
        """family.png, caging_sets.png and inner_caging_sets.png."""
        from scan2cage.report.plot_family import plot_family

        tmp, r, cage_record = self.run.tmp, self.r, self.run.result.cage
        plot_family(tmp / "family.png", self.planar.points, *self.raw, self.inner, self.outer,
                    self.truth)
        title = f"{self.cfg.fingers} fingers" + (f" of radius {r:g} m" if r > 0 else "")
        shown_inner, shown_outer = self.raw if r > 0 else (self.inner, self.outer)
        _plot_sets(tmp / "caging_sets.png", shown_inner, shown_outer, self.family_map,
                   f"family P⁻ ⊆ P ⊆ P⁺, {title}: {cage_record.family.count} caging sets",
                   self.box, r)
        _plot_sets(tmp / "inner_caging_sets.png", shown_inner, None, self.inner_map,
                   f"P⁻ alone (exact shape), {title}: {cage_record.inner.count} caging sets",
                   self.box, r)
