"""The soundness audit: every caging claim made for a family, checked against the true shape.

For a synthetic log the true shape P is known, and P⁻ ⊆ P ⊆ P⁺ must hold, so
Lemma 1 says d*_{P⁻}(x) ≤ d*_P(x) for every formation x: each formation the
family reports as caging (each set's representative, and formations sampled
around it that the family map places in the same set) must cage P, with a
true maximal dispersion no smaller than the family's. A failure is a
soundness bug. The audit also checks the bounds themselves (area of P⁻
outside P, of P outside P⁺) and measures the *yield*: how many of P's
caging sets hold a family caging set, and how much of their margin the
family keeps.

The true polygon is fine-grained (arcs of many short edges) and caging it
exactly is slow, so the checks run first against T ⊆ P, the truth simplified
*inside* by a small tolerance: d*_T ≤ d*_P (Lemma 1 again), so a claim that
holds for T holds for P (fingers are checked against P itself). Only a claim
that fails for T is checked again against the exact truth, and only a
failure there counts. The yield is measured on T's caging sets.

>>> import shapely
>>> from shapely.geometry import box
>>> from scan2cage.api import cage, family_from_polygons
>>> truth = shapely.union_all([box(0, 0, 1, 1), box(2, 0, 3, 1), box(0.9, 0.4, 2.1, 0.6)])
>>> solve = lambda shape: cage(family_from_polygons(shape), 2)
>>> fam = cage(family_from_polygons(truth.buffer(-0.02, join_style="mitre"),
...                                 truth.buffer(0.02, join_style="mitre")), 2)
>>> a, _ = audit_planar(fam, truth, solve, samples=4)
>>> a.passed, a.true_sets, a.true_sets_found, a.formations_checked
(True, 1, 1, 5)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from scan2cage.cage.cagemap import CageMap, CagingSet
from scan2cage.geometry.cspace import dilate_inner, dilate_outer
from scan2cage.geometry.planar import fill_holes
from scan2cage.geometry.simplify_planar import shrink

__all__ = ["AuditResult", "audit_planar", "claim_holds", "claimed_formations"]

#: Relative slack on d* comparisons, on top of both maps' decision tolerances: both
#: values are certified lower bounds from QPs stopped at a relative gap of 1e-10.
_REL_SLACK = 1e-9
#: Draws per wanted sample before giving up on a set (most draws land in P⁺ or leave it).
_DRAWS_PER_SAMPLE = 25
#: Segments per quarter circle of the dilated truth (chord error r·(1 − cos(π/256))).
_AUDIT_ARC_SEGMENTS = 64


@dataclass(frozen=True)
class AuditResult:
    """Outcome of the audit; ``failures`` lists every formation that broke a claim."""

    passed: bool
    formations_checked: int
    failures: tuple[dict[str, Any], ...]
    true_sets: int | None  # None: the truth was not caged (3D, no claim to check)
    true_sets_found: int
    margin_kept: dict[int, float]  # true set id → best family margin / true margin
    truth_tolerance_m: float  # T = the truth simplified inside by this (0: the exact truth)
    rechecked_exact: int  # formations that failed for T and were checked on the exact truth
    containment: dict[str, dict[str, float]]  # per bound pair: P⁻ outside P, P outside P⁺
    bounds_tolerance: float  # the containment values allowed (same units)
    bounds_contain_truth: bool
    holes_filled: tuple[str, ...] = ()  # bound pairs compared with every hole filled
    units: str = "m²"  # of containment and bounds_tolerance: areas in 2D, volumes in 3D
    unconfirmed: int = 0  # 3D: claims the inner proxy of the truth could not confirm
    true_stats: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["failures"] = list(self.failures)
        out["margin_kept"] = {str(k): v for k, v in self.margin_kept.items()}
        out["yield"] = (self.true_sets_found / self.true_sets) if self.true_sets else None
        return out


def claimed_formations(cm: CageMap, s: CagingSet, count: int, rng: np.random.Generator
                       ) -> list[tuple[np.ndarray, float, str]]:
    """(formation, claimed d*, kind) to check for set ``s``: its representative, then up to
    ``count`` formations around it that the map places in the same set."""
    return [(s.representative, s.max_dispersion, "representative")] + [
        (x, d, "sample") for x, d in
        _formations_in_set(cm, s.id, s.representative, s.margin, count, rng)]


def _formations_in_set(cm: CageMap, set_id: int, rep: np.ndarray, margin: float, count: int,
             rng: np.random.Generator) -> list[tuple[np.ndarray, float]]:
    """Formations around ``rep`` the family map puts in set ``set_id``, with their claimed d*."""
    out: list[tuple[np.ndarray, float]] = []
    radius = math.sqrt(max(margin, 0.0) / cm.fingers)
    for k in range(count * _DRAWS_PER_SAMPLE):
        if len(out) == count or radius == 0:
            break
        spread = radius * (0.1, 0.3, 0.6, 1.0)[k % 4]
        x = rep + spread * rng.standard_normal(rep.shape) / math.sqrt(rep.shape[1])
        q = cm.query(x)
        if q.caging and q.caging_set == set_id:
            out.append((x, float(q.max_dispersion)))
    return out


def audit_planar(family_map: CageMap | None, truth: BaseGeometry,
                 solve: Callable[[BaseGeometry], CageMap], *,
                 bounds: dict[str, tuple[BaseGeometry, BaseGeometry]] | None = None,
                 filled: Collection[str] = (), surface_tolerance: float = 0.0,
                 truth_tolerance: float = 0.0, samples: int = 6, seed: int = 0,
                 finger_radius: float = 0.0, cspace_pairs: Collection[str] = ()
                 ) -> tuple[AuditResult, CageMap]:
    """Check ``family_map``'s caging claims against the true shape ``truth``.

    Returns the result and the cage map of the shape checked against (T, module
    docstring). ``solve`` cages an exact shape with the family's fingers and
    dispersion; ``family_map`` None stands for a family without caging sets (an
    empty P⁻). ``truth_tolerance`` is T's simplification tolerance (0: T = P).
    ``bounds`` names (P⁻, P⁺) pairs to check contain the truth (e.g. the bounds as
    carved and the simplified family); pairs named in ``filled`` are compared with every
    hole filled, as the caging problem sees them (a finger in a hole never gets there, so a
    family's P⁻ may cover the object's holes); the truth may stick out of P⁻ or into P⁺'s
    outside by ``surface_tolerance`` (the ground-truth polygon's distance from the
    ideal shape the bounds assume) times its perimeter.

    With ``finger_radius`` r > 0 the claims are about finger centres, so they are
    checked against truth ⊕ B(r), held as a polygon inside it (:func:`dilate_inner`:
    by Lemma 1 a claim that holds for a smaller shape holds for the true one), and
    the pairs named in ``cspace_pairs`` are C-space bounds: C⁻ must lie in a polygon
    containing truth ⊕ B(r), and a polygon inside truth ⊕ B(r) must lie in C⁺ (so
    neither check fails for a sound pair; each may miss a violation narrower than the
    polygons' chord error, r·(1 − cos(π/256)), which is added to the allowance).
    """
    rng = np.random.default_rng(seed)
    exact_truth = truth
    if finger_radius > 0:
        truth = dilate_inner(exact_truth, finger_radius, _AUDIT_ARC_SEGMENTS)
        truth_around = dilate_outer(exact_truth, finger_radius, _AUDIT_ARC_SEGMENTS)
        surface_tolerance += finger_radius * (1 - math.cos(math.pi / (4 * _AUDIT_ARC_SEGMENTS)))
    proxy = shrink(truth, truth_tolerance)[0] if truth_tolerance > 0 else truth
    proxy_map = solve(proxy)
    exact_map = proxy_map if proxy is truth else None
    failures: list[dict[str, Any]] = []
    checked = rechecked = 0
    found: dict[int, float] = {}
    true_margin = {s.id: s.margin for s in proxy_map.caging_sets}
    for s in family_map.caging_sets if family_map is not None else ():
        for x, claimed, kind in claimed_formations(family_map, s, samples, rng):
            checked += 1
            clear = not bool(shapely.contains_xy(truth, x[:, 0], x[:, 1]).any())  # may touch
            q = proxy_map.query(x)
            ok = clear and claim_holds(q, claimed, family_map, proxy_map)
            if ok and kind == "representative" and q.caging_set is not None:
                t = q.caging_set
                ratio = s.margin / true_margin[t] if true_margin[t] > 0 else math.inf
                found[t] = max(found.get(t, 0.0), ratio)
            if not ok and clear and exact_map is not proxy_map:
                rechecked += 1
                exact_map = exact_map or solve(truth)
                q = exact_map.query(x)
                ok = claim_holds(q, claimed, family_map, exact_map)
            if not ok:
                failures.append({"set": s.id, "kind": kind, "formation": x.tolist(),
                                 "claimed_max_dispersion": claimed,
                                 "true_max_dispersion": q.max_dispersion,
                                 "true_caging": q.caging, "fingers_clear_of_truth": clear})
    containment = {}
    for name, (lo, hi) in (bounds or {}).items():
        in_c = name in cspace_pairs and finger_radius > 0
        around, within = (truth_around, truth) if in_c else (exact_truth, exact_truth)
        if name in filled:
            lo, hi, around, within = map(fill_holes, (lo, hi, around, within))
        containment[name] = {"inner_outside_truth": float(lo.difference(around).area),
                             "truth_outside_outer": float(within.difference(hi).area)}
    allowed = surface_tolerance * float(truth.length) + 1e-12 * float(truth.area)
    contained = all(v <= allowed for c in containment.values() for v in c.values())
    result = AuditResult(
        passed=not failures and contained, formations_checked=checked,
        failures=tuple(failures), true_sets=len(proxy_map.caging_sets),
        true_sets_found=len(found), margin_kept=dict(sorted(found.items())),
        truth_tolerance_m=float(truth_tolerance) if proxy is not truth else 0.0,
        rechecked_exact=rechecked,
        containment=containment, bounds_tolerance=allowed, bounds_contain_truth=contained,
        holes_filled=tuple(name for name in containment if name in filled),
        true_stats={"cells": proxy_map.stats.get("cells"),
                    "total_s": proxy_map.stats.get("total_s"),
                    "caging_sets": [cs.to_dict() for cs in proxy_map.caging_sets],
                    "truth_vertices": int(shapely.get_num_coordinates(truth)),
                    "checked_shape_vertices": int(shapely.get_num_coordinates(proxy))})
    return result, proxy_map


def claim_holds(q, claimed: float, family_map: CageMap, true_map: CageMap) -> bool:
    """The true answer ``q`` confirms a claim of a caging formation with d* = ``claimed``."""
    slack = family_map.tolerance + true_map.tolerance + _REL_SLACK * abs(claimed)
    return bool(q.caging and q.max_dispersion is not None
                and q.max_dispersion >= claimed - slack)
