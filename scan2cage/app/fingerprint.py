"""Fingerprints that tell whether a stored result is up to date: input bytes, settings, version.

>>> import tempfile, pathlib
>>> log = pathlib.Path(tempfile.mkdtemp()) / "a.mcap"
>>> _ = log.write_bytes(b"bytes")
>>> fingerprint(log, {"fingers": {"value": 2, "source": "flag"}}) == fingerprint(log, {})
False
"""

from __future__ import annotations

import hashlib
import json
import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

__all__ = ["file_sha256", "fingerprint", "scan2cage_version", "stored_fingerprint"]

_CHUNK = 1 << 20


def scan2cage_version() -> str:
    """The installed scan2cage version (``unknown`` when run from a bare source tree)."""
    try:
        return version("scan2cage")
    except PackageNotFoundError:
        return "unknown"


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB chunks; of a folder (a rosbag2 bag), of
    every file's relative path and bytes in path order."""
    h = hashlib.sha256()
    root = Path(path)
    files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
    for file in files:
        if file != root:
            h.update(str(file.relative_to(root)).encode() + b"\0")
        with open(file, "rb") as fh:
            while chunk := fh.read(_CHUNK):
                h.update(chunk)
    return h.hexdigest()


def fingerprint(log_path: str | os.PathLike[str], settings: dict[str, Any],
                input_sha256: str | None = None) -> dict[str, str]:
    """What a result depends on: the log's bytes, the user's settings, the scan2cage version.

    Values only: a setting moved from a flag to the config file is the same setting.
    ``input_sha256``: the log's hash when the caller has taken it (a batch's objects of
    one log share it). A log whose bytes cannot be read gets ``input_sha256`` None, so its
    result is never up to date; opening it then fails with the reason (a failure result).
    """
    values = {k: (v["value"] if k != "assumptions" else {a: r["value"] for a, r in v.items()})
              for k, v in settings.items()}
    params = json.dumps(values, sort_keys=True, default=str)
    if input_sha256 is None:
        try:
            input_sha256 = file_sha256(log_path)
        except OSError:  # missing or unreadable
            input_sha256 = None
    fp = {"input_sha256": input_sha256,
          "settings_sha256": hashlib.sha256(params.encode()).hexdigest(),
          "scan2cage_version": scan2cage_version()}
    fp["digest"] = hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()
    return fp


def stored_fingerprint(result_json: Path) -> dict[str, Any] | None:
    """The fingerprint and status of a stored result, or None if there is none readable."""
    try:
        doc = json.loads(result_json.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("fingerprint"), dict):
        return None
    return {**doc["fingerprint"], "status": doc.get("status")}
