"""One log → one result folder: ingest → bounds → (slice) → simplify → cage → audit → report.

``run_object`` runs every stage in one process, shows one progress bar across
them, and writes the whole folder into a temporary sibling that is renamed
into place at the end, so an interrupted run never leaves a half-written
result. A log that cannot be processed gives a *failure result* (status
``failed``, the error, a report page) rather than an exception, so a batch
can go on. Everything the result rests on is in ``result.json``: each
parameter and assumption with its source, the fingerprint (input bytes,
settings, version), timings per stage and the warnings.

The family is caged beside P⁻ alone (the answer if P⁻ were the exact shape),
which shows what the uncertainty costs. Synthetic logs carry their true
shape, and the audit (:mod:`scan2cage.app.audit`) checks every claim
against it; 3D logs are caged in the plane at a height (``slice``) unless
the 3D path (CoACD pieces, 3D cells) runs.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from scan2cage.api import cage, family_from_polygons, load_family
from scan2cage.app.audit import audit_planar, failure_summary
from scan2cage.app.config import LogFacts, RunConfig, resolve_config
from scan2cage.app.fingerprint import fingerprint, scan2cage_version
from scan2cage.app.probe import probe_log
from scan2cage.cage.cagemap import CageMap
from scan2cage.cage.solver import SolverOptions
from scan2cage.errors import InvalidInput, Scan2CageError
from scan2cage.geometry.family import ShapeFamily
from scan2cage.geometry.planar import check_polygonal, polygon_to_geojson
from scan2cage.geometry.simplify_planar import simplify_bounds
from scan2cage.output import (
    add_formations,
    cage_json,
    caging_set_records,
    commit_dir,
    json_default,
    make_temp_dir,
    save_cagemap,
    write_error,
)
from scan2cage.perception.bounds import Bounds
from scan2cage.perception.cspace_planar import planar_cspace
from scan2cage.perception.grid import grid_polygons

__all__ = ["RESULT_SCHEMA", "STAGES", "run_object"]

RESULT_SCHEMA = "scan2cage.result/1"
_PANELS = 10
#: The audit checks claims against the truth simplified inside by this fraction of its
#: size first (sound: see scan2cage.app.audit); the exact truth only for claims failing there.
_AUDIT_TRUTH_TOLERANCE = 5e-4
STAGES = ("ingest", "bounds", "slice", "cspace", "simplify", "cage", "cage_inner", "audit",
          "figures", "report")


@dataclass
class _Run:
    """What one run collects on its way: timings, warnings, files, the result document."""

    tmp: Path
    progress: Any
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[dict[str, str]] = field(default_factory=list)
    doc: dict[str, Any] = field(default_factory=dict)
    bounds: Bounds | None = None  # the carved bounds, for scene.mcap's 3D unknown and surface
    threads: int | None = None  # the multi-view thread pools' size (None: every CPU)

    def stage(self, name: str, work: Callable[[], Any]) -> Any:
        self.progress.set_description(name)
        t0 = time.perf_counter()
        try:
            return work()
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
            self.progress.update(1)

    def warn(self, stage: str, message: str) -> None:
        self.warnings.append({"stage": stage, "message": message})


def _bounds(log_path: Path, cfg: RunConfig, facts: LogFacts, threads: int | None) -> Bounds:
    from scan2cage.bounds_any import bounds_from_log

    return bounds_from_log(log_path, cfg.fixed_frame, cfg.roi, cfg.assumptions,
                           topics=cfg.topics, max_range=cfg.max_range, max_tf_gap=cfg.max_tf_gap,
                           z_cut=cfg.z_cut if facts.dimension == 3 else None,
                           scene_object=cfg.scene_object, threads=threads)


def _slice_height(bounds: Bounds, cfg: RunConfig) -> tuple[float, str]:
    if cfg.slice_height is not None:
        return float(cfg.slice_height), cfg.sources["slice_height"]
    zmin, zmax = bounds.roi[2], bounds.roi[5]
    if cfg.z_cut is not None and zmin < cfg.z_cut < zmax:
        return (cfg.z_cut + zmax) / 2, "derived (halfway between the z-cut and the ROI top)"
    return (zmin + zmax) / 2, "derived (middle of the ROI's height)"


def _geojson_writer(geom: BaseGeometry, name: str) -> dict[str, Any]:
    polys = [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and not p.is_empty]
    doc = polygon_to_geojson(MultiPolygon(polys))
    doc["features"][0]["properties"] = {"bound": name, "units": "m"}
    return doc


def _truth_polygon(attachments: dict[str, bytes], z: float | None) -> BaseGeometry | None:
    """The true shape in the plane: the 2D ground truth, or the 3D one's section at z."""
    if z is None and "ground_truth.geojson" in attachments:
        obj = json.loads(attachments["ground_truth.geojson"])
        geom = obj.get("geometry", obj) if obj.get("type") == "Feature" else obj
        return check_polygonal([shapely.geometry.shape(geom)], "ground_truth.geojson")
    if z is not None and "ground_truth.ply" in attachments:
        import trimesh

        mesh = trimesh.load(io.BytesIO(attachments["ground_truth.ply"]), file_type="ply")
        section = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
        if section is None:
            return None
        to_plane = np.eye(4)
        to_plane[2, 3] = -z
        planar, _ = section.to_2D(to_2D=to_plane)
        parts = [p for p in planar.polygons_full if p.area > 0]
        return check_polygonal(parts, f"ground_truth.ply section at z = {z:.4g} m") \
            if parts else None
    return None


