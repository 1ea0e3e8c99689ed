"""What a process decides once for the libraries below it: thread counts and log levels.

Library code takes its thread counts as parameters (``SfmOptions.num_threads``,
``DenseOptions.num_threads``; None: every CPU) and leaves log levels alone; the edges
of a process — the CLI's commands and a batch's workers — call these. A batch worker
sets ``OMP_NUM_THREADS`` to 1 for the libraries it cannot pass a number to (OpenMP in
CoACD, BLAS); :func:`library_threads` hands the same share to our own pools.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping

__all__ = ["library_threads", "quiet_library_logs"]


def library_threads(environ: Mapping[str, str] | None = None) -> int | None:
    """Threads for one pool of ours: ``OMP_NUM_THREADS``'s first number when it is set (a
    batch worker sets 1 unless the user chose one), else None (every CPU).

    >>> library_threads({"OMP_NUM_THREADS": "3,1"}), library_threads({"OMP_NUM_THREADS": "x"})
    (3, None)
    """
    env = os.environ if environ is None else environ
    first = env.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    return int(first) if first.isdigit() and int(first) > 0 else None


def quiet_library_logs() -> None:
    """pycolmap (glog) says only warnings and errors from now on, in this process and the
    processes it starts, unless the user chose a level (``GLOG_minloglevel``); its INFO
    lines would bury a command's own output."""
    level = os.environ.setdefault("GLOG_minloglevel", "2")
    if "pycolmap" in sys.modules and level.isdigit():  # glog read the variable already
        sys.modules["pycolmap"].logging.minloglevel = int(level)
