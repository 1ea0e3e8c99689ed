"""Solid test objects (watertight meshes, metres) with declared feature radius and wall thickness.

Each object is the zero level set of a signed distance function, meshed by
manifold3d's marching tetrahedra (``Manifold.level_set``), so it comes out
watertight. Profiles are ρ-regular planar shapes (``objects2d.round_corners``)
revolved or extruded with rounded ends, so every edge, convex or concave, is
a fillet of radius ρ (the declared minimum feature radius); the mug's handle
joins the cup through a round union of radius 1.5 ρ (a circular fillet of
that radius where the surfaces meet at right angles). The declared minimum
wall thickness t is the thinnest wall of the construction (the shortest
chord along the inward normal). The mesh is the ground truth the sensors
see; its facets (edges ≈ ``mesh_edge_m``) deviate from the smooth ρ-regular
surface by at most ``surface_tolerance_m``: 1.25 × the largest distance
field value at the vertices and at each facet's point farthest from its
corners, plus the error of the sampled planar profiles.

Objects rest on z = 0 (their lowest point) in their own frame.

Example:
    >>> obj = torus(edge_length=0.004)
    >>> obj.mesh.is_watertight, obj.min_feature_radius_m, obj.min_wall_thickness_m
    (True, 0.02, 0.04)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import manifold3d
import numpy as np
import shapely
import trimesh
from shapely.geometry import Polygon, box

from scan2cage.errors import InvalidGeometry, InvalidInput
from scan2cage.synthetic.objects2d import (
    DEFAULT_FILLET_M,
    arc_sagitta,
    build_named,
    round_corners,
    thickness_assumption,
)
from scan2cage.synthetic.objects2d import dumbbell as dumbbell2d

__all__ = [
    "OBJECTS_3D",
    "Object3D",
    "PlanarSDF",
    "dumbbell",
    "facet_probes",
    "l_bracket",
    "make_object3d",
    "mesh_sdf",
    "mug",
    "torus",
]

DEFAULT_EDGE_M = 0.0015
_GRID_M = 4e-4  # spacing of the sampled planar distance fields
_GRID_MARGIN_M = 0.012  # beyond the polygon: the fillet plus the meshing margin
_HANDLE_BLEND = 1.5  # handle/cup round-union radius, in units of ρ


@dataclass(frozen=True)
class Object3D:
    """A solid object in its own frame, resting on z = 0.

    ``params`` holds every construction parameter (lengths in metres).
    """

    name: str
    mesh: trimesh.Trimesh
    min_feature_radius_m: float
    min_wall_thickness_m: float
    mesh_edge_m: float
    surface_tolerance_m: float
    params: dict[str, float | int] = field(default_factory=dict)
    min_convex_radius_m: float | None = None  # smallest convex curvature radius; None: ρ

    @property
    def thickness_assumption_m(self) -> float:
        """The minimum thickness t the bounds may assume (``objects2d.thickness_assumption``).

        Filleted edges have convex radius ρ; the torus's tube and the dumbbell's bar and
        heads are their own radii.

        >>> torus(edge_length=0.004).thickness_assumption_m  # tube radius 2 cm: 2ρ = wall
        0.04
        """
        return thickness_assumption(self.min_wall_thickness_m, self.min_feature_radius_m,
                                    self.min_convex_radius_m)

    def placed(self, x: float = 0.0, y: float = 0.0, z: float = 0.0,
               yaw: float = 0.0) -> trimesh.Trimesh:
        """A copy of the mesh turned by ``yaw`` (radians) about z, then moved by (x, y, z).

        >>> round(float(torus(edge_length=0.004).placed(z=0.75).bounds[0, 2]), 3)
        0.75
        """
        c, s = math.cos(yaw), math.sin(yaw)
        transform = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])
        return self.mesh.copy().apply_transform(transform)


class PlanarSDF:
    """Signed distance to a polygon (negative inside), sampled on a grid, read bilinearly.

    Scalar calls are cheap enough for ``Manifold.level_set``; the sampling
    error at the zero level is about ``spacing² / (8 · radius of curvature)``.

    >>> sdf = PlanarSDF(box(0, 0, 1, 1), spacing=0.01)
    >>> round(sdf(0.3, 0.5), 3), round(sdf(1.2, 0.5), 3)
    (-0.3, 0.2)
    """

    def __init__(self, polygon: Polygon, spacing: float = _GRID_M,
                 margin: float = _GRID_MARGIN_M):
        xmin, ymin, xmax, ymax = polygon.bounds
        self.x0, self.y0, self.h = xmin - margin, ymin - margin, spacing
        self.nx = math.ceil((xmax - xmin + 2 * margin) / spacing) + 1
        self.ny = math.ceil((ymax - ymin + 2 * margin) / spacing) + 1
        xs = self.x0 + spacing * np.arange(self.nx)
        ys = self.y0 + spacing * np.arange(self.ny)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        boundary = polygon.boundary
        shapely.prepare(boundary)
        dist = shapely.distance(boundary, shapely.points(gx.ravel(), gy.ravel()))
        inside = shapely.contains_xy(polygon, gx.ravel(), gy.ravel())
        self.values = np.where(inside, -dist, dist).reshape(self.nx, self.ny).tolist()

    def __call__(self, x: float, y: float) -> float:
        fx = (x - self.x0) / self.h
        fy = (y - self.y0) / self.h
        i = min(max(int(fx), 0), self.nx - 2)
        j = min(max(int(fy), 0), self.ny - 2)
        tx = min(max(fx - i, 0.0), 1.0)
        ty = min(max(fy - j, 0.0), 1.0)
        row0, row1 = self.values[i], self.values[i + 1]
        value = ((row0[j] * (1 - ty) + row0[j + 1] * ty) * (1 - tx)
                 + (row1[j] * (1 - ty) + row1[j + 1] * ty) * tx)
        # beyond the grid: add the distance outside it (the polygon lies well inside)
        return value + self.h * (abs(fx - i - tx) + abs(fy - j - ty))


def mesh_sdf(sdf: Callable[[float, float, float], float], bounds: np.ndarray,
             edge_length: float) -> trimesh.Trimesh:
    """Mesh the zero level set of ``sdf`` (negative inside) within ``bounds`` (2, 3) as a solid.

    >>> m = mesh_sdf(lambda x, y, z: math.sqrt(x*x + y*y + z*z) - 0.05,
    ...              np.array([[-0.06] * 3, [0.06] * 3]), 0.005)
    >>> m.is_watertight, bool(abs(m.volume / (4 / 3 * math.pi * 0.05**3) - 1) < 0.01)
    (True, True)
    """
    box_ = [float(v) for v in (*bounds[0], *bounds[1])]
    solid = manifold3d.Manifold.level_set(lambda x, y, z: -sdf(x, y, z), box_, edge_length)
    raw = solid.to_mesh()
    mesh = trimesh.Trimesh(np.asarray(raw.vert_properties)[:, :3], np.asarray(raw.tri_verts),
                           process=True)
    if solid.status() != manifold3d.Error.NoError or not mesh.is_watertight or mesh.volume <= 0:
        raise InvalidGeometry(f"level-set meshing failed: status {solid.status()}, watertight "
                              f"{mesh.is_watertight}, volume {mesh.volume}; expected a solid")
    return mesh


def _round_union(a: float, b: float, k: float) -> float:
    """Union of two distance fields with a circular concave fillet of radius k (at right angles)."""
    ua, ub = max(k - a, 0.0), max(k - b, 0.0)
    return max(k, min(a, b)) - math.hypot(ua, ub)


def _grown_bounds(lo: tuple[float, float, float], hi: tuple[float, float, float],
                  edge: float) -> np.ndarray:
    return np.array([lo, hi]) + np.array([[-3 * edge] * 3, [3 * edge] * 3])


def _check(name: str, fillet: float, thinnest: float) -> None:
    if fillet <= 0 or 2 * fillet > thinnest + 1e-12:
        raise InvalidInput(f"{name}: fillet radius {fillet} m must be positive and at most half "
                           f"the thinnest wall ({thinnest} m)")


def _finish(name: str, sdf: Callable[[float, float, float], float],
            extent: tuple[tuple[float, float, float], tuple[float, float, float]], edge: float,
            feature_radius: float, thickness: float, profile_error: float,
            params: dict[str, float | int], convex_radius: float | None = None) -> Object3D:
    """Mesh ``sdf`` inside ``extent``, measure its deviation, and stand it on z = 0."""
    mesh = mesh_sdf(sdf, _grown_bounds(*extent, edge), edge)
    probes = np.vstack([mesh.vertices, facet_probes(mesh)]).tolist()
    deviation = max(abs(sdf(x, y, z)) for x, y, z in probes)
    tolerance = math.ceil((1.25 * deviation + profile_error) * 1e7) / 1e7
    mesh.vertices = mesh.vertices - np.array([0.0, 0.0, mesh.vertices[:, 2].min()])
    return Object3D(name, mesh, feature_radius, thickness, edge, tolerance,
                    {**params, "edge_length": edge}, convex_radius)


def facet_probes(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F, 3) the point of each facet farthest from its corners, where a facet strays most from
    the smooth surface through them: the circumcentre, or the longest side's midpoint when
    the facet is obtuse.

    >>> facet_probes(trimesh.Trimesh([[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 1, 2]])).tolist()
    [[1.0, 1.0, 0.0]]
    """
    tri = mesh.triangles
    a, b = tri[:, 0] - tri[:, 2], tri[:, 1] - tri[:, 2]
    n = np.cross(a, b)
    nn = np.maximum((n * n).sum(axis=1), 1e-300)[:, None]
    aa, bb = (a * a).sum(axis=1)[:, None], (b * b).sum(axis=1)[:, None]
    circumcentre = tri[:, 2] + np.cross(aa * b - bb * a, n) / (2 * nn)
    sides = np.linalg.norm(tri[:, [1, 2, 0]] - tri[:, [2, 0, 1]], axis=2)  # opposite corners
    longest = sides.argmax(axis=1)
    obtuse = 2 * sides.max(axis=1) ** 2 >= (sides**2).sum(axis=1)
    rows = np.arange(len(tri))
    midpoint = (tri[rows, (longest + 1) % 3] + tri[rows, (longest + 2) % 3]) / 2
    return np.where(obtuse[:, None], midpoint, circumcentre)