def _truth_solid(attachments: dict[str, bytes]) -> Any:
    """The 3D ground truth (a watertight mesh), or None."""
    if "ground_truth.ply" not in attachments:
        return None
    import trimesh

    return trimesh.load(io.BytesIO(attachments["ground_truth.ply"]), file_type="ply")


def _warn_pruned(cm: CageMap, run: _Run) -> None:
    """Roadmap vertices the dispersion ceiling left out: their answer is only "≥ ceiling"."""
    pruned = cm.stats.get("pruned", {}).get("vertices", {}).get("ceiling", 0)
    if pruned:
        run.warn("cage", f"{pruned} of {cm.stats.get('vertices_total', '?')} roadmap vertices "
                         f"pruned by the dispersion ceiling (their formations are reported as "
                         f"'≥ ceiling', not solved)")


def _sets_summary(cm: CageMap | None, outer: Any = None) -> dict[str, Any]:
    if cm is None:
        return {"caging_sets": [], "count": 0, "best_margin": None, "stats": {}}
    sets = caging_set_records(cm, outer)
    return {"caging_sets": sets, "count": len(sets),
            "opening_meaning": cm.dispersion.opening_meaning,
            "best_margin": max((s.margin for s in cm.caging_sets), default=None),
            "counted": "up to relabelling the fingers" if cm.symmetric else "per labelling",
            "stats": cm.stats, "tolerance": cm.tolerance}


def _plot_sets(path: Path, inner, outer, cm: CageMap | None, title: str, box,
               finger_radius: float = 0.0) -> None:
    """The caging sets with the widest margins (at most _PANELS: plotting is slow);
    ``inner``/``outer`` are the object's bounds, the fingers discs of ``finger_radius``."""
    from scan2cage.report.plot_planar import plot_caging_sets

    sets = cm.caging_sets if cm else ()
    if len(sets) > _PANELS:
        title += f"; the {_PANELS} widest margins shown"
    plot_caging_sets(path, inner, outer, sets[:_PANELS], title=title, bounds=box,
                     finger_radius=finger_radius)


@dataclass(frozen=True)
class _PlanarFamily:
    """The planar bounds as carved (the object's P⁻, P⁺), the family of finger centres
    (C⁻, C⁺: the bounds dilated by the finger radius, with barriers) as carved and as
    simplified for the solver, and the plot frame. At radius 0, C is P."""

    raw_inner: BaseGeometry
    raw_outer: BaseGeometry
    cs_inner: BaseGeometry
    cs_outer: BaseGeometry
    inner: BaseGeometry
    outer: BaseGeometry
    finger_radius: float
    box: np.ndarray  # (2, 2) plot extent: the simplified C⁺'s bounding box
    points: np.ndarray


