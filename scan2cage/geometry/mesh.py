"""Closed triangle meshes as solids: read, repair what is safe, reject the rest, fill voids.

A mesh bounds a solid only if every edge is shared by exactly two faces and
the faces are consistently oriented. Merging duplicate vertices, dropping
degenerate and repeated faces and re-orienting each shell outwards change no
solid, so they are repaired; open boundaries and non-manifold edges would
need a guess, so they are rejected. The solid is the union of the regions its
shells enclose: a shell inside another (an enclosed void, or a part inside
it) is filled, as holes are in 2D (the paper §III: no finger can start in a
void, so filling it changes no cage).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import manifold3d
import numpy as np
import trimesh

from scan2cage.errors import InvalidGeometry, InvalidInput

__all__ = ["MeshReport", "clean_mesh", "load_mesh", "read_mesh"]

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off")


@dataclass(frozen=True)
class MeshReport:
    """What loading did to a mesh (counts), for the family's notes."""

    source: str
    faces_read: int
    vertices_merged: int
    degenerate_faces_removed: int
    duplicate_faces_removed: int
    faces_flipped: int
    shells: int  # closed shells in the input
    shells_filled: int  # shells inside another shell, or merged with one, by the union
    volume: float


def load_mesh(path: str | Path) -> tuple[trimesh.Trimesh, MeshReport]:
    """Read a PLY/OBJ/STL/OFF file as a clean solid (see module docstring)."""
    return clean_mesh(read_mesh(path), source=str(path))


def read_mesh(path: str | Path) -> trimesh.Trimesh:
    """The triangles of a PLY/OBJ/STL/OFF file, as written (no repair)."""
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InvalidInput(f"{path}: unsupported mesh format {path.suffix!r}; "
                           f"expected one of {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise InvalidInput(f"{path}: no such mesh file")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds on malformed files
        raise InvalidInput(f"{path}: could not be read as a mesh ({exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise InvalidGeometry(f"{path}: holds no triangle mesh")
    return loaded


def clean_mesh(
    mesh: trimesh.Trimesh, *, source: str = "mesh"
) -> tuple[trimesh.Trimesh, MeshReport]:
    """Repair and check ``mesh``; return the solid it bounds (voids filled) and a report.

    >>> solid, report = clean_mesh(trimesh.creation.box())
    >>> solid.is_watertight, report.shells, round(report.volume, 6)
    (True, 1, 1.0)
    """
    vertices = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        raise InvalidGeometry(f"{source}: the mesh has no faces")
    if not np.isfinite(vertices).all():
        raise InvalidGeometry(f"{source}: vertex coordinates must be finite numbers")
    work = trimesh.Trimesh(vertices, faces, process=False)
    n_read, v_read = len(work.faces), len(work.vertices)
    work.merge_vertices(merge_tex=True, merge_norm=True)
    work.remove_unreferenced_vertices()
    merged = v_read - len(work.vertices)
    keep = work.nondegenerate_faces()
    degenerate = int((~keep).sum())
    work.update_faces(keep)
    n_before = len(work.faces)
    work.update_faces(work.unique_faces())
    duplicates = n_before - len(work.faces)
    work.remove_unreferenced_vertices()
    if len(work.faces) == 0:
        raise InvalidGeometry(f"{source}: every face is degenerate")
    _check_closed(work, source)
    before = work.face_normals.copy()
    with np.errstate(divide="ignore", invalid="ignore"):  # a flat shell: 0/0 in its centre
        trimesh.repair.fix_normals(work, multibody=True)  # of mass, refused just below
    flipped = int((np.einsum("ij,ij->i", before, work.face_normals) < 0).sum())
    _check_oriented(work, source)
    shells = work.split(only_watertight=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        solid = _union(shells, source)
    report = MeshReport(source, n_read, merged, degenerate, duplicates, flipped, len(shells),
                        len(shells) - len(solid.split(only_watertight=False)), float(solid.volume))
    return solid, report


def _check_closed(mesh: trimesh.Trimesh, source: str) -> None:
    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    open_edges, nonmanifold = int((counts == 1).sum()), int((counts > 2).sum())
    if open_edges or nonmanifold:
        raise InvalidGeometry(
            f"{source}: not a closed surface: {open_edges} open boundary edges (in one face) and "
            f"{nonmanifold} non-manifold edges (in more than two faces); expected every edge "
            "in exactly two faces")


def _check_oriented(mesh: trimesh.Trimesh, source: str) -> None:
    directed = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    if len(np.unique(directed, axis=0)) != len(directed):
        raise InvalidGeometry(f"{source}: the surface cannot be oriented consistently "
                              "(a non-orientable shell); expected a closed, orientable surface")


def _union(shells: list[trimesh.Trimesh], source: str) -> trimesh.Trimesh:
    """The union of the solids the (outward) shells enclose, with manifold3d."""
    total = None
    for i, shell in enumerate(shells):
        part = manifold3d.Manifold(manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(shell.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(shell.faces, dtype=np.uint64)))
        if part.status() != manifold3d.Error.NoError:
            raise InvalidGeometry(f"{source}: shell {i} is not a manifold solid "
                                  f"({part.status().name}); expected closed, non-self-touching "
                                  "shells")
        total = part if total is None else total + part
    out = total.to_mesh64()
    solid = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts),
                            process=True)
    if len(solid.faces) == 0 or not solid.volume > 0:
        raise InvalidGeometry(f"{source}: the mesh encloses no volume")
    return solid
