"""Caging in 3D: the family as CoACD convex pieces of the voxel bounds, caged in 3D cells.

The stages of :class:`~scan2cage.app.run_context.CagingSpace`: ``cspace`` gives
the meshes to cage — the bounds (r = 0) or C⁻/C⁺ for spheres of radius r
(written to cspace/) — ``simplify`` their convex pieces, then the family and
P⁻ alone (its own inner pieces as an exact shape) are caged, audited against
the true solid (:mod:`scan2cage.app.audit_spatial`) and drawn. The meshes are
passed on in memory, exactly as their PLY files hold them (float64). ``cspace``, ``simplify``
and ``cage`` may fail on degenerate bounds; the pipeline then cages a slice.
"""

from __future__ import annotations

import io
from typing import Any

import trimesh

from scan2cage.api import _naming, cage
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
from scan2cage.cage.cagemap import CageMap
from scan2cage.cage.solver import SolverOptions
from scan2cage.errors import InvalidInput
from scan2cage.geometry.family import ShapeFamily
from scan2cage.output import save_cagemap
from scan2cage.perception.bounds import Bounds
from scan2cage.report.verdict import failure_summary

__all__ = ["SpatialSpace"]


def _truth_solid(attachments: dict[str, bytes], roi: tuple[float, ...]) -> Any:
    """The 3D ground truth (a watertight mesh) of the object in ``roi``, or None."""
    if "ground_truth.ply" not in attachments:
        return None
    mesh = trimesh.load(io.BytesIO(attachments["ground_truth.ply"]), file_type="ply")
    return truth_in_roi(mesh, roi)


def _inner_only(family: ShapeFamily) -> ShapeFamily:
    """The family's inner pieces taken as an exact shape."""
    return ShapeFamily(3, family.inner, family.inner, family.inner_shape, family.inner_shape)


