"""surface.ply: the 3D observed surface written by ``bounds`` and read back by ``cage``.

* round trip: the triangles and tolerances read back bit for bit, with the ROI, z_cut and
  voxel grid, and the bounds' meshes read back into exactly their voxels;
* the C-space family built from the files (``load_family(None, outer.ply,
  surface=surface.ply, finger_radius=r)``) is the one ``run`` builds from the bounds in
  memory, counts the elements with w ≥ r as skipped, and is sound against the log's
  ground truth: sampled points of the C⁻ pieces lie within r of the true mesh, sampled
  points of truth ⊕ B(r) lie in the C⁺ pieces;
* bad files give one line naming the file.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math

import numpy as np
import pytest
import trimesh
from synthetic_helpers import object3d, read_log

from scan2cage.api import load_family, read_surface_ply
from scan2cage.bounds_any import bounds_from_log
from scan2cage.cli import main
from scan2cage.errors import InvalidInput
from scan2cage.geometry.mesh import read_mesh
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.perception.cspace_volume import dilate_volume_bounds
from scan2cage.perception.grid import voxel_mask, voxel_mesh
from scan2cage.perception.surface import SurfaceElements
from scan2cage.report.bounds_files import write_surface_ply
from scan2cage.synthetic.logs import Tabletop, write_depth_log
from scan2cage.synthetic.sensors import PinholeCamera, RangeNoise
from scan2cage.synthetic.viewpoints import ring_poses

R = 0.01
STAND = Tabletop(x=0.2, y=0.1, z=0.75, yaw=0.3, table=False)
CAMERA = PinholeCamera(width=96, height=72, fx=90.0, fy=90.0, cx=47.5, cy=35.5)


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A dumbbell seen by 3 depth views; ``bounds`` run on it; the same bounds in memory."""
    folder = tmp_path_factory.mktemp("surface_ply")
    log = folder / "dumbbell.mcap"
    poses = ring_poses([STAND.x, STAND.y, STAND.z + 0.03], 0.35, 3, elevation_deg=35.0,
                       start_deg=20.0)
    write_depth_log(log, object3d("dumbbell"), poses, stand=STAND, camera=CAMERA,
                    noise=RangeNoise(0.0005, 0.001), seed=4)
    out = folder / "b"
    assert main(["bounds", str(log), "-o", str(out)]) == 0
    doc = json.loads((out / "bounds.json").read_text())
    names = {f.name for f in dataclasses.fields(SensorAssumptions)}
    a = SensorAssumptions(**{k: v for k, v in doc["assumptions"].items() if k in names})
    bounds = bounds_from_log(log, assumptions=a)
    truth = trimesh.load(io.BytesIO(read_log(log).attachments["ground_truth.ply"][1]),
                         file_type="ply", process=False)
    return {"folder": folder, "out": out, "doc": doc, "bounds": bounds, "truth": truth}


def test_round_trip(scan):
    out, bounds, doc = scan["out"], scan["bounds"], scan["doc"]
    assert doc["files"]["surface"] == "surface.ply"
    assert doc["assumptions"]["surface_continuity"] is True
    assert "surface_continuity" in doc["surface_file"]["rests_on"]
    sp = read_surface_ply(out / "surface.ply")
    el = bounds.surface
    assert len(el) == doc["surface_file"]["elements"] > 100
    points = np.all(el.vertices == el.vertices[:, :1], axis=(1, 2))
    assert 0 < points.sum() < len(el)  # both kinds: single returns and triangles
    assert np.array_equal(sp.elements.vertices, el.vertices)
    assert np.array_equal(sp.elements.tolerance, el.tolerance)
    assert sp.roi == bounds.roi and sp.z_cut is None
    g = bounds.outer.grid
    assert np.array_equal(sp.grid.origin, g.origin) and sp.grid.cell == g.cell
    assert sp.grid.shape == g.shape
    # the meshes read back exactly (double vertices), and into exactly the bounds' voxels
    assert doc["files"]["inner"] is None and not bounds.inner.mask.any()  # P⁻ empty
    outer = read_mesh(out / "outer.ply")
    assert np.array_equal(outer.vertices, bounds.outer.mesh().vertices)
    assert np.array_equal(outer.faces, bounds.outer.mesh().faces)
    assert np.array_equal(voxel_mask(outer, sp.grid), bounds.outer.mask)


