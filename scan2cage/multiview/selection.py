"""Which posed pictures to reconstruct from: keep a frame only when it adds a new view.

A frame is kept when, against *every* frame kept so far, its camera centre
moved at least ``min_baseline_m`` or its optical axis turned at least
``min_angle_deg`` (so a robot standing still or creeping yields one frame,
not hundreds). Selection streams: only kept frames stay in memory. If more
than ``max_views`` are kept, an evenly spaced subset of them is used.

Example:
    >>> import numpy as np
    >>> from scan2cage.ingest.camera import CameraModel
    >>> from scan2cage.ingest.colourimage import CameraView
    >>> cam = CameraModel(2, 2, np.eye(3))
    >>> def view(x):
    ...     pose = np.eye(4); pose[0, 3] = x
    ...     return CameraView(0, f"/c#{x}", "c", np.zeros((2, 2, 3), np.uint8), cam, pose)
    >>> kept, report = select_views([view(x) for x in (0.0, 0.001, 0.1, 0.2)],
    ...                             ViewSelection(min_baseline_m=0.05))
    >>> [v.source for v in kept], report["frames_redundant"]
    (['/c#0.0', '/c#0.1', '/c#0.2'], 1)
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from scan2cage.errors import InvalidInput
from scan2cage.ingest.colourimage import CameraView

__all__ = ["ViewSelection", "select_views"]


@dataclass(frozen=True)
class ViewSelection:
    """The view-selection rule's parameters (metres, degrees)."""

    min_baseline_m: float = 0.02
    min_angle_deg: float = 5.0
    max_views: int = 40

    def __post_init__(self) -> None:
        if not (self.min_baseline_m >= 0 and self.min_angle_deg >= 0
                and math.isfinite(self.min_baseline_m) and math.isfinite(self.min_angle_deg)):
            raise InvalidInput(f"view selection needs finite min_baseline_m ≥ 0 and "
                               f"min_angle_deg ≥ 0, got {self.min_baseline_m}, "
                               f"{self.min_angle_deg}")
        if isinstance(self.max_views, bool) or not isinstance(self.max_views, int) \
                or self.max_views < 2:
            raise InvalidInput(f"max_views must be an integer ≥ 2, got {self.max_views!r}")


def select_views(views: Iterable[CameraView], rule: ViewSelection = ViewSelection()
                 ) -> tuple[list[CameraView], dict[str, Any]]:
    """The frames kept by ``rule`` (in log order) and a report of the selection."""
    cos_min = math.cos(math.radians(rule.min_angle_deg))
    kept: list[CameraView] = []
    centres: list[np.ndarray] = []
    axes: list[np.ndarray] = []
    seen = 0
    for view in views:
        seen += 1
        centre, axis = view.pose[:3, 3], view.pose[:3, 2]
        if centres:
            baseline = np.linalg.norm(np.asarray(centres) - centre, axis=1)
            turned = np.asarray(axes) @ axis < cos_min
            if not np.all((baseline >= rule.min_baseline_m) | turned):
                continue
        kept.append(view)
        centres.append(centre)
        axes.append(axis)
    selected = len(kept)
    if selected > rule.max_views:
        keep = np.unique(np.round(np.linspace(0, selected - 1, rule.max_views)).astype(int))
        kept = [kept[i] for i in keep]
    report = {"rule": asdict(rule), "frames_seen": seen, "frames_redundant": seen - selected,
              "frames_over_max_views": selected - len(kept), "views_selected": len(kept),
              "sources": [v.source for v in kept]}
    return kept, report
