"""The dataset page in a real browser (headless Chromium): images load, the table sorts,
links resolve; ``scan2cage report`` rebuilds it from the results alone."""

from __future__ import annotations

import csv
import html
import json
import re
import shutil

import pytest
from app_helpers import (
    FAST,
    SAMPLE,
    chromium_dump,
    local_refs,
    write_dumbbell_log,
    write_truncated_log,
)

from scan2cage.app.batch import run_batch
from scan2cage.app.config import settings_from
from scan2cage.cli import main

PROBE = """
window.addEventListener('load', function () {
  var out = {images: Array.from(document.images).map(function (i) {
    return [i.getAttribute('src'), i.naturalWidth]; })};
  var ths = Array.from(document.querySelectorAll('#objects th'));
  var order = function () { return Array.from(document.querySelectorAll('#objects tbody tr'))
    .map(function (r) { return r.cells[0].textContent; }); };
  var click = function (name) { ths.find(function (th) { return th.textContent === name; })
    .click(); return order(); };
  out.initial = order();
  out.time_up = click('run time (s)');
  out.time_down = click('run time (s)');
  out.object_up = click('object');
  out.object_down = click('object');
  var pre = document.createElement('pre'); pre.id = 'probe';
  pre.textContent = JSON.stringify(out); document.body.appendChild(pre);
});
"""


@pytest.fixture(scope="module")
def batch_out(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    write_dumbbell_log(folder / "dumbbell.mcap")
    shutil.copy(SAMPLE / "star_ring6.mcap", folder)
    write_truncated_log(SAMPLE / "star_ring6.mcap", folder / "cut.mcap")
    out = folder.parent / "out"
    summary = run_batch(folder, out, settings_from({"voxel_size": FAST["voxel_size"]}), jobs=2)
    return out, summary


def test_the_page_renders_with_every_image_and_the_table_sorts(batch_out):
    out, _ = batch_out
    dom = chromium_dump(out / "index.html", PROBE)
    probe = json.loads(html.unescape(re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)[1]))
    assert {src for src, _ in probe["images"]} == {"margin_vs_gap.png", "time_vs_cells.png"}
    assert all(width > 0 for _, width in probe["images"]), probe["images"]  # none broken
    rows = json.loads((out / "summary.json").read_text())["objects"]
    by_time = [r["object"] for r in sorted(rows, key=lambda r: r["run_time_s"])]
    assert probe["time_up"] == by_time and probe["time_down"] == by_time[::-1]
    assert probe["time_down"] != probe["initial"]  # the click really reordered the rows
    names = sorted(r["object"] for r in rows)
    assert probe["initial"] == names == probe["object_up"]
    assert probe["object_down"] == names[::-1]


def test_every_link_resolves_to_a_file(batch_out):
    out, _ = batch_out
    index = (out / "index.html").read_text()
    refs = local_refs(index)
    assert {"summary.csv", "summary.json", "objects/dumbbell/report.html",
            "objects/cut/report.html", "objects/star_ring6/report.html"} <= set(refs)
    for ref in refs:
        assert (out / ref).is_file(), ref
        if ref.endswith("report.html"):  # and the object pages' own links
            page = out / ref
            for inner in local_refs(page.read_text()):
                assert (page.parent / inner).is_file(), (ref, inner)


def test_failure_rows_carry_their_error(batch_out):
    out, summary = batch_out
    index = (out / "index.html").read_text()
    cut = next(r for r in summary.rows if r["object"] == "cut")
    assert cut["status"] == "failed" and "damaged" in cut["note"]
    assert html.escape(cut["note"]) in index
    assert "<h2>Failures</h2>" in index


