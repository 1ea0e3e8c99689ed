"""The dataset page ``index.html`` (+ ``summary.csv``, ``summary.json``) over a batch's results.

One row per object found in ``OUT/objects/*/result.json``: dimension, views,
caging sets, best margin, bound gap, the audit's yield (for a synthetic log: how
many of the true shape's caging sets hold a family caging set, and the largest
share of a true set's margin the family keeps), run time, status (failure rows
carry their error), a link to the object's page. The table sorts by a click on
its header (a few lines of inline JS); two plots summarise the set: margin
against bound gap, and run time against cells. Static files only.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from scan2cage.report.htmlpage import Raw, esc, fmt, page, table
from scan2cage.report.verdict import audit_verdict, failure_summary

__all__ = ["COLUMNS", "SUMMARY_SCHEMA", "load_rows", "result_problem", "summary_row",
           "write_dataset_report"]

SUMMARY_SCHEMA = "scan2cage.dataset/1"
_NOTE_CHARS = 70  # the table shows this much of an error; the failure list all of it
#: (key, header, numeric) of the table and of summary.csv, in order.
COLUMNS = (
    ("object", "object", False),
    ("dimension", "dimension", True),
    ("caged", "caged in", False),
    ("views", "views", True),
    ("caging_sets", "caging sets", True),
    ("inner_caging_sets", "sets for P⁻ alone", True),
    ("best_margin", "best margin (m²)", True),
    ("bound_gap", "bound gap", True),
    ("true_sets", "true caging sets", True),
    ("true_sets_found", "true sets found", True),
    ("margin_kept", "margin kept", True),
    ("cells", "cells", True),
    ("run_time_s", "run time (s)", True),
    ("audit", "audit", False),
    ("status", "status", False),
    ("note", "error / note", False),
)

_SORT_JS = """
document.querySelectorAll('table.sortable th').forEach(function (th, col) {
  th.addEventListener('click', function () {
    var body = th.closest('table').tBodies[0], rows = Array.from(body.rows);
    var dir = th.dataset.dir === 'asc' ? -1 : 1; th.dataset.dir = dir > 0 ? 'asc' : 'desc';
    var key = function (r) { var v = r.cells[col].dataset.v; var n = parseFloat(v);
      return isNaN(n) ? v : n; };
    rows.sort(function (a, b) { var x = key(a), y = key(b);
      if (typeof x !== typeof y) { return (typeof x === 'number' ? -1 : 1) * dir; }
      return (x < y ? -1 : x > y ? 1 : 0) * dir; });
    rows.forEach(function (r) { body.appendChild(r); });
  });
});
"""


def summary_row(doc: dict[str, Any], link: str) -> dict[str, Any]:
    """The dataset-table row of one result document; ``link`` is its report page."""
    space = doc.get("caging_space") or {}
    caged = {"plane": "plane", "3d": "3D",
             "slice": f"slice z={fmt(space.get('z_m'))}"}.get(space.get("path"), "–")
    audit = doc.get("audit")
    err = doc.get("error") or {}
    note = f"{err['type']}: {err['message']}" if err else ""
    if audit and not audit["passed"]:

        note = failure_summary(audit)
    return {
        "object": doc.get("object"),
        "dimension": doc.get("dimension"),
        "caged": caged,
        "views": (doc.get("ingest") or {}).get("messages_used_total"),
        "caging_sets": (doc.get("cage") or {}).get("count"),
        "inner_caging_sets": (doc.get("cage_inner") or {}).get("count"),
        "best_margin": (doc.get("cage") or {}).get("best_margin"),
        "bound_gap": (doc.get("family") or {}).get("bound_gap"),
        "true_sets": audit.get("true_sets") if audit else None,
        "true_sets_found": audit.get("true_sets_found") if audit else None,
        "margin_kept": _best_margin_kept(audit),
        "cells": doc.get("cells"),
        "run_time_s": doc.get("run_time_s"),
        "audit": None if not audit else audit_verdict(audit),
        "status": doc.get("status"),
        "note": note,
        "report": link,
        "log": doc.get("log"),
        "fingerprint": (doc.get("fingerprint") or {}).get("digest"),
    }


def _best_margin_kept(audit: dict[str, Any] | None) -> float | None:
    """The largest share of a true caging set's margin a family set keeps (None: none found).

    >>> _best_margin_kept({"margin_kept": {"0": 0.25, "3": 0.5}}), _best_margin_kept(None)
    (0.5, None)
    """
    kept = [float(v) for v in ((audit or {}).get("margin_kept") or {}).values()
            if math.isfinite(float(v))]  # inf: a true set of margin 0, no share to state
    return max(kept) if kept else None


_SECTIONS = ("caging_space", "audit", "error", "ingest", "cage", "cage_inner", "family",
             "fingerprint")
_NUMBERS = {"dimension": (), "cells": (), "run_time_s": (), "ingest": ("messages_used_total",),
            "cage": ("count", "best_margin"), "cage_inner": ("count",),
            "family": ("bound_gap",), "audit": ("true_sets", "true_sets_found")}


def result_problem(doc: Any) -> str | None:
    """What keeps ``doc`` (a parsed result.json) from being a result document, or None.

    Only what the dataset row reads is checked: its sections are objects, its figures
    numbers, its status one of ok / failed / audit_failed.
    """
    if not isinstance(doc, dict):
        return f"holds a JSON {type(doc).__name__}, expected an object"
    if doc.get("status") not in ("ok", "failed", "audit_failed"):
        return f"status {doc.get('status')!r}, expected ok, failed or audit_failed"
    for key in _SECTIONS:
        if doc.get(key) is not None and not isinstance(doc[key], dict):
            return f"{key!r} is a JSON {type(doc[key]).__name__}, expected an object"
    for key, inner in _NUMBERS.items():
        for where, value in ([(key, doc.get(key))] if not inner else
                             [(f"{key}.{k}", (doc.get(key) or {}).get(k)) for k in inner]):
            if value is not None and (not isinstance(value, int | float)
                                      or isinstance(value, bool)):
                return f"{where} is {value!r}, expected a number"
    if doc.get("audit") and not isinstance(doc["audit"].get("passed"), bool):
        return "audit.passed is missing or not true/false"
    kept = (doc.get("audit") or {}).get("margin_kept")
    if kept is not None and not (isinstance(kept, dict) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in kept.values())):
        return "audit.margin_kept is not an object of numbers"
    err = doc.get("error")
    if err and not (isinstance(err.get("type"), str) and isinstance(err.get("message"), str)):
        return "error has no type and message"
    return None


def _damaged_row(path: Path, link: str, problem: str) -> dict[str, Any]:
    """The failure row of an object whose result.json cannot be used."""
    row = {key: None for key, _, _ in COLUMNS}
    return {**row, "object": path.parent.name, "caged": "–", "status": "failed",
            "note": f"damaged result: {path.parent.name}/result.json {problem}",
            "report": link, "log": None, "fingerprint": None}


def load_rows(out_dir: str | Path) -> list[dict[str, Any]]:
    """Rows of every ``objects/*/result.json`` under ``out_dir``, sorted by object.

    A result.json that cannot be read or is not a result document becomes a failure row
    saying why: an object is never dropped from the report.
    """
    out = Path(out_dir)
    rows = []
    for path in sorted((out / "objects").glob("*/result.json")):
        name = path.parent.name
        link = f"objects/{name}/report.html"
        try:
            doc = json.loads(path.read_bytes())
            problem = result_problem(doc)
        except OSError as exc:
            problem = f"cannot be read ({exc.strerror})"
        except (ValueError, RecursionError) as exc:  # RecursionError: absurdly deep nesting
            problem = f"is not valid JSON ({str(exc) or type(exc).__name__})"
        if problem is None:
            try:
                rows.append(summary_row(doc, link))
                continue
            except (KeyError, TypeError, AttributeError, ValueError) as exc:  # deeper fields
                problem = f"lacks a result's fields ({type(exc).__name__}: {exc})"
        if not (out / link).is_file():
            link = f"objects/{name}/result.json"
        rows.append(_damaged_row(path, link, problem))
    return sorted(rows, key=lambda r: str(r["object"]))


