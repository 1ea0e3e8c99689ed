"""What a log is before anything is computed from it: the facts parameters resolve against."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from scan2cage.app.config import LogFacts
from scan2cage.errors import InvalidInput

__all__ = ["probe_log"]


def probe_log(log_path: Path, settings: dict[str, Any]) -> tuple[LogFacts, dict[str, bytes]]:
    """The log's dimension, kind, generation record and ground-truth attachments.

    ``settings`` (``config.settings_from``) may name the topics and the fixed frame to read.
    """
    from scan2cage.ingest.loader import log_data_kind, open_range_log, open_view_log

    topics = settings.get("topics", {}).get("value")
    frame = settings.get("fixed_frame", {}).get("value")
    kind = log_data_kind(log_path, topics)  # the same routing as bounds_from_log
    opener = open_range_log if kind == "range" else open_view_log
    with opener(log_path, frame, topics) as src:
        attachments = dict(src.report.ground_truth)
        dimension = src.report.dimension
    generation = None
    if "generation.json" in attachments:
        try:
            generation = json.loads(attachments["generation.json"])
        except ValueError as exc:
            raise InvalidInput(f"{log_path}: attachment generation.json is not JSON ({exc})") \
                from exc
    return LogFacts(dimension or 3, kind, generation), attachments
