"""``report.html`` of one object: bounds, caging sets beside P⁻ alone, audit, assumptions, timings.

Built from the result document alone (and the PNGs next to it), as one
static page: images are relative links, nothing is loaded from elsewhere.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from scan2cage.perception.assumptions import MEANINGS
from scan2cage.report.htmlpage import Raw, esc, fmt, page, table
from scan2cage.report.verdict import VERDICT_MEANINGS, audit_verdict

__all__ = ["write_object_report"]

_SETS_SHOWN = 30


def _figure(files: set[str], src: str, caption: str) -> str:
    if src not in files:
        return ""
    return (f'<figure><a href="{esc(src)}"><img src="{esc(src)}" alt="{esc(caption)}"></a>'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def _header(doc: dict[str, Any]) -> str:
    status = doc.get("status", "?")
    space = doc.get("caging_space") or {}
    where = {"plane": "in the plane (2D log)", "3d": "in 3D",
             "slice": f"in the plane z = {fmt(space.get('z_m'))} m "
                      f"({esc(space.get('z_source', ''))})"}.get(space.get("path"), "–")
    rows = [("log", doc.get("log")), ("status", Raw(f'<span class="{esc(status)}">'
                                                     f"{esc(status)}</span>")),
            ("log dimension", doc.get("dimension")), ("caged", Raw(where)),
            ("fixed frame", doc.get("fixed_frame")),
            ("messages used", (doc.get("ingest") or {}).get("messages_used_total")),
            ("run time (s)", doc.get("run_time_s")),
            ("scan2cage", doc.get("scan2cage_version"))]
    return table(("", ""), rows, show_headers=False)


def _error(doc: dict[str, Any]) -> str:
    err = doc.get("error")
    if not err:
        return ""
    return (f'<h2>Error</h2><div class="error"><b>{esc(err["type"])}</b>: '
            f'{esc(err["message"])}</div>')


def _sets_table(sets: list[dict[str, Any]]) -> str:
    rows = []
    for s in sets[:_SETS_SHOWN]:
        ge = "≥ " if s["max_dispersion_at_least"] else ""
        rep = "; ".join(", ".join(f"{v:.4f}" for v in p) for p in s["representative"])
        rows.append((s["id"], Raw(esc(ge + fmt(s["max_dispersion"]))), s["min_dispersion"],
                     s["margin"], math.sqrt(max(s["margin"], 0.0)), s["vertices"], rep))
    more = (f"<p>… and {len(sets) - _SETS_SHOWN} more (all in result.json).</p>"
            if len(sets) > _SETS_SHOWN else "")
    return table(("set", "d* (max dispersion)", "d of representative", "margin d* − d",
                  "√margin (m)", "roadmap vertices", "representative (x, y per finger, m)"),
                 rows, numeric=(True, True, True, True, True, True, False)) + more


def _cage(doc: dict[str, Any], files: set[str]) -> str:
    fam, inner = doc.get("cage") or {}, doc.get("cage_inner") or {}
    if not fam and not inner:
        return ""
    params = doc.get("parameters") or {}
    fingers = (params.get("fingers") or {}).get("value")
    radius = doc.get("finger_radius") or {}
    what = (f"{esc(fingers)} fingers of radius {fmt(radius['value_m'])} m "
            f"({esc(radius.get('model', ''))}; dispersion of their centres)"
            if radius.get("value_m") else f"{esc(fingers)} point fingers")
    out = ["<h2>Caging sets</h2>",
           f"<p>{what}, {esc((params.get('dispersion') or {}).get('value'))}"
           " dispersion (squared metres); sets counted "
           f"{esc(fam.get('counted', 'up to relabelling the fingers'))}. A formation of a set "
           "cages <em>every</em> shape P with P⁻ ⊆ P ⊆ P⁺ while its dispersion stays below "
           "the set's d* and no finger enters P⁺.</p>"]
    cost = table(("", "family P⁻ ⊆ P ⊆ P⁺", "P⁻ alone (exact shape)"),
                 [("caging sets", fam.get("count"), inner.get("count")),
                  ("best margin (m²)", fam.get("best_margin"), inner.get("best_margin")),
                  ("cells", (fam.get("stats") or {}).get("cells"),
                   (inner.get("stats") or {}).get("cells")),
                  ("solve time (s)", (fam.get("stats") or {}).get("total_s"),
                   (inner.get("stats") or {}).get("total_s"))],
                 numeric=(False, True, True))
    out.append("<p>The cost of uncertainty: the same solver on P⁻ alone.</p>" + cost)
    out.append('<div class="side">'
               + _figure(files, "caging_sets.png", "family: representatives and margins")
               + _figure(files, "inner_caging_sets.png", "P⁻ alone")
               + "</div>")
    if fam.get("caging_sets"):
        out.append("<h3>Family caging sets</h3>" + _sets_table(fam["caging_sets"]))
    return "".join(out)


def _audit(doc: dict[str, Any], files: set[str]) -> str:
    a = doc.get("audit")
    if not a:
        note = "no ground truth in this log: no audit" if not doc.get("synthetic") else \
            "no audit ran (see the warnings)"
        return f"<h2>Soundness audit</h2><p>{esc(note)}.</p>" if doc.get("status") != \
            "failed" else ""
    short = audit_verdict(a)
    verdict = f"{short}: {VERDICT_MEANINGS[short]}"
    cls = {"pass": "ok", "FAIL": "failed"}.get(short, "")
    kept = ", ".join(f"set {k}: {fmt(v)}" for k, v in a["margin_kept"].items()) or "–"
    filled_note = " (holes filled, as caging sees them)"
    units = a.get("units", "m²")
    rows = [("verdict", Raw(f'<span class="{cls}">{verdict}</span>')),
            ("formations checked (representatives + samples)", a["formations_checked"]),
            ("formations breaking a claim", len(a["failures"])),
            *((f"{name} bounds{filled_note if name in a.get('holes_filled', ()) else ''}: "
               f"P⁻ outside the truth / truth outside P⁺ ({units})",
               f"{fmt(c['inner_outside_truth'])} / {fmt(c['truth_outside_outer'])}")
              for name, c in a["containment"].items()),
            (f"allowed ({units})", a["bounds_tolerance"]),
            ("bounds contain the truth", a["bounds_contain_truth"]),
            ("checked against", "the exact truth" if not a["truth_tolerance_m"] else
             f"the truth simplified inside by {fmt(a['truth_tolerance_m'])} m (a claim failing "
             f"there is checked on the exact truth: {a['rechecked_exact']} were)"),
            *((("claims the inner proxy of the truth could not confirm (not broken)",
                a["unconfirmed"]),) if a.get("units") == "m³" else ()),
            ("true caging sets", "not computed (no claim to check)" if a["true_sets"] is None
             else a["true_sets"]),
            ("true sets holding a family set (yield)",
             f"{a['true_sets_found']} ({fmt(a['yield'])})"),
            ("margin kept (family / true)", kept)]
    out = ["<h2>Soundness audit</h2>",
           "<p>Every formation the family reports as caging must cage the true shape, with a "
           "true d* no smaller than the family's (Lemma 1: P⁻ ⊆ P ⇒ d*<sub>P⁻</sub> ≤ "
           "d*<sub>P</sub>).</p>", table(("", ""), rows, show_headers=False)]
    if a["failures"]:
        out.append("<h3>Broken claims</h3>" + table(
            ("set", "kind", "claimed d*", "true d*", "true caging", "formation"),
            [(f["set"], f["kind"], f["claimed_max_dispersion"], f["true_max_dispersion"],
              f["true_caging"], str(f["formation"])) for f in a["failures"][:50]],
            numeric=(True, False, True, True, False, False)))
    out.append('<div class="side">' + _figure(files, "truth_caging_sets.png",
                                              "caging sets of the true shape") + "</div>")
    return "".join(out)


def _sourced(title: str, records: dict[str, Any], meanings: dict[str, str] | None = None) -> str:
    if not records:
        return ""
    if meanings is None:
        rows = [(k, Raw(f"<code>{esc(fmt(r['value']))}</code>"), r["source"])
                for k, r in records.items()]
        return f"<h2>{esc(title)}</h2>" + table(("name", "value", "source"), rows)
    rows = [(k, Raw(f"<code>{esc(fmt(r['value']))}</code>"), meanings.get(k, ""), r["source"])
            for k, r in records.items()]
    return f"<h2>{esc(title)}</h2>" + table(("name", "value", "meaning", "source"), rows)


def _dense(doc: dict[str, Any]) -> str:
    """Dense depth of a colour log: its assumptions, coverage, ε and what was dropped, and
    how much of the region stayed unknown."""
    bounds = doc.get("bounds") or {}
    dense = (bounds.get("multiview") or {}).get("dense")
    if not dense:
        return ""
    cover, eps = dense.get("coverage") or {}, dense.get("eps_m") or {}
    rows = [("views with depth, coverage of each view (min / median / max)",
             " / ".join(f"{100 * cover[k]:.1f} %" for k in ("min", "median", "max")
                        if k in cover) or "none"),
            ("pixels kept", f"{dense.get('pixels_kept', 0):,}"),
            *((f"dropped: {why}", f"{n:,}") for why, n in
              (dense.get("pixels_dropped") or {}).items()),
            ("ε of the kept pixels (p10 / p50 / p90 / max)",
             " / ".join(f"{1e3 * eps[k]:.2f} mm" for k in ("p10", "p50", "p90", "max")
                        if k in eps) or "none"),
            ("unknown fraction of the region (neither P⁻ nor carved free)",
             fmt(bounds.get("unknown_fraction")))]
    stated = "".join(f"<li>{esc(a)}</li>" for a in dense.get("assumptions") or [])
    return ("<h2>Dense depth from the colour views</h2>"
            + (f"<p>Each pixel's ε assumes:</p><ul>{stated}</ul>" if stated else "")
            + table(("", "value"), rows))


def _timings(doc: dict[str, Any]) -> str:
    t = doc.get("timings_s") or {}
    total = sum(t.values()) or 1.0
    rows = [(k, v, Raw(f'<span class="bar" style="width:{200 * v / total:.0f}px"></span> '
                       f"{100 * v / total:.0f} %")) for k, v in t.items()]
    return "<h2>Timings per stage</h2>" + table(("stage", "seconds", "share"), rows,
                                                numeric=(False, True, False))


def _warnings(doc: dict[str, Any]) -> str:
    w = doc.get("warnings") or []
    simplify = doc.get("simplify")
    extra = ""
    if simplify:
        extra = (f"<p>Simplification (τ = {fmt(simplify['tolerance_m'])} m): P⁻ "
                 f"{simplify['inner_vertices'][0]} → {simplify['inner_vertices'][1]} vertices, "
                 f"area {fmt(simplify['inner_area_m2'][0])} → "
                 f"{fmt(simplify['inner_area_m2'][1])} m² (hole-filled, then shrunk); P⁺ "
                 f"{simplify['outer_vertices'][0]} → {simplify['outer_vertices'][1]} vertices, "
                 f"area {fmt(simplify['outer_area_m2'][0])} → "
                 f"{fmt(simplify['outer_area_m2'][1])} m² (grown).</p>")
    notes = (doc.get("family") or {}).get("notes") or {}
    if "inner" in notes and "outer" in notes:  # 3D: CoACD pieces
        lost, gained = notes["inner"], notes["outer"]
        extra += (f"<p>Simplification (CoACD): P⁻ {lost['pieces']} convex pieces, "
                  f"{fmt(100 * lost['fraction_lost'])} % of its volume given up, largest gap "
                  f"between neighbouring P⁻ pieces inside the mesh "
                  f"{fmt(lost.get('largest_gap'))} m (a point finger passes through any gap); "
                  f"P⁺ {gained['pieces']} convex pieces, "
                  f"{fmt(100 * gained['fraction_gained'])} % of volume gained.</p>")
    stats = (doc.get("cage") or {}).get("stats") or {}
    if stats.get("vertices_pruned_by_ceiling"):
        extra += (f"<p>{stats['vertices_pruned_by_ceiling']} of {stats['vertices_total']} "
                  "roadmap vertices pruned by the dispersion ceiling.</p>")
    items = "".join(f"<li><b>{esc(x['stage'])}</b>: {esc(x['message'])}</li>" for x in w)
    return "<h2>Warnings</h2>" + (f"<ul>{items}</ul>" if items else "<p>none</p>") + extra


def _files(files: set[str]) -> str:
    links = " · ".join(f'<a href="{esc(f)}">{esc(f)}</a>' for f in sorted(files | {"result.json"})
                       if not f.endswith(".png"))
    return f"<h2>Files</h2><p>{links}</p>"


def write_object_report(folder: str | Path, doc: dict[str, Any]) -> Path:
    """Write ``folder/report.html`` from the result document ``doc``; returns its path."""
    folder = Path(folder)
    files = set(doc.get("files") or [])
    pictures = ('<div class="side">'
                + _figure(files, "family.png", "returns and bounds; the simplified family")
                + _figure(files, "bounds/bounds.png", "bounds as carved (grid)")
                + _figure(files, "slice/bounds.png", "the slice that was caged")
                + "</div>")
    body = (f"<h1>{esc(doc.get('object', '?'))}</h1>" + _header(doc) + _error(doc)
            + ("<h2>Observed points and bounds</h2>" + pictures if "family.png" in files or
               "bounds/bounds.png" in files else "")
            + _dense(doc) + _cage(doc, files) + _audit(doc, files)
            + _sourced("Assumptions the bounds rest on", doc.get("assumptions") or {},
                       MEANINGS)
            + _sourced("Parameters", doc.get("parameters") or {})
            + _timings(doc) + _warnings(doc) + _files(files))
    path = folder / "report.html"
    part = folder / ".report.html.part"  # replaced in one step: never a half-written page
    part.write_text(page(f"scan2cage: {doc.get('object', '?')}", body))
    os.replace(part, path)
    return path
