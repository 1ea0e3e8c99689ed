"""The computing packages plot nothing, read no environment and set no process-wide state.

Figures and output folders are ``scan2cage.report``'s; thread counts, log levels and
profiling are decided at the process edge (the CLI, a batch worker: ``app/edge.py``,
``bounds_any``). Writing files is not checked here: pycolmap needs scratch files
(its database, the images) in a temporary folder.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "scan2cage"
COMPUTING = ("perception", "multiview", "geometry", "cells", "cage")
#: what only the edge may do, as the source would say it
FORBIDDEN = {
    "plotting": r"\bmatplotlib\b|\.savefig\(",
    "the environment": r"\bos\.environ\b|\bos\.getenv\(",
    "process-wide profiling": r"\btracemalloc\b|\bcProfile\b|\bresource\.getrusage\(",
    "a library's log level": r"\bminloglevel\b|\blogging\.basicConfig\(",
}


@pytest.mark.parametrize("package", COMPUTING)
def test_computing_packages_leave_the_edge_its_work(package):
    found = []
    for path in sorted((PACKAGE / package).rglob("*.py")):
        text = path.read_text()
        for what, pattern in FORBIDDEN.items():
            for m in re.finditer(pattern, text):
                line = text.count("\n", 0, m.start()) + 1
                found.append(f"{path.relative_to(PACKAGE)}:{line}: {what} ({m.group()})")
    assert not found, "\n".join(found)