def _bounds_stage(log_path: Path, cfg: RunConfig, facts: LogFacts, run: _Run) -> Bounds:
    """Carve the bounds, write them (bounds/), and turn what ingest skipped into warnings."""
    from scan2cage.report.bounds_files import write_bounds

    def work() -> Bounds:
        b = _bounds(log_path, cfg, facts, run.threads)
        write_bounds(b, run.tmp / "bounds")
        return b

    bounds = run.stage("bounds", work)
    run.bounds = bounds
    ingest = bounds.stats.get("ingest", {})
    run.doc.update({"ingest": ingest, "fixed_frame": bounds.stats.get("fixed_frame"),
                    "bounds": {k: v for k, v in bounds.stats.items() if k != "ingest"}})
    for reason, count in sorted(ingest.get("messages_skipped", {}).items()):
        run.warn("ingest", f"skipped {count} message(s): {reason}")
    for topic, why in sorted(ingest.get("ignored_topics", {}).items()):
        run.warn("ingest", f"topic {topic} not read: {why}")
    for warning in ingest.get("warnings", []):
        run.warn("ingest", warning)
    params = ingest.get("parameters", {})
    if run.doc["parameters"]["max_tf_gap"]["value"] is None and "tf_max_gap_ns" in params:
        gaps = params["tf_max_gap_ns"] or {}  # the value derived per /tf edge, in seconds
        run.doc["parameters"]["max_tf_gap"] = {
            "value": {edge: ns / 1e9 for edge, ns in gaps.items()},
            "source": params["tf_max_gap_source"]}
    if ingest.get("damage"):
        run.warn("ingest", f"the log is damaged: {ingest['damage']}")
    return bounds


def _slice_stage(bounds: Bounds, cfg: RunConfig, run: _Run) -> tuple[Bounds, float]:
    """The 2D bounds of the slab the fingers move in (written to slice/), and its height."""
    from scan2cage.perception.slicing import slice_bounds
    from scan2cage.report.bounds_files import write_bounds

    z, z_source = _slice_height(bounds, cfg)

    def work() -> Bounds:
        s = slice_bounds(bounds, z, cfg.slice_thickness)
        write_bounds(s, run.tmp / "slice")
        return s

    planar = run.stage("slice", work)
    run.doc["caging_space"] = {"path": "slice", "dimension": 2, "z_m": z, "z_source": z_source,
                               "thickness_m": cfg.slice_thickness}
    return planar, z


def _cspace_stage(raw_inner: BaseGeometry, raw_outer: BaseGeometry, planar: Bounds,
                  cfg: RunConfig, run: _Run) -> tuple[BaseGeometry, BaseGeometry]:
    """C⁻ ⊆ P ⊕ B(r) ⊆ C⁺ for the run's finger radius (the bounds themselves at r = 0)."""
    r = cfg.finger_radius
    run.doc["finger_radius"] = {"value_m": r, "source": cfg.sources["finger_radius"],
                                "model": _FINGER_MODEL[run.doc["caging_space"]["path"]]}
    if r == 0:
        run.stage("cspace", lambda: None)
        return raw_inner, raw_outer
    if planar.surface is None:
        run.warn("cspace", "no surface barriers in this caging space (slice of 3D bounds): "
                           "C⁻ is P⁻ dilated by the finger radius alone")
    cs = run.stage("cspace", lambda: planar_cspace(raw_inner, raw_outer, r, planar.surface))
    run.doc["cspace"] = cs.stats
    if cs.stats.get("inner_area_cut_to_outer_m2", 0.0) > _CUT_AREA_NOISE * cs.outer.area:
        run.warn("cspace", f"{cs.stats['inner_area_cut_to_outer_m2']:.3g} m² of C⁻ lay outside "
                           "C⁺ and was cut off: the scan contradicts an assumption somewhere")
    return cs.inner, cs.outer


