"""One log → one result folder: ingest → bounds → one caging space's stages → report.

``run_object`` probes the log once, carves its bounds, then runs the stages of
one caging space (:class:`~scan2cage.app.run_context.CagingSpace`): the plane
of a 2D log or, for 3D bounds, 3D (:mod:`~scan2cage.app.space_spatial`) — a
slice (:mod:`~scan2cage.app.space_planar`) when the 3D family or its caging
fails, or when asked. Each stage adds its part to a typed
:class:`~scan2cage.app.result.RunResult`, written as ``result.json`` at the end
(each parameter and assumption with its source, the fingerprint, timings per
stage, the warnings). The folder is written into a temporary sibling renamed
into place at the end, so an interrupted run never leaves a half-written
result. A log that cannot be processed gives a *failure result* (status
``failed``, the error, a report page) rather than an exception, so a batch
can go on.

The family is caged beside P⁻ alone (the answer if P⁻ were the exact shape),
which shows what the uncertainty costs. Synthetic logs carry their true
shape, and the audit (:mod:`scan2cage.app.audit`) checks every claim
against it.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import traceback
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from scan2cage.app.config import LogFacts, RunConfig, resolve_config
from scan2cage.app.fingerprint import fingerprint, scan2cage_version
from scan2cage.app.probe import probe_log
from scan2cage.app.progress import StageProgress
from scan2cage.app.result import (
    RESULT_SCHEMA,
    BoundsRecord,
    LogRecord,
    RunError,
    RunResult,
)
from scan2cage.app.run_context import STAGES, RunContext, run_stages, space_stages
from scan2cage.app.space_planar import PlanarSpace
from scan2cage.app.space_spatial import SpatialSpace
from scan2cage.errors import Scan2CageError
from scan2cage.output import commit_dir, json_default, make_temp_dir, write_error
from scan2cage.perception.bounds import Bounds

__all__ = ["RESULT_SCHEMA", "STAGES", "run_object"]

#: The 3D stages that may fail on degenerate bounds (the pipeline then cages a slice).
_SPATIAL_ATTEMPT = ("cspace", "simplify", "cage")


def _bounds_stage(log_path: Path, cfg: RunConfig, facts: LogFacts, run: RunContext) -> Bounds:
    """Carve the bounds, write them (bounds/), and turn what ingest skipped into warnings."""
    from scan2cage.bounds_any import bounds_from_log
    from scan2cage.report.bounds_files import write_bounds

    def work() -> Bounds:
        b = bounds_from_log(log_path, cfg.fixed_frame, cfg.roi, cfg.assumptions,
                            topics=cfg.topics, max_range=cfg.max_range,
                            max_tf_gap=cfg.max_tf_gap,
                            z_cut=cfg.z_cut if facts.dimension == 3 else None,
                            scene_object=cfg.scene_object, kind=facts.kind,
                            threads=run.threads)
        write_bounds(b, run.tmp / "bounds")
        return b

    bounds = run.bounds = run.stage("bounds", work)
    ingest = bounds.stats.get("ingest", {})
    run.record(bounds=BoundsRecord(ingest, bounds.stats.get("fixed_frame"),
                                   {k: v for k, v in bounds.stats.items() if k != "ingest"}))
    for reason, count in sorted(ingest.get("messages_skipped", {}).items()):
        run.warn("ingest", f"skipped {count} message(s): {reason}")
    for topic, why in sorted(ingest.get("ignored_topics", {}).items()):
        run.warn("ingest", f"topic {topic} not read: {why}")
    for warning in ingest.get("warnings", []):
        run.warn("ingest", warning)
    params = ingest.get("parameters", {})
    log_record = run.result.log_record
    if log_record.parameters["max_tf_gap"]["value"] is None and "tf_max_gap_ns" in params:
        gaps = params["tf_max_gap_ns"] or {}  # the value derived per /tf edge, in seconds
        derived = {"value": {edge: ns / 1e9 for edge, ns in gaps.items()},
                   "source": params["tf_max_gap_source"]}
        run.record(log_record=replace(log_record, parameters={**log_record.parameters,
                                                              "max_tf_gap": derived}))
    if ingest.get("damage"):
        run.warn("ingest", f"the log is damaged: {ingest['damage']}")
    return bounds


def _pipeline(log_path: Path, run: RunContext, settings: dict[str, Any]) -> None:
    """Probe, bounds, then the stages of one caging space: 3D (unless asked for the plane),
    falling back to a slice when the 3D family or its caging fails, or (space ``auto``)
    when 3D finds no caging set for the family; a 2D log's plane."""
    facts, attachments = run.stage("ingest", lambda: probe_log(log_path, settings))
    cfg = resolve_config(settings, facts)
    run.record(log_record=LogRecord(facts.dimension, facts.kind, facts.generation is not None,
                                    cfg.parameters(), cfg.assumption_records()))
    if facts.dimension == 2 and cfg.z_cut is not None:
        run.warn("bounds", f"z_cut = {cfg.z_cut} ignored: the log is 2D")
    bounds = _bounds_stage(log_path, cfg, facts, run)
    attempt: dict[str, Any] | None = None
    if bounds.dimension == 3 and cfg.space != "plane":
        spatial = SpatialSpace(bounds, cfg, facts, attachments, run)
        stages = space_stages(spatial)
        mark = run.mark()
        try:
            run_stages(run, tuple(s for s in stages if s[0] in _SPATIAL_ATTEMPT), "3d")
        except (Scan2CageError, ValueError) as exc:  # bad or degenerate input, not bugs
            if cfg.space == "3d":
                raise
            _forget_3d(run, mark)
            run.warn("cage", f"3D caging did not run ({type(exc).__name__}: {exc}); caged in "
                             f"the plane at a height instead")
            attempt = {"outcome": f"did not run ({type(exc).__name__}: {exc})"}
        else:
            if cfg.space == "3d" or spatial.family_map.caging_sets:
                run_stages(run, tuple(s for s in stages if s[0] not in _SPATIAL_ATTEMPT), "3d")
                return
            attempt = _no_3d_cage(spatial, run, mark)
    space = PlanarSpace("slice" if bounds.dimension == 3 else "plane", bounds, cfg, facts,
                        attachments, run, attempt_3d=attempt)
    run_stages(run, space_stages(space), space.path)


