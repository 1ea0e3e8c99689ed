"""A command's progress over its stages on stderr: a bar, one line per stage, or nothing.

``auto`` is a bar on a terminal and, when stderr is not a terminal (a CI log, a
pipe), one line per stage as it starts, ``scan2cage run: stage 6/10 cage (plane)``;
callers of ``cli.main(argv)`` from Python get nothing unless they ask. The lines
never look like the error line (``scan2cage run: error: …``), which stays one line.

>>> progress_mode("auto", terminal=False, program=True), progress_mode("auto", False, False)
('lines', 'none')
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

__all__ = ["PROGRESS_HELP", "PROGRESS_MODES", "StageProgress", "progress_mode"]

PROGRESS_MODES = ("auto", "bar", "lines", "none")
PROGRESS_HELP = ("progress on stderr: auto (default) a bar on a terminal, else one line per "
                 "stage as it starts ('scan2cage CMD: stage K/N NAME'); bar; lines; none. "
                 "An error is still one line, 'scan2cage CMD: error: …', after them")


def progress_mode(choice: str, terminal: bool, program: bool) -> str:
    """What ``choice`` means here: ``auto`` is ``bar`` on a ``terminal``, else ``lines`` when
    scan2cage runs as the ``program`` (its command line), else ``none``."""
    if choice != "auto":
        return choice
    return "bar" if terminal else "lines" if program else "none"


class StageProgress:
    """Progress over the named ``stages`` of one ``command`` in ``mode`` (``bar``, ``lines``,
    ``none``); ``start`` each stage, ``done`` when it ends, ``close`` at the end."""

    def __init__(self, command: str, stages: Sequence[str], mode: str, desc: str = "") -> None:
        from tqdm import tqdm

        self.command, self.stages, self.mode = command, tuple(stages), mode
        self.bar = tqdm(total=len(self.stages), disable=mode != "bar", unit="stage",
                        leave=False, desc=desc or command)

    def start(self, name: str, where: str = "") -> None:
        """Stage ``name`` begins (``where``: e.g. the caging space it runs in)."""
        self.bar.set_description(name)
        if self.mode == "lines":
            k = self.stages.index(name) + 1 if name in self.stages else "?"
            print(f"scan2cage {self.command}: stage {k}/{len(self.stages)} {name}"
                  + (f" ({where})" if where else ""), file=sys.stderr, flush=True)

    def done(self) -> None:
        """The stage begun last has ended."""
        self.bar.update(1)

    def close(self) -> None:
        """No more stages."""
        self.bar.close()