#: C⁻ area cut off by C⁺ below this share of C⁺ is float noise of the polygon operations.
_CUT_AREA_NOISE = 1e-9
#: CoACD's input for the 3D C⁻ may be simplified by this many voxels: a voxel mesh's
#: staircase is an artefact of the grid that one voxel of tolerance does not remove (the
#: torus's C⁻: 6,488 faces at 1 voxel, 3,660 at 1.7), and the parts only steer.
_STEER_VOXELS = 2.0
#: What a finger of radius r is in each caging space, for the result and the report.
_FINGER_MODEL = {"plane": "discs of radius r in the scan plane",
                 "slice": "vertical cylinders of radius r through the slab",
                 "3d": "spheres of radius r"}


def _simplify_stage(planar: Bounds, cfg: RunConfig, run: _Run) -> _PlanarFamily:
    """Exact grid polygons, dilated for the finger radius, simplified soundly; writes
    family_inner/outer.geojson (the finger centres' family)."""
    roi = planar.roi
    if cfg.finger_radius > max(roi[2] - roi[0], roi[3] - roi[1]):
        raise InvalidInput(f"finger radius {cfg.finger_radius} m is larger than the region of "
                           f"interest {list(roi)}")
    raw_inner = grid_polygons(planar.inner, roi)
    raw_outer = grid_polygons(planar.outer, roi)
    cs_inner, cs_outer = _cspace_stage(raw_inner, raw_outer, planar, cfg, run)
    simple = run.stage("simplify", lambda: simplify_bounds(cs_inner, cs_outer,
                                                           cfg.simplify_tolerance))
    run.doc["simplify"] = simple.to_dict()
    for note in simple.notes:
        run.warn("simplify", note)
    inner, outer = simple.inner, simple.outer
    for name, geom in (("inner", inner), ("outer", outer)):
        (run.tmp / f"family_{name}.geojson").write_text(json.dumps(_geojson_writer(geom, name)))
    run.doc["family"] = {"inner_area_m2": inner.area, "outer_area_m2": outer.area,
                         "bound_gap": (1 - inner.area / outer.area) if outer.area > 0 else None}
    box = np.asarray(shapely.bounds(outer if not outer.is_empty else cs_outer)).reshape(2, 2)
    return _PlanarFamily(raw_inner, raw_outer, cs_inner, cs_outer, inner, outer,
                         cfg.finger_radius, box, planar.points)


def _audit_stage(pf: _PlanarFamily, truth: BaseGeometry, family_map: CageMap | None,
                 solve: Callable[[BaseGeometry], CageMap], facts: LogFacts, cfg: RunConfig,
                 run: _Run) -> None:
    """Audit the claims and both bound pairs against the truth; truth picture; loud warning."""
    declared = (facts.generation or {}).get("assumptions") or {}
    lo_x, lo_y, hi_x, hi_y = truth.bounds
    audit, true_map = run.stage("audit", lambda: audit_planar(
        family_map, truth, solve,
        bounds={"carved": (pf.raw_inner, pf.raw_outer), "cspace": (pf.cs_inner, pf.cs_outer),
                "simplified": (pf.inner, pf.outer)},
        filled=("cspace", "simplified"),
        finger_radius=pf.finger_radius, cspace_pairs=("cspace", "simplified"),
        surface_tolerance=float(declared.get("surface_tolerance_m", 0.0)),
        truth_tolerance=_AUDIT_TRUTH_TOLERANCE * max(hi_x - lo_x, hi_y - lo_y),
        samples=cfg.audit_samples))
    run.doc["audit"] = audit.to_dict()
    (run.tmp / "truth.geojson").write_text(json.dumps(_geojson_writer(truth, "truth")))
    what = (f"true shape ⊕ B({pf.finger_radius:g} m)" if pf.finger_radius > 0
            else "true shape")
    _plot_sets(run.tmp / "truth_caging_sets.png", truth, None, true_map,
               f"{what} (simplified inside by {audit.truth_tolerance_m:.2g} m): "
               f"{len(true_map.caging_sets)} caging sets", pf.box, pf.finger_radius)
    if not audit.passed:
        run.warn("audit", failure_summary(run.doc["audit"]))


