"""What one run carries between its stages, and the interface of the caging spaces.

A :class:`CagingSpace` is where the fingers are caged — the plane of a 2D log,
a slice of 3D bounds, or 3D itself — as the stages :data:`STAGES` a run goes
through after the bounds: the family (``slice``, ``cspace``, ``simplify``), the
caging sets of the family and of P⁻ alone, the audit and the figures. The
pipeline runs them in one loop (:func:`run_stages`); a :class:`RunContext`
times each, shows progress, collects the warnings and the typed result.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import trimesh

from scan2cage.app.config import LogFacts, RunConfig
from scan2cage.app.progress import StageProgress
from scan2cage.app.result import RunResult, RunWarning
from scan2cage.cage.cagemap import CageMap
from scan2cage.perception.bounds import Bounds

__all__ = ["FINGER_MODEL", "STAGES", "CagingSpace", "RunContext", "Stage", "check_truth",
           "run_stages", "space_stages", "truth_in_roi", "warn_pruned"]

STAGES = ("ingest", "bounds", "slice", "cspace", "simplify", "cage", "cage_inner", "audit",
          "figures", "report")
#: What a finger of radius r is in each caging space, for the result and the report.
FINGER_MODEL = {"plane": "discs of radius r in the scan plane",
                "slice": "vertical cylinders of radius r through the slab",
                "3d": "spheres of radius r"}

Stage = tuple[str, Callable[[], None]]


class CagingSpace(Protocol):
    """One place to cage in; each stage records its part of the result in the context."""

    path: str  # "plane", "slice" or "3d"

    def family_stages(self) -> tuple[Stage, ...]:
        """The stages from the bounds to the family caged (named as in STAGES)."""

    def cage(self) -> None:
        """The family's caging sets."""

    def cage_inner(self) -> None:
        """P⁻ alone's caging sets (the answer if P⁻ were the exact shape)."""

    def audit(self) -> None:
        """Every claim and bound checked against the log's ground truth, if it has one."""

    def figures(self) -> None:
        """The PNGs of the family and its caging sets."""


def space_stages(space: CagingSpace) -> tuple[Stage, ...]:
    """All stages of ``space``, in order."""
    return (*space.family_stages(), ("cage", space.cage), ("cage_inner", space.cage_inner),
            ("audit", space.audit), ("figures", space.figures))


@dataclass
class RunContext:
    """One run on its way: its folder, progress, timings, warnings and the result so far
    (each stage replaces the frozen result with its part added: :meth:`record`)."""

    tmp: Path
    progress: StageProgress
    result: RunResult
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[RunWarning] = field(default_factory=list)
    bounds: Bounds | None = None  # the carved bounds, for scene.mcap's 3D unknown and surface
    threads: int | None = None  # the multi-view thread pools' size (None: every CPU)

    def stage(self, name: str, work: Callable[[], Any], where: str = "") -> Any:
        """Run one stage: shown, timed (seconds summed under ``name``)."""
        self.progress.start(name, where)
        t0 = time.perf_counter()
        try:
            return work()
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
            self.progress.done()

    def warn(self, stage: str, message: str) -> None:
        self.warnings.append(RunWarning(stage, message))

    def record(self, **parts: Any) -> None:
        """Add ``parts`` (fields of RunResult) to the result."""
        self.result = replace(self.result, **parts)

    def mark(self) -> tuple[RunResult, frozenset[str]]:
        """Where an attempt that may be given up starts (:meth:`give_up`)."""
        return self.result, frozenset(self.timings)

    def give_up(self, mark: tuple[RunResult, frozenset[str]], suffix: str) -> None:
        """Forget what the stages since ``mark`` recorded; keep their timings as
        ``NAME + suffix`` and their warnings (they say what happened)."""
        self.result, before = mark
        for name in [n for n in self.timings if n not in before]:
            self.timings[name + suffix] = self.timings.pop(name)


def run_stages(run: RunContext, stages: tuple[Stage, ...], where: str) -> None:
    """The one loop over a caging space's stages."""
    for name, work in stages:
        run.stage(name, work, where)


def warn_pruned(cm: CageMap, run: RunContext) -> None:
    """Roadmap vertices the dispersion ceiling left out: their answer is only "≥ ceiling"."""
    pruned = cm.stats.get("pruned", {}).get("vertices", {}).get("ceiling", 0)
    if pruned:
        run.warn("cage", f"{pruned} of {cm.stats.get('vertices_total', '?')} roadmap vertices "
                         f"pruned by the dispersion ceiling (their formations are reported as "
                         f"'≥ ceiling', not solved)")


def truth_in_roi(mesh: trimesh.Trimesh, roi: Sequence[float]) -> trimesh.Trimesh:
    """The bodies of a 3D ground truth whose box meets the 3D ``roi``.

    A scene of separate objects has their union as its truth, and each object is bounded
    in its own ROI (``batch``, ``--object K``): its audit is against its own body. A body
    the ROI only cuts is kept whole, so a ROI that misses part of its object still fails
    the audit.
    """
    bodies = mesh.split(only_watertight=False)
    lo, hi = np.asarray(roi[:3], dtype=float), np.asarray(roi[3:], dtype=float)
    kept = [b for b in bodies if np.all(b.bounds[0] <= hi) and np.all(b.bounds[1] >= lo)]
    if not kept or len(kept) == len(bodies):
        return mesh
    return trimesh.util.concatenate(kept)


def check_truth(load: Callable[[], Any], facts: LogFacts, cfg: RunConfig,
                run: RunContext) -> Any:
    """The true shape ``load`` gives, if an audit is asked for and it may be audited against
    (the log has one, in the bounds' frame), else None, with a warning when one was due."""
    if not cfg.audit:
        return None
    truth = load()
    if truth is None:
        if facts.generation is not None:
            run.warn("audit", "no usable ground truth attached: no soundness audit")
        return None
    truth_frame = (facts.generation or {}).get("ground_truth", {}).get("frame")
    frame = run.result.bounds.fixed_frame if run.result.bounds else None
    if truth_frame is not None and truth_frame != frame:
        run.warn("audit", f"bounds are in frame {frame!r}, the ground truth "
                          f"in {truth_frame!r}: no soundness audit")
        return None
    return truth
