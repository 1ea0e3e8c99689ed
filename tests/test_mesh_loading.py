"""Reading meshes as solids: formats, safe repairs, clear rejections, filled voids."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from meshes3d import box_mesh

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.geometry.mesh import clean_mesh, load_mesh


@pytest.mark.parametrize("suffix", ["ply", "obj", "stl", "off"])
def test_every_format_reads_as_the_same_solid(tmp_path, suffix):
    path = tmp_path / f"box.{suffix}"
    box_mesh([0, 0, 0], [2, 1, 0.5]).export(path)
    solid, report = load_mesh(path)
    assert solid.is_watertight and solid.is_winding_consistent
    assert solid.volume == pytest.approx(1.0, rel=1e-12)
    assert report.shells == 1 and report.shells_filled == 0
    # STL stores a triangle soup: its 36 corners are merged into 8
    assert report.vertices_merged == (28 if suffix == "stl" else 0)


def test_safe_repairs_are_made_and_counted():
    box = box_mesh([0, 0, 0], [1, 1, 1])
    faces = box.faces.copy()
    faces[:5] = faces[:5, ::-1]  # five faces wound the wrong way
    degenerate = [[0, 0, 1], [2, 2, 2]]
    duplicate = faces[7:9]
    soup = trimesh.Trimesh(box.vertices, np.vstack([faces, degenerate, duplicate]), process=False)
    solid, report = clean_mesh(soup)
    assert solid.volume == pytest.approx(1.0, rel=1e-12)
    assert report.faces_flipped == 5
    assert report.degenerate_faces_removed == 2
    assert report.duplicate_faces_removed == 2


def test_inside_out_mesh_is_turned_outwards():
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=16, minor_sections=8)
    volume = torus.volume
    torus.invert()
    solid, report = clean_mesh(torus)
    assert solid.volume == pytest.approx(volume, rel=1e-9)
    assert report.faces_flipped == len(torus.faces)


def test_open_mesh_is_rejected_with_its_open_edges():
    box = box_mesh([0, 0, 0], [1, 1, 1])
    box.update_faces(np.arange(len(box.faces) - 1))  # one triangle missing: a 3-edge hole
    with pytest.raises(InvalidGeometry, match=r"not a closed surface: 3 open boundary edges"):
        clean_mesh(box, source="holey.ply")


def test_non_manifold_edge_is_rejected():
    # two cubes sharing one edge: that edge is in four faces
    a, b = box_mesh([0, 0, 0], [1, 1, 1]), box_mesh([1, 1, 0], [2, 2, 1])
    joined = trimesh.Trimesh(np.vstack([a.vertices, b.vertices]),
                             np.vstack([a.faces, b.faces + 8]), process=False)
    with pytest.raises(InvalidGeometry, match=r"0 open boundary edges .* 1 non-manifold edges"):
        clean_mesh(joined)


def test_enclosed_void_and_what_floats_in_it_are_filled():
    outer = trimesh.creation.icosphere(2, 1.0)
    void = trimesh.creation.icosphere(2, 0.6)
    void.invert()  # a cavity, as a hollow ball's inner shell is written
    floating = box_mesh([-0.1, -0.1, -0.1], [0.1, 0.1, 0.1])
    solid, report = clean_mesh(trimesh.util.concatenate([outer, void, floating]))
    assert solid.volume == pytest.approx(outer.volume, rel=1e-9)
    assert report.shells == 3 and report.shells_filled == 2
    assert len(solid.split(only_watertight=False)) == 1


def test_disjoint_components_are_kept_and_overlapping_ones_united():
    a, b = box_mesh([0, 0, 0], [1, 1, 1]), box_mesh([3, 0, 0], [4, 1, 1])
    solid, report = clean_mesh(trimesh.util.concatenate([a, b]))
    assert solid.volume == pytest.approx(2.0) and report.shells_filled == 0
    assert len(solid.split()) == 2
    c = box_mesh([0.5, 0, 0], [1.5, 1, 1])
    solid, _ = clean_mesh(trimesh.util.concatenate([a, c]))
    assert solid.volume == pytest.approx(1.5)


def test_unreadable_inputs_say_what_is_wrong(tmp_path):
    with pytest.raises(InvalidInput, match=r"unsupported mesh format '\.gltf'"):
        load_mesh(tmp_path / "x.gltf")
    with pytest.raises(InvalidInput, match="no such mesh file"):
        load_mesh(tmp_path / "missing.ply")
    garbage = tmp_path / "garbage.off"
    garbage.write_text("this is not a mesh\n")
    with pytest.raises(InvalidInput, match=r"garbage\.off"):
        load_mesh(garbage)
    with pytest.raises(InvalidGeometry, match="finite"):
        clean_mesh(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]], [[0, 1, 2]],
                                   process=False))