class SpatialSpace:
    """3D caging of the bounds' convex pieces, stage by stage."""

    path = "3d"

    def __init__(self, bounds: Bounds, cfg: RunConfig, facts: LogFacts,
                 attachments: dict[str, bytes], run: RunContext) -> None:
        self.bounds, self.cfg, self.facts, self.attachments, self.run = \
            bounds, cfg, facts, attachments, run
        self.r = cfg.finger_radius
        self.meshes: tuple[trimesh.Trimesh, ...] = ()  # (inner, outer) to cage, as written
        self.folder = run.tmp / "bounds"  # where those meshes are written
        self.family: ShapeFamily | None = None
        self.family_map: CageMap | None = None
        self.inner_map: CageMap | None = None

    def family_stages(self) -> tuple[Stage, ...]:
        return (("cspace", self.cspace), ("simplify", self.simplify))

    def _solve(self, family: ShapeFamily) -> CageMap:
        cfg = self.cfg
        return cage(family, cfg.fingers, cfg.dispersion, cfg.ceiling,
                    SolverOptions(rel_tol=cfg.rel_tol), margin=cfg.margin)

    def cspace(self) -> None:
        """The meshes to cage: the bounds, or C⁻/C⁺ for spheres of radius r (cspace/)."""
        r, run, bounds = self.r, self.run, self.bounds
        run.record(caging_space=CagingSpaceRecord("3d", 3),
                   finger_radius=FingerRadiusRecord(r, self.cfg.sources["finger_radius"],
                                                    FINGER_MODEL["3d"]))
        if r == 0:
            if not bounds.inner.mask.any():
                raise InvalidInput("P⁻ is empty in 3D")
            self.meshes = (bounds.inner.mesh(), bounds.outer.mesh())
            return
        from scan2cage.perception.cspace_volume import dilate_volume_bounds
        from scan2cage.report.bounds_files import write_bounds

        cb = dilate_volume_bounds(bounds, r, bounds.surface)
        run.record(cspace=cb.stats.get("cspace"))
        skipped = (cb.stats.get("cspace") or {}).get("skipped_contradicting_outer_bound", 0)
        if skipped:
            run.warn("cspace", f"{skipped} surface element(s) would put C⁻ outside C⁺ and "
                               "were left out: the scan contradicts surface_continuity there")
        if not cb.inner.mask.any():
            raise InvalidInput(f"C⁻ is empty in 3D for finger radius {r} m")
        self.folder = write_bounds(cb, run.tmp / "cspace")
        self.meshes = (cb.inner.mesh(), cb.outer.mesh())

    def simplify(self) -> None:
        """CoACD pieces of the bounds (r = 0); for r > 0, C⁻ pieces of the C⁻ mesh and C⁺
        the P⁺ pieces grown by r (``cspace_family_from_meshes``: no CoACD on a dilated mesh)."""
        from scan2cage.geometry.simplify import SimplifyOptions, family_from_meshes

        opts = SimplifyOptions(**self.cfg.mesh_options())
        inner_ply, outer_ply = self.folder / "inner.ply", self.folder / "outer.ply"
        if self.r == 0:
            with _naming([inner_ply, outer_ply]):  # errors name the files, as `cage` would
                family = family_from_meshes(*self.meshes, opts,
                                            sources=(str(inner_ply), str(outer_ply)))
        else:
            from scan2cage.perception.cspace_volume import cspace_pieces

            family = cspace_pieces(self.bounds, *self.meshes, self.r, opts,
                                   (str(inner_ply), str(self.run.tmp / "bounds" / "outer.ply")))
        if family.notes.get("outer", {}).get("method", "").startswith("CoACD"):
            self.run.warn("simplify", "C⁻ reaches outside P⁺ ⊕ B(r) (grown pieces): C⁺ was "
                                      "simplified from the voxel C⁺ mesh instead")
        inner_m3, outer_m3 = self.bounds.inner.measure, self.bounds.outer.measure
        self.run.record(family=FamilyRecord({
            "inner_pieces": len(family.inner), "outer_pieces": len(family.outer),
            "inner_volume_m3": inner_m3, "outer_volume_m3": outer_m3,
            "bound_gap": (1 - inner_m3 / outer_m3) if outer_m3 > 0 else None,
            "notes": family.notes}))
        self.family = family

    def cage(self) -> None:
        """The family's caging sets; cagemap.npz."""
        self.family_map = self._solve(self.family)
        warn_pruned(self.family_map, self.run)
        save_cagemap(self.family_map, self.run.tmp / "cagemap.npz")

    def cage_inner(self) -> None:
        """The family's inner pieces alone; records both maps' caging sets."""
        self.inner_map = self._solve(_inner_only(self.family))
        self.run.record(cage=CageRecord(SetsSummary.of(self.family_map, self.family.outer),
                                        SetsSummary.of(self.inner_map),
                                        self.family_map.stats["cells"]))

    def audit(self) -> None:
        """The 3D audit (:mod:`scan2cage.app.audit_spatial`): T = pieces proved inside the
        truth (⊕ B(r), inscribed, for fingers of radius r)."""
        truth = check_truth(lambda: _truth_solid(self.attachments, self.bounds.roi),
                            self.facts, self.cfg,
                            self.run)
        if truth is None:
            return
        from scan2cage.app.audit_spatial import audit_spatial
        from scan2cage.geometry.simplify import SimplifyOptions, family_from_meshes

        cfg, r = self.cfg, self.r

        def solve_truth() -> CageMap:
            t = _inner_only(family_from_meshes(
                truth, opts=SimplifyOptions(**cfg.mesh_options())))
            if r > 0:
                from scan2cage.geometry.cspace_mesh import dilate_family

                t = _inner_only(dilate_family(t, r, max_facets=cfg.max_facets))
            return self._solve(t)

        declared = (self.facts.generation or {}).get("assumptions") or {}
        audit = audit_spatial(
            self.family_map, truth, self.family, (self.bounds.inner, self.bounds.outer),
            self.bounds.roi, solve_truth,
            surface_tolerance=float(declared.get("surface_tolerance_m", 0.0)),
            samples=cfg.audit_samples, finger_radius=r)
        self.run.record(audit=audit)
        if not audit.passed:
            self.run.warn("audit", failure_summary(audit.to_dict()))

    def figures(self) -> None:
        """caging_sets.png and inner_caging_sets.png (3D views)."""
        from scan2cage.report.plot_spatial import plot_caging_sets_3d

        title, cage_record = f"{self.cfg.fingers} fingers", self.run.result.cage
        plot_caging_sets_3d(self.run.tmp / "caging_sets.png", self.family,
                            self.family_map.caging_sets,
                            title=f"family P⁻ ⊆ P ⊆ P⁺, {title}: {cage_record.family.count} "
                                  "caging sets")
        plot_caging_sets_3d(self.run.tmp / "inner_caging_sets.png", _inner_only(self.family),
                            self.inner_map.caging_sets,
                            title=f"P⁻ alone, {title}: {cage_record.inner.count} caging sets")
