"""Textured colour renders for multi-view reconstruction: ray cast, solid texture, Lambert shading.

Each hit point is coloured by value noise of its world position (a solid
texture, so it stays put on the surface from every view, as paint would),
in two octaves of ``cell_m`` and ``cell_m / 2.5``: blobs of a few pixels at
tabletop distances, which SIFT detects well. Shading is Lambertian under a
fixed light plus ambient light, identical from every view; rays that hit
nothing see a plain background. 2×2 supersampling smooths edges.

Example:
    >>> import trimesh
    >>> from scan2cage.synthetic.sensors import PinholeCamera, RayScene
    >>> from scan2cage.synthetic.viewpoints import OPTICAL_FROM_BODY, look_at
    >>> scene = RayScene([trimesh.creation.icosphere(radius=0.1)])
    >>> cam = PinholeCamera(width=64, height=48, fx=60, fy=60, cx=31.5, cy=23.5)
    >>> pose = look_at([0.5, 0, 0], [0, 0, 0]) @ OPTICAL_FROM_BODY
    >>> image = render_textured(scene, pose, cam, [Texture()])
    >>> image.shape, image.dtype.name, image[0, 0].tolist()
    ((48, 64, 3), 'uint8', [128, 128, 128])
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from PIL import Image

from scan2cage.errors import InvalidInput
from scan2cage.synthetic.sensors import PinholeCamera, RayScene

__all__ = ["Texture", "encode_image", "render_textured", "value_noise"]

_LIGHT = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])
_AMBIENT = 0.35
_BACKGROUND = np.array([0.5, 0.5, 0.5])
_OCTAVE_RATIO = 2.5
_CONTRAST = 1.8  # value noise averages towards grey; stretch it back
_TABLE_BITS = 20


@dataclass(frozen=True)
class Texture:
    """A solid value-noise texture: lattice ``cell_m`` (metres), colours from ``seed``."""

    cell_m: float = 0.004
    seed: int = 0

    def __post_init__(self) -> None:
        if self.cell_m <= 0:
            raise InvalidInput(f"texture cell must be positive, got {self.cell_m}")


@lru_cache(maxsize=8)
def _colour_table(seed: int) -> np.ndarray:
    """Random colours for hashed lattice points (2^20 entries: no visible repeats)."""
    return np.random.default_rng([seed, 0x7E57]).random((1 << _TABLE_BITS, 3), dtype=np.float32)


def _lattice_colours(lattice: np.ndarray, seed: int) -> np.ndarray:
    """(n, 3) colours of integer lattice points, by spatial hashing into the seed's table."""
    index = (lattice[:, 0] * 73856093) ^ (lattice[:, 1] * 19349663) ^ (lattice[:, 2] * 83492791)
    return _colour_table(seed)[index & ((1 << _TABLE_BITS) - 1)]


def value_noise(points: np.ndarray, cell_m: float, seed: int) -> np.ndarray:
    """(n, 3) RGB in [0, 1]: smooth trilinear interpolation of random lattice colours.

    >>> c = value_noise(np.zeros((2, 3)), 0.01, 7)
    >>> c.shape, bool((c[0] == c[1]).all())
    ((2, 3), True)
    """
    g = np.asarray(points, dtype=np.float64) / cell_m
    base = np.floor(g)
    f = g - base
    w = f * f * (3.0 - 2.0 * f)  # smoothstep weights
    axis_weights = np.stack([1.0 - w, w])  # (2, n, 3): weight of the lower/upper lattice plane
    lattice = base.astype(np.int64)
    out = np.zeros((len(g), 3))
    for cx, cy, cz in np.ndindex(2, 2, 2):
        weight = axis_weights[cx, :, 0] * axis_weights[cy, :, 1] * axis_weights[cz, :, 2]
        out += weight[:, None] * _lattice_colours(lattice + np.array([cx, cy, cz]), seed)
    return out


def _albedo(points: np.ndarray, texture: Texture) -> np.ndarray:
    mix = (0.6 * value_noise(points, texture.cell_m, texture.seed)
           + 0.4 * value_noise(points, texture.cell_m / _OCTAVE_RATIO, texture.seed + 1))
    return np.clip(0.5 + _CONTRAST * (mix - 0.5), 0.0, 1.0)


def render_textured(scene: RayScene, optical_pose: np.ndarray, camera: PinholeCamera,
                    textures: Sequence[Texture], supersample: int = 2) -> np.ndarray:
    """(H, W, 3) uint8 RGB view from ``optical_pose``; ``textures[i]`` paints geometry i."""
    total = np.zeros((camera.height, camera.width, 3))
    steps = (np.arange(supersample) + 0.5) / supersample - 0.5
    for du in steps:
        for dv in steps:
            dirs = camera.directions((float(du), float(dv))).reshape(-1, 3) @ optical_pose[:3, :3].T
            origin = optical_pose[:3, 3]
            t, ids, normals = scene.cast(origin[None, :], dirs)
            colour = np.tile(_BACKGROUND, (len(t), 1))
            for gid, texture in enumerate(textures):
                sel = ids == gid
                if not sel.any():
                    continue
                points = origin + t[sel, None] * dirs[sel]
                n = normals[sel]
                n = np.where((np.sum(n * dirs[sel], axis=1) > 0)[:, None], -n, n)  # face the eye
                shade = _AMBIENT + (1 - _AMBIENT) * np.clip(n @ _LIGHT, 0.0, 1.0)
                colour[sel] = _albedo(points, texture) * shade[:, None]
            total += colour.reshape(camera.height, camera.width, 3)
    return np.round(255.0 * total / supersample**2).astype(np.uint8)


def encode_image(rgb: np.ndarray, image_format: str, jpeg_quality: int = 92) -> bytes:
    """Compress an (H, W, 3) uint8 image as ``"jpeg"`` or ``"png"`` (deterministic bytes).

    >>> encode_image(np.zeros((2, 2, 3), np.uint8), "png")[:4]
    b'\\x89PNG'
    """
    buffer = io.BytesIO()
    if image_format == "jpeg":
        Image.fromarray(rgb, "RGB").save(buffer, format="JPEG", quality=jpeg_quality)
    elif image_format == "png":
        Image.fromarray(rgb, "RGB").save(buffer, format="PNG", optimize=False)
    else:
        raise InvalidInput(f"image format {image_format!r}: expected 'jpeg' or 'png'")
    return buffer.getvalue()