def _plot(path: Path, rows: list[dict[str, Any]], x: str, y: str, xlabel: str, ylabel: str,
          title: str, logy: bool = False) -> None:
    import matplotlib  # here, not at the top: a batch's parent process starts faster

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 4.0))
    for dim, marker in ((2, "o"), (3, "s")):
        pts = [(r[x], r[y], r["object"]) for r in rows
               if r["dimension"] == dim and r[x] is not None and r[y] is not None]
        if pts:
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], marker=marker,
                       label=f"{dim}D log")
            for px, py, name in pts:
                ax.annotate(name, (px, py), fontsize=6, xytext=(3, 3),
                            textcoords="offset points")
    if logy and any(r[y] for r in rows if r[y]):
        ax.set_yscale("log")
    if not ax.collections:
        ax.text(0.5, 0.5, "no object to show", ha="center", va="center", transform=ax.transAxes)
    else:
        ax.legend(fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _cell(row: dict[str, Any], key: str) -> Raw:
    value = row[key]
    sort = value if isinstance(value, int | float) and not isinstance(value, bool) else (
        "" if value is None else str(value))
    if key == "object":
        text = f'<a href="{esc(row["report"])}">{esc(value)}</a>'
    elif key == "note" and len(str(value)) > _NOTE_CHARS:
        text = f'<span title="{esc(value)}">{esc(str(value)[:_NOTE_CHARS])}…</span>'
    elif key in ("status", "audit"):
        cls = {"ok": "ok", "pass": "ok", "no claim": "", "failed": "failed",
               "audit_failed": "failed", "FAIL": "failed"}.get(str(value), "")
        text = f'<span class="{cls}">{esc(fmt(value))}</span>'
    else:
        text = esc(fmt(value))
    return Raw(text, sort=str(sort))


def _table(rows: list[dict[str, Any]]) -> str:
    return table([h for _, h, _ in COLUMNS], ([_cell(r, k) for k, _, _ in COLUMNS] for r in rows),
                 numeric=[n for _, _, n in COLUMNS], attrs='class="sortable" id="objects"')


def write_dataset_report(out_dir: str | Path) -> Path:
    """Write ``index.html``, ``summary.csv``, ``summary.json`` and the plots; returns index."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = load_rows(out)
    totals = {"objects": len(rows),
              "ok": sum(r["status"] == "ok" for r in rows),
              "failed": sum(r["status"] == "failed" for r in rows),
              "audit_failed": sum(r["status"] == "audit_failed" for r in rows),
              "audited": sum(r["audit"] is not None for r in rows),
              "with_caging_sets": sum(bool(r["caging_sets"]) for r in rows),
              "true_sets": sum(r["true_sets"] or 0 for r in rows),
              "true_sets_found": sum(r["true_sets_found"] or 0 for r in rows),
              "run_time_s": sum(r["run_time_s"] or 0.0 for r in rows)}
    (out / "summary.json").write_text(json.dumps(
        {"schema": SUMMARY_SCHEMA, "totals": totals, "objects": rows}, indent=1,
        default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else str(v))
        + "\n")
    with open(out / "summary.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([k for k, _, _ in COLUMNS] + ["report"])
        for r in rows:
            writer.writerow(["" if r[k] is None else r[k] for k, _, _ in COLUMNS] + [r["report"]])
    _plot(out / "margin_vs_gap.png", rows, "bound_gap", "best_margin",
          "bound gap 1 − |P⁻|/|P⁺| of the caged family", "best margin d* − d (m²)",
          "margin against bound gap (objects with a caging set)")
    _plot(out / "time_vs_cells.png", rows, "cells", "run_time_s", "cells of the family's complex",
          "run time (s)", "run time against cells", logy=True)
    failed = [r for r in rows if r["status"] != "ok"]
    fail_html = ("<h2>Failures</h2><ul>" + "".join(
        f'<li><a href="{esc(r["report"])}">{esc(r["object"])}</a> ({esc(r["status"])}): '
        f"{esc(r['note'])}</li>" for r in failed) + "</ul>") if failed else ""
    body = (
        "<h1>scan2cage dataset report</h1>"
        f"<p>{totals['objects']} objects: {totals['ok']} ok, {totals['failed']} failed, "
        f"{totals['audit_failed']} failed the soundness audit ({totals['audited']} audited); "
        f"{totals['with_caging_sets']} with at least one caging set for the family; "
        f"yield: {totals['true_sets_found']} of the {totals['true_sets']} caging sets of the "
        "audited true shapes found; "
        f"{fmt(totals['run_time_s'])} s of run time in all. Click a column header to sort.</p>"
        + _table(rows)
        + "<p>Bound gap: the share of P⁺ not known to be object (0: the shape is known "
          "exactly). Margins are in squared metres (the dispersion's unit). Views: range "
          "messages (scans, depth images, clouds) or pictures used. Yield (synthetic logs, "
          "from the soundness audit): the true caging sets are those of the true shape "
          "(dilated by the finger radius) for the same fingers; a true set is found when a "
          "family caging set's representative lies in it; margin kept: the best ratio of a "
          "family set's margin to that of the true set it lies in.</p>"
        + fail_html
        + '<h2>Summary plots</h2><div class="side">'
          '<figure><img src="margin_vs_gap.png" alt="margin against bound gap"></figure>'
          '<figure><img src="time_vs_cells.png" alt="run time against cells"></figure></div>'
        + '<p>Also: <a href="summary.csv">summary.csv</a> · '
          '<a href="summary.json">summary.json</a></p>')
    index = out / "index.html"
    index.write_text(page("scan2cage dataset report", body, script=_SORT_JS))
    return index