def _profile_error(rho: float) -> float:
    """Error of a sampled ρ-rounded profile: its polygon's (as declared in 2D) plus sampling."""
    return 2 * arc_sagitta(rho) + 1e-6 + _GRID_M**2 / (8 * rho)


def torus(major_radius: float = 0.055, minor_radius: float = 0.02,
          edge_length: float = DEFAULT_EDGE_M) -> Object3D:
    """A ring lying flat; its feature radius is the smaller of the tube and hole radii.

    >>> t = torus(edge_length=0.004)
    >>> bool(abs(t.mesh.volume / (2 * math.pi**2 * 0.055 * 0.02**2) - 1) < 0.01)
    True
    """
    if not 0 < minor_radius < major_radius:
        raise InvalidInput(f"torus: need 0 < minor_radius ({minor_radius}) < major_radius "
                           f"({major_radius})")
    R, r = major_radius, minor_radius

    def sdf(x: float, y: float, z: float) -> float:
        return math.hypot(math.hypot(x, y) - R, z) - r

    e = R + r
    return _finish("torus", sdf, ((-e, -e, -r), (e, e, r)), edge_length, min(r, R - r), 2 * r,
                   0.0, {"major_radius": R, "minor_radius": r}, convex_radius=r)


def dumbbell(length: float = 0.18, head_radius: float = 0.03, bar_radius: float = 0.01,
             fillet_radius: float = DEFAULT_FILLET_M,
             edge_length: float = DEFAULT_EDGE_M) -> Object3D:
    """Two balls joined by a bar along x, the joints filleted (a body of revolution).

    >>> d = dumbbell(edge_length=0.004)
    >>> d.min_wall_thickness_m, [round(float(v), 3) for v in d.mesh.extents]
    (0.02, [0.18, 0.06, 0.06])
    """
    _check("dumbbell", fillet_radius, 2 * bar_radius)
    section = dumbbell2d(length, head_radius, 2 * bar_radius, fillet_radius)
    profile = PlanarSDF(section.polygon)

    def sdf(x: float, y: float, z: float) -> float:
        return profile(x, math.hypot(y, z))

    h, r = length / 2, head_radius
    error = section.surface_tolerance_m + _GRID_M**2 / (8 * fillet_radius)
    return _finish("dumbbell", sdf, ((-h, -r, -r), (h, r, r)), edge_length, fillet_radius,
                   2 * bar_radius, error,
                   {"length": length, "head_radius": head_radius, "bar_radius": bar_radius,
                    "fillet_radius": fillet_radius},
                   convex_radius=min(bar_radius, head_radius))  # its fillets are concave