def _usable_truth(attachments: dict[str, bytes], z: float | None, facts: LogFacts,
                  cfg: RunConfig, run: _Run, *, solid: bool = False) -> Any:
    """The true shape to audit against — planar (at height z for a 3D log), or the true
    solid's mesh (``solid``) — or None (with a warning when one was due)."""
    if not cfg.audit:
        return None
    truth = _truth_solid(attachments) if solid else _truth_polygon(attachments, z)
    if truth is None:
        if facts.generation is not None:
            run.warn("audit", "no usable ground truth attached: no soundness audit")
        return None
    truth_frame = (facts.generation or {}).get("ground_truth", {}).get("frame")
    if truth_frame is not None and truth_frame != run.doc["fixed_frame"]:
        run.warn("audit", f"bounds are in frame {run.doc['fixed_frame']!r}, the ground truth "
                          f"in {truth_frame!r}: no soundness audit")
        return None
    return truth


def _pipeline(log_path: Path, run: _Run, settings: dict[str, Any]) -> None:
    doc = run.doc
    facts, attachments = run.stage("ingest", lambda: probe_log(log_path, settings))
    cfg = resolve_config(settings, facts)
    doc.update({"dimension": facts.dimension, "source_kind": facts.kind,
                "synthetic": facts.generation is not None,
                "parameters": cfg.parameters(), "assumptions": cfg.assumption_records()})
    if facts.dimension == 2 and cfg.z_cut is not None:
        run.warn("bounds", f"z_cut = {cfg.z_cut} ignored: the log is 2D")
    bounds = _bounds_stage(log_path, cfg, facts, run)
    planar, z = bounds, None
    if bounds.dimension == 3:
        if cfg.space != "plane" and _try_spatial(bounds, cfg, run, attachments, facts):
            return
        planar, z = _slice_stage(bounds, cfg, run)
    else:
        run.stage("slice", lambda: None)
        from scan2cage.perception.planar import scan_plane_height

        z_plane, z_source = scan_plane_height(bounds.stats)  # where the plane's answers lie
        doc["caging_space"] = {"path": "plane", "dimension": 2, "z_m": z_plane,
                               "z_source": z_source}
    pf = _simplify_stage(planar, cfg, run)

    options = SolverOptions(rel_tol=cfg.rel_tol)
    solve = lambda shape, outer=None: cage(  # noqa: E731
        family_from_polygons(shape, outer), cfg.fingers, cfg.dispersion, cfg.ceiling, options,
        margin=cfg.margin)
    family_map = inner_map = None
    if pf.inner.is_empty:
        what = "C⁻ (P⁻ and the surface barriers, dilated)" if pf.finger_radius else "P⁻"
        run.warn("cage", f"{what} is empty: nothing is certainly object, so no formation cages "
                         "every shape of the family (0 caging sets)")
        run.stage("cage", lambda: None)
        run.stage("cage_inner", lambda: None)
    else:
        family_map = run.stage("cage", lambda: solve(pf.inner, pf.outer))
        _warn_pruned(family_map, run)
        inner_map = run.stage("cage_inner", lambda: solve(pf.inner))
        save_cagemap(family_map, run.tmp / "cagemap.npz")
        (run.tmp / "cage.json").write_text(json.dumps(
            cage_json(family_map, {"inner": "family_inner.geojson",
                                   "outer": "family_outer.geojson"}), indent=1))
    doc["cage"] = _sets_summary(family_map, pf.outer)
    doc["cage_inner"] = _sets_summary(inner_map, pf.inner)
    doc["cells"] = family_map.stats["cells"] if family_map else 0

    truth = _usable_truth(attachments, z, facts, cfg, run)
    doc["audit"] = None
    if truth is not None:
        _audit_stage(pf, truth, family_map, solve, facts, cfg, run)
    else:
        run.stage("audit", lambda: None)

    def figures() -> None:
        from scan2cage.report.plot_family import plot_family

        plot_family(run.tmp / "family.png", pf.points, pf.raw_inner, pf.raw_outer, pf.inner,
                    pf.outer, truth)
        r = pf.finger_radius
        title = f"{cfg.fingers} fingers" + (f" of radius {r:g} m" if r > 0 else "")
        shown_inner, shown_outer = (pf.raw_inner, pf.raw_outer) if r > 0 else (pf.inner,
                                                                              pf.outer)
        _plot_sets(run.tmp / "caging_sets.png", shown_inner, shown_outer, family_map,
                   f"family P⁻ ⊆ P ⊆ P⁺, {title}: {doc['cage']['count']} caging sets", pf.box, r)
        _plot_sets(run.tmp / "inner_caging_sets.png", shown_inner, None, inner_map,
                   f"P⁻ alone (exact shape), {title}: {doc['cage_inner']['count']} caging sets",
                   pf.box, r)

    run.stage("figures", figures)


