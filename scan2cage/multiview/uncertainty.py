"""A sound position error bound ε per triangulated point, from its own rays.

Model (each part a named, reported parameter): the keypoint of a correct
track lies within k·σ pixels (``sigma_multiple``) of the projection of one
surface point S in every view of the track, σ = max(``pixel_sigma``,
``scale_sigma`` · s) for a keypoint of SIFT scale s (big blobs are located
worse; keypoints above ``max_keypoint_scale_px`` are not used), and each
camera pose the point was triangulated with is within e_t metres and e_r
radians of the true one. Then S lies within

    δ_i = k·σ·θ_i·d_i + e_t + e_r·(d_i + e_t)

of the keypoint ray (line) i from camera centre c_i, where θ_i is the ray
angle per pixel at the keypoint (largest singular value of the pixel→ray
Jacobian, so lens distortion is included) and d_i = |S − c_i|. The
triangulated point X̂ lies at measured distance r_i from that line, so v =
X̂ − S has |P⊥ᵢ v| ≤ m_i = δ_i + r_i, P⊥ᵢ the projection across line i. For
two rays at angle α, writing v = a·u_i + w (|w| ≤ m_i) and projecting across
ray j gives |a|·sin α ≤ m_i + m_j, hence

    |v| ≤ G(m_i, m_j) = √((m_i + m_j)² / sin²α + m_i²),

a norm of (m_i, m_j). With d_i ≤ |X̂ − c_i| + |v|, m = a + b·|v| (b_i = k·σ·θ_i
+ e_r) and G(a + b|v|) ≤ G(a) + |v|·G(b), so

    ε = G(a) / (1 − G(b))     (when G(b) < 1; otherwise the pair gives no bound),

the smallest over all pairs of the track and both orders of each pair.
The bound holds for any X̂; the one used is re-triangulated to nearly
minimise max_i r_i/δ_i, and a track whose rays no point satisfies
(r_i ≤ δ_i for all i) is rejected: the model cannot explain it. Depth,
baseline (through α) and reprojection residuals all enter; nothing is a
global guess. What the model cannot see is a wrong correspondence, so
tracks need ``min_track_length`` views (COLMAP's geometric verification and
triangulation filters reject most wrong matches before this, and
:mod:`~scan2cage.multiview.visibility` drops points on occluding contours).

Example (two cameras 0.2 m apart looking at a point 1 m away, exact poses,
σ = 0.5 px, k = 3, focal 500 px: the worst case, both keypoints k·σ off in
opposite directions, is twice the textbook depth error d²·kσ/(f·b) = 15 mm):
    >>> u1 = np.array([[0.1, 0, 1.0]]) / np.hypot(0.1, 1.0)
    >>> u2 = np.array([[-0.1, 0, 1.0]]) / np.hypot(0.1, 1.0)
    >>> angle = np.array([1.5 / 500])  # k·σ·θ
    >>> eps = pair_bounds(np.zeros(1), np.zeros(1), np.array([1.005]), np.array([1.005]),
    ...                   u1, u2, angle, angle, 0.0, 0.0)
    >>> round(float(eps[0]), 4)
    0.0316
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.multiview.sfm import SparseModel

__all__ = ["PointBounds", "PointErrorModel", "bound_points", "pair_bounds", "pixel_angles"]


@dataclass(frozen=True)
class PointErrorModel:
    """Keypoint accuracy and track filters (pixels, metres)."""

    pixel_sigma: float = 0.5  # σ of a small keypoint's position
    scale_sigma: float = 0.1  # σ of a keypoint of SIFT scale s is max(pixel_sigma, this · s)
    sigma_multiple: float = 3.0  # k: keypoints are assumed within k·σ of the true projection
    max_keypoint_scale_px: float = 8.0  # larger (blurry, often edge) keypoints are not used
    min_track_length: int = 3  # observations a point needs after that
    max_point_error_m: float = math.inf  # points with a larger ε are dropped (never unsound)

    def __post_init__(self) -> None:
        for name in ("pixel_sigma", "scale_sigma", "sigma_multiple", "max_keypoint_scale_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be finite and > 0, got {value!r}")
        if self.sigma_multiple < 1 or self.min_track_length < 2 \
                or not self.max_point_error_m > 0:
            raise InvalidInput(f"need sigma_multiple ≥ 1, min_track_length ≥ 2 and "
                               f"max_point_error_m > 0, got {self.sigma_multiple}, "
                               f"{self.min_track_length}, {self.max_point_error_m}")

    def pixel_bounds(self, scales: np.ndarray) -> np.ndarray:
        """k·σ per keypoint of SIFT ``scales`` (pixels): the assumed bound on its error.

        >>> PointErrorModel().pixel_bounds(np.array([2.0, 8.0])).round(3).tolist()
        [1.5, 2.4]
        """
        return self.sigma_multiple * np.maximum(self.pixel_sigma, self.scale_sigma * scales)

    def to_dict(self) -> dict[str, float]:
        """The parameters, JSON-ready (inf as None)."""
        return {k: (None if isinstance(v, float) and math.isinf(v) else v)
                for k, v in asdict(self).items()}


def pixel_angles(model: SparseModel, steps: np.ndarray) -> np.ndarray:
    """(m,) ray angle per pixel at each observation: the largest singular value of the
    secant pixel→ray Jacobian over ±``steps`` pixels (radians per pixel)."""
    out = np.empty(len(model.track_view))
    for v in np.unique(model.track_view):
        sel = model.track_view == v
        camera = model.views[v].camera
        pixels, step = model.track_pixel[sel], steps[sel, None]
        cols = [(camera.rays(pixels + step * e) - camera.rays(pixels - step * e)) / (2 * step)
                for e in (np.array([1.0, 0.0]), np.array([0.0, 1.0]))]
        out[sel] = np.linalg.svd(np.stack(cols, axis=-1), compute_uv=False)[:, 0]
    return out


def pair_bounds(r_i: np.ndarray, r_j: np.ndarray, d_i: np.ndarray, d_j: np.ndarray,
                u_i: np.ndarray, u_j: np.ndarray, angle_i: np.ndarray, angle_j: np.ndarray,
                e_t: float, e_r: float) -> np.ndarray:
    """ε from each pair of rays (see the module docstring); inf where the pair bounds nothing.

    ``r``: distances of X̂ from the rays, ``d``: |X̂ − c|, ``u``: unit rays (…, 3),
    ``angle``: k·σ·θ, the keypoint error as an angle (radians).
    """
    sine = np.linalg.norm(np.cross(u_i, u_j), axis=-1)
    best = np.full(np.shape(sine), np.inf)
    const = e_t + e_r * e_t
    ends = ((r_i, d_i, angle_i), (r_j, d_j, angle_j))
    for (ra, da, ta), (rb, db, tb) in (ends, ends[::-1]):
        a1, a2 = ra + const + (ta + e_r) * da, rb + const + (tb + e_r) * db
        b1, b2 = ta + e_r, tb + e_r
        with np.errstate(divide="ignore", invalid="ignore"):
            g_a = np.sqrt(((a1 + a2) / sine) ** 2 + a1 ** 2)
            g_b = np.sqrt(((b1 + b2) / sine) ** 2 + b1 ** 2)
            eps = np.where((g_b < 1) & (sine > 0), g_a / (1 - g_b), np.inf)
        best = np.minimum(best, eps)
    return best


@dataclass(frozen=True)
class PointBounds:
    """The points re-triangulated from their used rays, with ε (inf: unusable) and per
    observation whether it was used and its keypoint error as an angle k·σ·θ (radians)."""

    points: np.ndarray  # (n, 3)
    eps: np.ndarray  # (n,)
    used: np.ndarray  # (m,) bool
    angle: np.ndarray  # (m,)
    rejected: dict[str, int]  # reason → points

    def drop(self, mask: np.ndarray, owner: np.ndarray, reason: str) -> PointBounds:
        """These bounds without the (still usable) points in ``mask``, counted under ``reason``.

        ``owner`` maps observations to points (``np.repeat(arange(n), track lengths)``).
        """
        mask = mask & np.isfinite(self.eps)
        eps = np.where(mask, np.inf, self.eps)
        rejected = {**self.rejected, reason: self.rejected.get(reason, 0) + int(mask.sum())}
        return PointBounds(self.points, eps, self.used & ~mask[owner], self.angle, rejected)

    @property
    def usable(self) -> np.ndarray:
        """(n,) True for points with a finite ε."""
        return np.isfinite(self.eps)


def bound_points(model: SparseModel, errors: PointErrorModel, pose_error_m: float,
                 pose_error_rad: float) -> PointBounds:
    """ε for every point of ``model`` whose track passes the filters (module docstring).

    ``pose_error_m``/``_rad`` bound the error of the poses in ``model.poses``
    (the declared TF error, plus the alignment residual on the mapping path).
    A point is rejected (ε = inf) when fewer than ``min_track_length`` of its
    keypoints are small enough and in front of their camera, when two of them
    lie in one view (a merged, ambiguous track), when its rays are
    inconsistent with the model (no point is within δᵢ of every ray: tested
    at the re-triangulated point), or when no pair of rays bounds it.
    """
    n = len(model.points)
    kp = errors.pixel_bounds(model.track_scale)
    angle = kp * pixel_angles(model, kp)
    used = model.track_scale <= errors.max_keypoint_scale_px
    points = model.points.copy()
    eps = np.full(n, np.inf)
    rejected = {"short track": 0, "two keypoints in one view": 0,
                "rays inconsistent with the error model": 0, "no ray pair bounds it": 0,
                "ε above max_point_error_m": 0}
    if n == 0:
        return PointBounds(points, eps, used, angle, rejected)
    owner = model.track_point
    poses = model.poses[model.track_view]
    centres = poses[:, :3, 3]
    rays = np.einsum("mij,mj->mi", poses[:, :3, :3], _camera_rays(model))  # world keypoint rays
    used &= np.einsum("mi,mi->m", points[owner] - centres, rays) > 0
    order = np.lexsort((~used, owner))  # per point, its used observations first
    counts = np.bincount(owner[used], minlength=n)
    starts = model.track_start[:-1]
    rejected["short track"] = int(np.sum(counts < errors.min_track_length))
    for length in np.unique(counts[counts >= errors.min_track_length]):
        pts = np.flatnonzero(counts == length)
        obs = order[starts[pts][:, None] + np.arange(length)]  # (p, L) used observations
        views = np.sort(model.track_view[obs], axis=1)
        single = np.all(views[:, 1:] != views[:, :-1], axis=1)
        x, resid, dist, ok = _retriangulate(points[pts], centres[obs], rays[obs], angle[obs],
                                            pose_error_m, pose_error_rad)
        pairs = np.array(list(itertools.combinations(range(length), 2)))
        a, b = pairs[:, 0], pairs[:, 1]
        bound = pair_bounds(resid[:, a], resid[:, b], dist[:, a], dist[:, b],
                            rays[obs][:, a], rays[obs][:, b], angle[obs][:, a],
                            angle[obs][:, b], pose_error_m, pose_error_rad).min(axis=1)
        rejected["two keypoints in one view"] += int(np.sum(~single))
        rejected["rays inconsistent with the error model"] += int(np.sum(single & ~ok))
        good = single & ok
        rejected["no ray pair bounds it"] += int(np.sum(good & ~np.isfinite(bound)))
        points[pts] = x
        eps[pts] = np.where(good, bound, np.inf)
    too_big = np.isfinite(eps) & (eps > errors.max_point_error_m)
    rejected["ε above max_point_error_m"] = int(too_big.sum())
    eps[too_big] = np.inf
    used &= np.isfinite(eps[owner])
    return PointBounds(points, eps, used, angle, rejected)


def _retriangulate(x: np.ndarray, centres: np.ndarray, rays: np.ndarray, angle: np.ndarray,
                   e_t: float, e_r: float, iterations: int = 40
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points (p, 3) near their L rays, their distances from the rays and cameras (p, L), and
    whether every ray is within its δ of the point.

    The point approximately minimises max_i dist(x, ray_i)/δ_i (Lawson's reweighted least
    squares, best iterate kept): a track passes when some point is within δ_i of every ray,
    and this finds such a point far more often than plain least squares.
    """
    across = np.eye(3) - rays[..., :, None] * rays[..., None, :]  # (p, L, 3, 3)

    def measure(x):
        offset = x[:, None, :] - centres
        dist = np.linalg.norm(offset, axis=2)
        resid = np.linalg.norm(np.einsum("plij,plj->pli", across, offset), axis=2)
        delta = angle * dist + e_t + e_r * (dist + e_t)
        in_front = np.einsum("pli,pli->pl", offset, rays) > 0
        return resid, dist, delta, np.where(in_front, resid / delta, np.inf).max(axis=1)

    resid, dist, delta, worst = measure(x)
    best, best_worst = x, worst
    lawson = np.full(resid.shape, 1.0 / resid.shape[1])
    for _ in range(iterations):
        w = lawson / delta ** 2  # least squares on r_i / δ_i, Lawson-weighted
        m = np.einsum("pl,plij->pij", w, across)
        rhs = np.einsum("pl,plij,plj->pi", w, across, centres)
        x = np.linalg.solve(m, rhs[..., None])[..., 0]
        resid, dist, delta, worst = measure(x)
        better = worst < best_worst
        best, best_worst = np.where(better[:, None], x, best), np.minimum(worst, best_worst)
        lawson = lawson * (resid / delta + 1e-12)
        lawson /= lawson.sum(axis=1, keepdims=True)
    resid, dist, _, worst = measure(best)
    return best, resid, dist, worst <= 1.0


def _camera_rays(model: SparseModel) -> np.ndarray:
    """(m, 3) unit keypoint rays in each observing camera's optical frame."""
    out = np.empty((len(model.track_view), 3))
    for v in np.unique(model.track_view):
        sel = model.track_view == v
        out[sel] = model.views[v].camera.rays(model.track_pixel[sel])
    return out