def l_bracket(length: float = 0.10, height: float = 0.08, width: float = 0.06,
              thickness: float = 0.012, fillet_radius: float = DEFAULT_FILLET_M,
              edge_length: float = DEFAULT_EDGE_M) -> Object3D:
    """An angle bracket: a base plate along x and an upright plate, ``width`` deep in y.

    All edges are rounded with the fillet radius, the inner crease too.

    >>> b = l_bracket(edge_length=0.004)
    >>> [round(float(v), 3) for v in b.mesh.extents]
    [0.1, 0.06, 0.08]
    """
    _check("l_bracket", fillet_radius, thickness)
    rho = fillet_radius
    section = round_corners(box(0, 0, length, thickness).union(box(0, 0, thickness, height)),
                            rho)
    core = PlanarSDF(section.buffer(-rho, quad_segs=16))
    half_core = width / 2 - rho

    def sdf(x: float, y: float, z: float) -> float:
        d2 = core(x, z)
        dy = abs(y) - half_core
        return math.hypot(max(d2, 0.0), max(dy, 0.0)) + min(max(d2, dy), 0.0) - rho

    return _finish("l_bracket", sdf, ((0, -width / 2, 0), (length, width / 2, height)),
                   edge_length, rho, thickness, _profile_error(rho),
                   {"length": length, "height": height, "width": width, "thickness": thickness,
                    "fillet_radius": rho})


