"""What a log is before anything is computed from it: the facts parameters resolve against.

A run probes its log once: one opening classifies the data (range or colour) and
reads the topics' dimension and the ground-truth attachments; the kind is then
handed to the bounds (``bounds_from_log(kind=...)``), which open the log once more to
stream it with the resolved parameters.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from scan2cage.app.config import LogFacts
from scan2cage.errors import InvalidInput

__all__ = ["probe_log"]


def probe_log(log_path: Path, settings: dict[str, Any]) -> tuple[LogFacts, dict[str, bytes]]:
    """The log's dimension, kind, generation record, recorded ROI and ground-truth
    attachments.

    ``settings`` (``config.settings_from``) may name the topics and the fixed frame to read.
    """
    from scan2cage.ingest.loader import LogIngest, data_kind
    from scan2cage.ingest.source import open_log

    topics = settings.get("topics", {}).get("value")
    frame = settings.get("fixed_frame", {}).get("value")
    with open_log(log_path) as log:
        kind = data_kind(log, topics)  # the same routing as bounds_from_log
        report = LogIngest(log, kind, frame, topics).report
        attachments = dict(report.ground_truth)
        dimension = report.dimension
        roi = report.scene.roi if report.scene is not None else None
    generation = None
    if "generation.json" in attachments:
        try:
            generation = json.loads(attachments["generation.json"])
        except ValueError as exc:
            raise InvalidInput(f"{log_path}: attachment generation.json is not JSON ({exc})") \
                from exc
    return LogFacts(dimension or 3, kind, generation, roi), attachments
