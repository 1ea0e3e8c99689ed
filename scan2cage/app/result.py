"""What ``run_object`` produces, as frozen records; ``RunResult.to_json`` is ``result.json``.

Each stage of a run sets its own part once (the log's facts, the bounds, the
caging space, the family, the caging sets, the audit); a failed run holds the
parts its stages reached, the error and the warnings. The JSON document is
made only at the edge, when result.json, the report page and scene.mcap are
written; readers of result.json (``report``, the dataset page) keep reading
the documents earlier versions wrote.

>>> r = RunResult(object="a", log="a.mcap", fingerprint={}, settings={}, status="failed",
...               error=RunError("InvalidInput", "a.mcap: no range data", True))
>>> doc = r.to_json()
>>> doc["status"], doc["error"]["message"], "cage" in doc
('failed', 'a.mcap: no range data', False)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from scan2cage.app.audit import AuditResult
from scan2cage.cage.cagemap import CageMap
from scan2cage.output import add_formations, caging_set_records

__all__ = ["RESULT_SCHEMA", "BoundsRecord", "CageRecord", "CagingSpaceRecord", "FamilyRecord",
           "FingerRadiusRecord", "LogRecord", "RunError", "RunResult", "RunWarning",
           "SetsSummary"]

RESULT_SCHEMA = "scan2cage.result/1"


@dataclass(frozen=True)
class RunWarning:
    """Something the user should know about the result, and the stage that found it."""

    stage: str
    message: str


@dataclass(frozen=True)
class RunError:
    """Why a run failed; ``expected``: a Scan2CageError (bad input), not a bug."""

    type: str
    message: str
    expected: bool
    traceback: str | None = None


@dataclass(frozen=True)
class LogRecord:
    """What the log is, and every parameter and assumption with its source."""

    dimension: int
    source_kind: str
    synthetic: bool
    parameters: dict[str, Any]
    assumptions: dict[str, Any]


@dataclass(frozen=True)
class BoundsRecord:
    """The ingest report, the fixed frame and the bounds' stats (without the ingest)."""

    ingest: dict[str, Any]
    fixed_frame: str | None
    stats: dict[str, Any]


@dataclass(frozen=True)
class CagingSpaceRecord:
    """Where the fingers were caged: ``plane`` (2D log), ``slice`` (a slab of 3D bounds at
    height ``z_m``, metres) or ``3d``."""

    path: str
    dimension: int
    z_m: float | None = None
    z_source: str | None = None
    thickness_m: float | None = None
    attempt_3d: dict[str, Any] | None = None  # a slice: what 3D caging found first, if tried

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"path": self.path, "dimension": self.dimension}
        if self.path != "3d":
            out.update(z_m=self.z_m, z_source=self.z_source)
        if self.path == "slice":
            out["thickness_m"] = self.thickness_m
            if self.attempt_3d is not None:
                out["attempt_3d"] = self.attempt_3d
        return out


@dataclass(frozen=True)
class FingerRadiusRecord:
    """The fingers' radius (metres), where it came from, and what a finger is there."""

    value_m: float
    source: str
    model: str


@dataclass(frozen=True)
class FamilyRecord:
    """The family the solver saw: its measures, and the 2D simplification (None in 3D)."""

    measures: dict[str, Any]
    simplify: dict[str, Any] | None = None