def mug(radius: float = 0.042, height: float = 0.10, wall: float = 0.012, bottom: float = 0.012,
        handle_radius: float = 0.028, handle_thickness: float = 0.016,
        fillet_radius: float = DEFAULT_FILLET_M,
        edge_length: float = DEFAULT_EDGE_M) -> Object3D:
    """A cylindrical mug (axis z) with a ring handle on +x, every edge and joint filleted.

    The handle is a torus tube of diameter ``handle_thickness`` whose centre
    circle (``handle_radius``) is centred on the outer wall, so the tube
    meets the wall at right angles; it is cut off 1.5 ρ outside the cavity.

    >>> m = mug(edge_length=0.004)
    >>> m.mesh.is_watertight, m.min_wall_thickness_m
    (True, 0.012)
    """
    rho = fillet_radius
    a = handle_thickness / 2
    _check("mug", rho, min(wall, bottom, handle_thickness))
    k = _HANDLE_BLEND * rho
    inner = radius - wall
    if height / 2 - handle_radius - a < 2 * rho:
        raise InvalidInput(f"mug: handle (radius {handle_radius} + {a} m) does not fit the "
                           f"height {height} m with fillets of {rho} m")
    section: Polygon = round_corners(
        box(-radius, 0, radius, height).difference(box(-inner, bottom, inner, 2 * height)),
        rho)
    cup = PlanarSDF(section)
    cut = inner + k  # the handle ends in the wall (wall ≥ 2ρ > k) at least k from the cavity
    hz = height / 2

    def sdf(x: float, y: float, z: float) -> float:
        r = math.hypot(x, y)
        tube = math.hypot(math.hypot(x - radius, z - hz) - handle_radius, y) - a
        handle = max(tube, cut - r)
        return _round_union(cup(r, z), handle, k)

    reach = radius + handle_radius + a
    return _finish("mug", sdf, ((-radius, -radius, 0), (reach, radius, height)), edge_length,
                   rho, min(wall, bottom, handle_thickness), _profile_error(rho),
                   {"radius": radius, "height": height, "wall": wall, "bottom": bottom,
                    "handle_radius": handle_radius, "handle_thickness": handle_thickness,
                    "handle_blend_radius": k, "fillet_radius": rho})


OBJECTS_3D: dict[str, Callable[..., Object3D]] = {
    "mug": mug,
    "dumbbell": dumbbell,
    "torus": torus,
    "l_bracket": l_bracket,
}


def make_object3d(name: str, **params: float) -> Object3D:
    """Build a library object by name.

    >>> make_object3d("torus", edge_length=0.004).name
    'torus'
    """
    return build_named(OBJECTS_3D, "3D", name, params)