def test_voxel_mask_refuses_what_is_not_a_voxel_mesh_of_the_grid(scan):
    grid = scan["bounds"].outer.grid
    with pytest.raises(InvalidInput, match="not a voxel mesh"):
        big = trimesh.creation.box(extents=np.full(3, 2 * grid.cell))  # faces 2 voxels wide
        voxel_mask(big.apply_translation(grid.origin + 3 * grid.cell), grid, "box.ply")
    mask = np.zeros(grid.shape, bool)
    mask[3:6, 3:5, 2:4] = True
    moved = voxel_mesh(mask, grid.origin + 0.3 * grid.cell, grid.cell)
    with pytest.raises(InvalidInput, match="not on the voxel grid"):
        voxel_mask(moved, grid, "moved.ply")
    half = voxel_mesh(mask, grid.origin, grid.cell)
    half.update_faces(np.arange(len(half.faces)) != 0)  # half a side missing
    with pytest.raises(InvalidInput, match="not a voxel mesh"):
        voxel_mask(half, grid, "half.ply")
    holed = voxel_mesh(mask, grid.origin, grid.cell)  # triangles k and k + n/2: one side
    holed.update_faces(np.arange(len(holed.faces)) % (len(holed.faces) // 2) != 0)
    with pytest.raises(InvalidInput, match="closed boundary"):
        voxel_mask(holed, grid, "holed.ply")


@pytest.fixture(scope="module")
def family(scan):
    """The C-space family from the files, with a third of the elements' tolerances raised to
    r or 2r (a larger w is still a true claim, and such elements bar nothing)."""
    bounds = scan["bounds"]
    el = bounds.surface
    tol = el.tolerance.copy()
    wide = np.arange(len(tol)) % 3 == 0
    tol[wide] = np.where(np.arange(wide.sum()) % 2, R, 2 * R)
    raised = SurfaceElements(el.vertices, tol)
    path = scan["folder"] / "surface_wide.ply"
    write_surface_ply(raised, path, bounds)
    fam = load_family(None, scan["out"] / "outer.ply", surface=path, finger_radius=R)
    return {"family": fam, "raised": raised, "wide": int(wide.sum())}


def test_family_from_files_is_the_run_paths(scan, family):
    note = family["family"].notes["cspace"]
    direct = dilate_volume_bounds(scan["bounds"], R, family["raised"]).stats["cspace"]
    for key in ("inner_voxels", "outer_voxels", "inner_voxels_added_by_surface",
                "surface_elements"):
        assert note[key] == direct[key], key
    counts = note["surface_elements"]
    assert counts["skipped_tolerance_not_below_radius"] == family["wide"] > 0
    assert counts["used"] > 0 and note["inner_voxels"] > 0
    assert family["family"].notes["finger_radius"]["radius"] == R


def _piece_samples(pieces, rng, per: int = 60) -> np.ndarray:
    """The vertices and random convex combinations of them, per piece."""
    out = []
    for p in pieces:
        v = np.asarray(p.vertices, dtype=float)
        w = rng.dirichlet(np.full(len(v), 0.3), per)
        out += [v, w @ v]
    return np.concatenate(out)


def test_c_minus_within_r_of_the_truth(scan, family):
    pts = _piece_samples(family["family"].inner, np.random.default_rng(1))
    depth = trimesh.proximity.signed_distance(scan["truth"], pts)  # > 0 inside
    assert len(pts) > 100
    assert depth.min() >= -(R + 1e-6), float(depth.min())  # float32 truth file: 1e-7 m


def test_truth_grown_by_r_inside_c_plus(scan, family):
    truth, rng = scan["truth"], np.random.default_rng(2)
    surface, face = trimesh.sample.sample_surface(truth, 4000, seed=3)
    out = surface + truth.face_normals[face] * (R * rng.random(4000) ** (1 / 3))[:, None]
    inside = truth.vertices - 0.004 * truth.vertex_normals  # just inside the surface
    pts = np.concatenate([surface, out, inside])
    held = np.zeros(len(pts), dtype=bool)
    for p in family["family"].outer:
        held |= np.all(pts @ np.asarray(p.A).T <= np.asarray(p.b) + 1e-12, axis=1)
    assert held.all(), int((~held).sum())


def _write(path, text: bytes) -> None:
    path.write_bytes(text)


@pytest.mark.parametrize("case", ["text", "no_tolerance", "negative", "nan", "no_roi"])
def test_bad_surface_file_is_one_line_naming_it(scan, tmp_path, capsys, case):
    path = tmp_path / f"{case}.ply"
    el = scan["bounds"].surface
    if case == "text":
        _write(path, b"this is not a mesh\n")
    elif case == "no_tolerance":
        trimesh.creation.box().export(path)
    elif case in ("negative", "nan"):
        tol = el.tolerance.copy()
        tol[5] = -0.001 if case == "negative" else math.nan
        write_surface_ply(SurfaceElements(el.vertices, tol), path, scan["bounds"])
    else:
        write_surface_ply(el, path, scan["bounds"])
        data = path.read_bytes()
        start = data.index(b"comment roi")
        _write(path, data[:start] + data[data.index(b"\n", start) + 1:])
    with pytest.raises(InvalidInput, match=str(path)) as err:
        read_surface_ply(path)
    assert "\n" not in str(err.value)
    expect = {"text": "not a PLY", "no_tolerance": "tolerance", "negative": "face 5",
              "nan": "face 5", "no_roi": "comment roi"}[case]
    assert expect in str(err.value)
    code = main(["cage", "--outer", str(scan["out"] / "outer.ply"), "--surface", str(path),
                 "--finger-radius", str(R), "--fingers", "2"])
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0]


def test_cage_needs_inner_unless_a_3d_surface(scan, capsys):
    code = main(["cage", "--outer", str(scan["out"] / "outer.ply"), "--fingers", "2"])
    assert code == 2 and "--inner is required" in capsys.readouterr().err