@dataclass(frozen=True)
class SetsSummary:
    """The caging sets of one map (as JSON records, with openings and inside formations)."""

    caging_sets: tuple[dict[str, Any], ...] = ()
    best_margin: float | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    opening_meaning: str | None = None
    counted: str | None = None
    tolerance: float | None = None

    @classmethod
    def of(cls, cm: CageMap | None, outer: Any = None) -> SetsSummary:
        """The summary of ``cm`` (None: nothing was caged); ``outer`` gives clearances."""
        if cm is None:
            return cls()
        return cls(tuple(caging_set_records(cm, outer)),
                   max((s.margin for s in cm.caging_sets), default=None), cm.stats,
                   cm.dispersion.opening_meaning,
                   "up to relabelling the fingers" if cm.symmetric else "per labelling",
                   cm.tolerance)

    @property
    def count(self) -> int:
        """How many caging sets."""
        return len(self.caging_sets)

    def to_dict(self) -> dict[str, Any]:
        sets = [dict(s) for s in self.caging_sets]
        if self.counted is None:  # nothing was caged
            return {"caging_sets": sets, "count": 0, "best_margin": None, "stats": {}}
        return {"caging_sets": sets, "count": self.count,
                "opening_meaning": self.opening_meaning, "best_margin": self.best_margin,
                "counted": self.counted, "stats": self.stats, "tolerance": self.tolerance}


@dataclass(frozen=True)
class CageRecord:
    """The family's caging sets, P⁻ alone's, and the family's cell count."""

    family: SetsSummary
    inner: SetsSummary
    cells: int


@dataclass(frozen=True)
class RunResult:
    """One run's result (module docstring); None marks a part the run did not reach.

    ``status``: ``ok``, ``audit_failed`` (a claim or bound broken by the truth) or
    ``failed`` (``error`` says why). ``audit`` is None also when no audit was due.
    """

    object: str
    log: str
    fingerprint: dict[str, Any]
    settings: dict[str, Any]
    scan2cage_version: str = "unknown"
    log_record: LogRecord | None = None
    bounds: BoundsRecord | None = None
    caging_space: CagingSpaceRecord | None = None
    finger_radius: FingerRadiusRecord | None = None
    cspace: dict[str, Any] | None = None  # stats of C⁻/C⁺ for fingers of radius > 0
    family: FamilyRecord | None = None
    cage: CageRecord | None = None
    audit: AuditResult | None = None
    status: str = "running"
    error: RunError | None = None
    warnings: tuple[RunWarning, ...] = ()
    files: tuple[str, ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)
    run_time_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``result.json`` document (schema ``scan2cage.result/1``), each caging set
        with its formation in the fixed frame (``output.caging_set_formation``)."""
        doc: dict[str, Any] = {"schema": RESULT_SCHEMA, "scan2cage_version": self.scan2cage_version,
                               "object": self.object, "log": self.log,
                               "fingerprint": self.fingerprint, "settings": self.settings}
        if self.log_record is not None:
            r = self.log_record
            doc.update(dimension=r.dimension, source_kind=r.source_kind, synthetic=r.synthetic,
                       parameters=r.parameters, assumptions=r.assumptions)
        if self.bounds is not None:
            doc.update(ingest=self.bounds.ingest, fixed_frame=self.bounds.fixed_frame,
                       bounds=self.bounds.stats)
        if self.caging_space is not None:
            doc["caging_space"] = self.caging_space.to_dict()
        if self.finger_radius is not None:
            f = self.finger_radius
            doc["finger_radius"] = {"value_m": f.value_m, "source": f.source, "model": f.model}
        if self.cspace is not None:
            doc["cspace"] = self.cspace
        if self.family is not None:
            doc.update(simplify=self.family.simplify, family=self.family.measures)
        if self.cage is not None:
            doc.update(cage=self.cage.family.to_dict(), cage_inner=self.cage.inner.to_dict(),
                       cells=self.cage.cells,
                       audit=self.audit.to_dict() if self.audit is not None else None)
            add_formations(doc)
        doc["status"] = self.status
        if self.error is not None:
            e = self.error
            doc["error"] = {"type": e.type, "message": e.message, "expected": e.expected,
                            **({"traceback": e.traceback} if e.traceback is not None else {})}
        doc.update(warnings=[{"stage": w.stage, "message": w.message} for w in self.warnings],
                   files=list(self.files), timings_s=dict(self.timings_s))
        if self.run_time_s is not None:
            doc["run_time_s"] = self.run_time_s
        return doc