def test_report_rebuilds_the_page_from_the_results(batch_out, capsys, tmp_path):
    out, _ = batch_out
    for name in ("index.html", "summary.csv", "summary.json", "margin_vs_gap.png"):
        (out / name).unlink()
    assert main(["report", str(out)]) == 0
    assert "dataset report:" in capsys.readouterr().out
    rows = json.loads((out / "summary.json").read_text())["objects"]
    assert [r["object"] for r in rows] == ["cut", "dumbbell", "star_ring6"]
    assert (out / "margin_vs_gap.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "no objects/ folder" in capsys.readouterr().err


def test_the_table_states_the_audits_yield(batch_out):
    """Yield columns: the true shape's caging sets, how many a family set was found in, and the
    best share of a true set's margin kept, which is at most 1 (a family set lies inside the
    true set it is found in, Lemma 1, so its margin cannot be larger)."""
    out, _ = batch_out
    rows = {r["object"]: r for r in json.loads((out / "summary.json").read_text())["objects"]}
    audited = 0
    for name, row in rows.items():
        doc_path = out / "objects" / name / "result.json"
        audit = json.loads(doc_path.read_text()).get("audit") if row["status"] != "failed" \
            else None
        if not audit:
            assert row["true_sets"] is row["true_sets_found"] is row["margin_kept"] is None
            continue
        audited += 1
        assert row["true_sets"] == len(audit["true_stats"]["caging_sets"])
        assert row["true_sets_found"] == len(audit["margin_kept"]) <= row["true_sets"]
        if row["true_sets_found"]:
            assert row["caging_sets"] >= 1 and 0 < row["margin_kept"] <= 1 + 1e-9
        else:
            assert row["margin_kept"] is None
    assert audited >= 2  # the synthetic dumbbell and star_ring6
    assert rows["dumbbell"]["true_sets_found"] >= 1  # its precise scan cages the family
    with open(out / "summary.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert {"true_sets", "true_sets_found", "margin_kept"} <= set(header)
    index = (out / "index.html").read_text()
    found = sum(r["true_sets_found"] or 0 for r in rows.values())
    total = sum(r["true_sets"] or 0 for r in rows.values())
    assert f"yield: {found} of the {total} caging sets" in index
    assert "<th>true sets found</th>" in index and "<th>margin kept</th>" in index


def test_a_one_panel_caging_figure_keeps_its_whole_title(tmp_path, monkeypatch):
    """A figure of one caging set is 3 inches wide: its one-line title was cut off at both
    sides (the dumbbell slab's "… 2 fingers of radius 0.01 m: 1 cagin…")."""
    import matplotlib.pyplot as plt
    import numpy as np
    from shapely.geometry import Point

    from scan2cage.cage.cagemap import CagingSet
    from scan2cage.report import plot_planar

    figures = []
    monkeypatch.setattr(plot_planar.plt, "close", figures.append)
    body = Point(0, 0).buffer(1.0)
    title = "P⁻ ⊆ P ⊆ P⁺, 2 fingers of radius 0.01 m: 1 caging set for every shape of the family"
    sets = [CagingSet(0, 4.0, 1.0, np.array([[-1.5, 0.0], [1.5, 0.0]]), 3, False)]
    plot_planar.plot_caging_sets(tmp_path / "c.png", body, body.buffer(0.1), sets, title=title)
    fig = figures[0]
    renderer = fig.canvas.get_renderer()
    box = fig._suptitle.get_window_extent(renderer)
    inside = fig.bbox
    assert inside.x0 <= box.x0 and box.x1 <= inside.x1 and box.y1 <= inside.y1
    assert " ".join(fig._suptitle.get_text().split()).startswith(title)
    axes_top = max(ax.get_window_extent(renderer).y1 for ax in fig.axes if ax.get_visible())
    assert axes_top < box.y0  # the title does not run into the panel
    plt.close(fig)


def test_the_object_page_states_the_finger_radius_and_the_dense_depth(tmp_path):
    """Every page said "2 point fingers" whatever the radius, and a colour log's page showed
    nothing of its dense depth (issue 15: coverage, ε, unknown fraction, and the assumptions
    each pixel's ε rests on)."""
    from scan2cage.multiview.dense import DenseOptions, dense_assumptions
    from scan2cage.report.object_report import write_object_report

    stated = dense_assumptions(DenseOptions())
    doc = {"object": "mug", "status": "ok",
           "parameters": {"fingers": {"value": 2, "source": "default"},
                          "dispersion": {"value": "pairwise", "source": "default"}},
           "finger_radius": {"value_m": 0.01, "source": "default", "model": "spheres"},
           "cage": {"count": 0}, "cage_inner": {"count": 3},
           "bounds": {"unknown_fraction": 0.412, "multiview": {"dense": {
               "assumptions": stated, "pixels_kept": 460471,
               "pixels_dropped": {"ε above the cap": 74147},
               "coverage": {"min": 0.215, "median": 0.252, "max": 0.282},
               "eps_m": {"p10": 0.0015, "p50": 0.0019, "p90": 0.0031, "max": 0.0045}}}}}
    text = html.unescape(write_object_report(tmp_path, doc).read_text())
    assert "2 fingers of radius 0.01 m (spheres" in text and "point fingers" not in text
    assert "21.5 % / 25.2 % / 28.2 %" in text and "460,471" in text and "74,147" in text
    assert "1.90 mm" in text and "0.412" in text
    bound = f"at most one breaks the {DenseOptions().disparity_error_px:g} px bound"
    assert all(a in text for a in stated) and bound in text
    point = write_object_report(tmp_path, {**doc, "finger_radius": {"value_m": 0.0}})
    assert "2 point fingers" in point.read_text()