def _try_spatial(bounds: Bounds, cfg: RunConfig, run: _Run, attachments: dict[str, bytes],
                 facts: LogFacts) -> bool:
    """Cage a 3D family of CoACD pieces; False (with a warning) when that path fails.

    P⁻ alone is the family's own inner pieces taken as an exact shape.
    """
    folder = run.tmp / "bounds"
    solve = lambda fam: cage(fam, cfg.fingers, cfg.dispersion, cfg.ceiling,  # noqa: E731
                             SolverOptions(rel_tol=cfg.rel_tol), margin=cfg.margin)

    r = cfg.finger_radius

    def cspace() -> Path:
        """The folder of the meshes to cage: the bounds, or C⁻/C⁺ for spheres of radius r."""
        if r == 0:
            if not bounds.inner.mask.any():
                raise InvalidInput("P⁻ is empty in 3D")
            return folder
        from scan2cage.perception.cspace_volume import dilate_volume_bounds
        from scan2cage.report.bounds_files import write_bounds

        cb = dilate_volume_bounds(bounds, r, bounds.surface)
        run.doc["cspace"] = cb.stats.get("cspace")
        skipped = (cb.stats.get("cspace") or {}).get("skipped_contradicting_outer_bound", 0)
        if skipped:
            run.warn("cspace", f"{skipped} surface element(s) would put C⁻ outside C⁺ and "
                               "were left out: the scan contradicts surface_continuity there")
        if not cb.inner.mask.any():
            raise InvalidInput(f"C⁻ is empty in 3D for finger radius {r} m")
        return write_bounds(cb, run.tmp / "cspace")

    def simplify(source: Path) -> ShapeFamily:
        """CoACD pieces of the bounds (r = 0); for r > 0, C⁻ pieces of the C⁻ mesh and C⁺ the
        P⁺ pieces grown by r (``cspace_family_from_meshes``: no CoACD on a dilated mesh)."""
        if r == 0:
            return load_family(source / "inner.ply", source / "outer.ply",
                               **cfg.mesh_options())
        from scan2cage.geometry.cspace_mesh import cspace_family_from_meshes
        from scan2cage.geometry.mesh import read_mesh
        from scan2cage.geometry.simplify import SimplifyOptions

        c_minus = read_mesh(source / "inner.ply")
        # CoACD sees C⁻ simplified by two voxels (its staircase is the grid's): it only steers
        voxel = bounds.outer.grid.cell
        return cspace_family_from_meshes(
            c_minus, bounds.outer.mesh(), r, SimplifyOptions(**cfg.mesh_options()),
            c_plus=read_mesh(source / "outer.ply"),
            steer_tolerance=_STEER_VOXELS * voxel / float(np.max(c_minus.extents)),
            sources=(str(source / "inner.ply"), str(folder / "outer.ply")))

    try:
        source = run.stage("cspace", cspace)
        family = run.stage("simplify", lambda: simplify(source))
        if family.notes.get("outer", {}).get("method", "").startswith("CoACD"):
            run.warn("simplify", "C⁻ reaches outside P⁺ ⊕ B(r) (grown pieces): C⁺ was "
                                 "simplified from the voxel C⁺ mesh instead")
        family_map = run.stage("cage", lambda: solve(family))
        _warn_pruned(family_map, run)
    except (Scan2CageError, ValueError) as exc:  # bad or degenerate input, not bugs
        if cfg.space == "3d":
            raise
        run.warn("cage", f"3D caging did not run ({type(exc).__name__}: {exc}); caged in the "
                         f"plane at a height instead")
        run.doc.pop("cspace", None)
        shutil.rmtree(run.tmp / "cspace", ignore_errors=True)
        for stage in ("cspace", "simplify", "cage"):
            if stage in run.timings:
                run.timings[f"{stage}_3d_attempt"] = run.timings.pop(stage)
        return False
    inner_only = ShapeFamily(3, family.inner, family.inner, family.inner_shape,
                             family.inner_shape)
    inner_map = run.stage("cage_inner", lambda: solve(inner_only))
    save_cagemap(family_map, run.tmp / "cagemap.npz")
    doc = run.doc
    doc["caging_space"] = {"path": "3d", "dimension": 3}
    doc["finger_radius"] = {"value_m": r, "source": cfg.sources["finger_radius"],
                            "model": _FINGER_MODEL["3d"]}
    doc["simplify"] = None
    doc["family"] = {"inner_pieces": len(family.inner), "outer_pieces": len(family.outer),
                     "inner_volume_m3": bounds.inner.measure,
                     "outer_volume_m3": bounds.outer.measure,
                     "bound_gap": (1 - bounds.inner.measure / bounds.outer.measure)
                     if bounds.outer.measure > 0 else None, "notes": family.notes}
    doc["cage"] = _sets_summary(family_map, family.outer)
    doc["cage_inner"] = _sets_summary(inner_map)
    doc["cells"] = family_map.stats["cells"]
    doc["audit"] = None
    truth = _usable_truth(attachments, None, facts, cfg, run, solid=True)
    if truth is not None:
        _audit_spatial_stage(truth, family, family_map, bounds, solve, facts, cfg, run)
    else:
        run.stage("audit", lambda: None)

    def figures() -> None:
        from scan2cage.report.plot_spatial import plot_caging_sets_3d

        title = f"{cfg.fingers} fingers"
        plot_caging_sets_3d(run.tmp / "caging_sets.png", family, family_map.caging_sets,
                            title=f"family P⁻ ⊆ P ⊆ P⁺, {title}: {doc['cage']['count']} "
                                  "caging sets")
        plot_caging_sets_3d(run.tmp / "inner_caging_sets.png", inner_only,
                            inner_map.caging_sets,
                            title=f"P⁻ alone, {title}: {doc['cage_inner']['count']} caging sets")

    run.stage("figures", figures)
    return True