def _forget_3d(run: RunContext, mark: tuple[RunResult, frozenset[str]]) -> None:
    """Drop what the 3D attempt recorded and wrote (its C-space files, its cage map)."""
    run.give_up(mark, "_3d_attempt")
    shutil.rmtree(run.tmp / "cspace", ignore_errors=True)
    (run.tmp / "cagemap.npz").unlink(missing_ok=True)


def _no_3d_cage(spatial: SpatialSpace, run: RunContext,
                mark: tuple[RunResult, frozenset[str]]) -> dict[str, Any]:
    """3D caging found no caging set for the family: forget its result (its 3D files too),
    say so, and return what it found for the slice's record."""
    before = set(mark[1])
    spent = sum(t for name, t in run.timings.items() if name not in before)
    family = spatial.family
    attempt = {"outcome": "no caging set for the family", "caging_sets": 0,
               "cells": spatial.family_map.stats.get("cells"),
               "inner_pieces": len(family.inner), "outer_pieces": len(family.outer),
               "time_s": spent}
    _forget_3d(run, mark)
    run.warn("cage", f"3D caging found no formation of {spatial.cfg.fingers} fingers that cages "
                     f"every shape of the family ({attempt['cells']} cells, "
                     f"{attempt['inner_pieces']} inner / {attempt['outer_pieces']} outer pieces, "
                     f"{spent:.0f} s); the answer below is the slice's, and it holds for planar "
                     "motion only: the object staying on the table, the fingers vertical "
                     "cylinders through the slab")
    return attempt


def _progress_mode(progress: bool | str) -> str:
    return {True: "bar", False: "none"}.get(progress, progress)  # type: ignore[call-overload]


def run_object(log_path: str | os.PathLike[str], out_dir: str | os.PathLike[str],
               settings: dict[str, Any], *, name: str | None = None,
               progress: bool | str = False, fp: dict[str, str] | None = None,
               failure_dir: str | os.PathLike[str] | None = None,
               threads: int | None = None) -> RunResult:
    """Run the pipeline on one log and write ``out_dir`` (replaced atomically); the result.

    ``progress``: ``"bar"`` (or True), ``"lines"`` (one line per stage on stderr) or
    ``"none"`` (False). ``fp``: the log's fingerprint when the caller has already taken it
    (a batch does). ``failure_dir``: where a failure result goes instead (``run`` keeps an
    earlier good result in ``out_dir``); the caller checks both folders first
    (``prepare_output_dir``). ``threads``: the multi-view thread pools' size (None: every
    CPU).

    Errors become a failure result (``status`` = ``failed``) with the error's type and
    message; KeyboardInterrupt leaves the previous ``out_dir`` untouched.
    """
    from scan2cage.report.object_report import write_object_report

    log_path, out = Path(log_path), Path(out_dir)
    t0 = time.perf_counter()
    bar = StageProgress("run", STAGES, _progress_mode(progress), desc=log_path.name)
    tmp = make_temp_dir(out)
    try:  # from here on, an interrupt (Ctrl-C) removes tmp
        run = RunContext(tmp, bar, RunResult(
            object=name or log_path.stem, log=str(log_path),
            fingerprint=fp or fingerprint(log_path, settings), settings=settings,
            scan2cage_version=scan2cage_version()), threads=threads)
        try:
            _pipeline(log_path, run, settings)
            from scan2cage.report.scene_mcap import write_scene_mcap

            write_scene_mcap(tmp / "scene.mcap", run.result.to_json(), tmp, run.bounds)
            audit = run.result.audit
            run.record(status="audit_failed" if audit and not audit.passed else "ok")
        except Exception as exc:  # a failure row, whatever broke; KeyboardInterrupt passes
            run.record(status="failed", error=RunError(
                type(exc).__name__, str(exc), isinstance(exc, Scan2CageError),
                traceback.format_exc()))
        run.record(warnings=tuple(run.warnings),
                   files=tuple(sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*")
                                      if p.is_file())),
                   timings_s=dict(run.timings), run_time_s=time.perf_counter() - t0)
        page = run.result.to_json()
        run.stage("report", lambda: write_object_report(tmp, page))
        run.record(timings_s=dict(run.timings))
        (tmp / "result.json").write_text(json.dumps(_finite(run.result.to_json()), indent=1,
                                                    default=json_default) + "\n")
        failed = run.result.status == "failed" and failure_dir is not None
        commit_dir(tmp, Path(failure_dir) if failed else out, "run")
    except OSError as exc:  # a full disk while writing the report or result.json
        shutil.rmtree(tmp, ignore_errors=True)
        raise write_error(out, exc) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        bar.close()
    return run.result


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON has no inf or NaN)."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float | np.floating) and not np.isfinite(obj):
        return None
    return obj