def _audit_spatial_stage(truth, family: ShapeFamily, family_map: CageMap, bounds: Bounds,
                         solve: Callable[[ShapeFamily], CageMap], facts: LogFacts,
                         cfg: RunConfig, run: _Run) -> None:
    """The 3D audit (:mod:`scan2cage.app.audit_spatial`): T = pieces proved inside the truth."""
    from scan2cage.app.audit_spatial import audit_spatial
    from scan2cage.geometry.simplify import SimplifyOptions, family_from_meshes

    r = cfg.finger_radius

    def solve_truth() -> CageMap:
        """T: pieces proved inside the truth (⊕ B(r), inscribed, for fingers of radius r)."""
        t = family_from_meshes(truth, opts=SimplifyOptions(**cfg.mesh_options()))
        t = ShapeFamily(3, t.inner, t.inner, t.inner_shape, t.inner_shape)
        if r > 0:
            from scan2cage.geometry.cspace_mesh import dilate_family

            d = dilate_family(t, r, max_facets=cfg.max_facets)
            t = ShapeFamily(3, d.inner, d.inner, d.inner_shape, d.inner_shape)
        return solve(t)

    declared = (facts.generation or {}).get("assumptions") or {}
    audit = run.stage("audit", lambda: audit_spatial(
        family_map, truth, family, (bounds.inner, bounds.outer), bounds.roi, solve_truth,
        surface_tolerance=float(declared.get("surface_tolerance_m", 0.0)),
        samples=cfg.audit_samples, finger_radius=r))
    run.doc["audit"] = audit.to_dict()
    if not audit.passed:
        run.warn("audit", failure_summary(run.doc["audit"]))


def run_object(log_path: str | os.PathLike[str], out_dir: str | os.PathLike[str],
               settings: dict[str, Any], *, name: str | None = None,
               progress: bool = False, fp: dict[str, str] | None = None,
               failure_dir: str | os.PathLike[str] | None = None,
               threads: int | None = None) -> dict[str, Any]:
    """Run the pipeline on one log and write ``out_dir`` (replaced atomically); the result doc.

    ``fp``: the log's fingerprint when the caller has already taken it (a batch does).
    ``failure_dir``: where a failure result goes instead (``run`` keeps an earlier good
    result in ``out_dir``); the caller checks both folders first (``prepare_output_dir``).
    ``threads``: the size of the multi-view thread pools (None: every CPU).

    Errors become a failure result (``status`` = ``failed``) with the error's type and
    message; KeyboardInterrupt leaves the previous ``out_dir`` untouched.
    """
    from tqdm import tqdm

    from scan2cage.app.object_report import write_object_report

    log_path, out = Path(log_path), Path(out_dir)
    t0 = time.perf_counter()
    bar = tqdm(total=len(STAGES), disable=not progress, unit="stage", leave=False,
               desc=log_path.name)
    tmp = make_temp_dir(out)
    try:  # from here on, an interrupt (Ctrl-C) removes tmp
        run = _Run(tmp, bar, threads=threads)
        doc = run.doc
        doc.update({"schema": RESULT_SCHEMA, "scan2cage_version": scan2cage_version(),
                    "object": name or log_path.stem, "log": str(log_path),
                    "fingerprint": fp or fingerprint(log_path, settings),
                    "settings": settings})
        try:
            _pipeline(log_path, run, settings)
            from scan2cage.report.scene_mcap import write_scene_mcap

            add_formations(doc)  # each caging set's formation in the fixed frame, for robots

            write_scene_mcap(tmp / "scene.mcap", doc, tmp, run.bounds)  # for Foxglove
            audit = doc.get("audit")
            doc["status"] = "audit_failed" if audit and not audit["passed"] else "ok"
        except Exception as exc:  # a failure row, whatever broke; KeyboardInterrupt passes
            doc["status"] = "failed"
            doc["error"] = {"type": type(exc).__name__, "message": str(exc),
                            "expected": isinstance(exc, Scan2CageError),
                            "traceback": traceback.format_exc()}
        doc["warnings"] = run.warnings
        doc["files"] = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file())
        doc["timings_s"] = run.timings
        doc["run_time_s"] = time.perf_counter() - t0
        run.stage("report", lambda: write_object_report(tmp, doc))
        (tmp / "result.json").write_text(json.dumps(_finite(doc), indent=1,
                                                    default=json_default) + "\n")
        failed = doc["status"] == "failed" and failure_dir is not None
        commit_dir(tmp, Path(failure_dir) if failed else out, "run")
    except OSError as exc:  # a full disk while writing the report or result.json
        shutil.rmtree(tmp, ignore_errors=True)
        raise write_error(out, exc) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        bar.close()
    return doc


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON has no inf or NaN)."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float | np.floating) and not np.isfinite(obj):
        return None
    return obj


