"""Where numba keeps the compiled kernels, and a word on stderr when they are compiled.

The kernels (``@njit(cache=True)``) compile for 30–100 s the first time a kind of log is
processed. numba caches them next to the sources, which a read-only install (a system
package, a container) cannot write, so every run would compile again: unless the user
chose ``NUMBA_CACHE_DIR``, it is set to a folder of the user's cache
(``$XDG_CACHE_HOME/scan2cage/numba``, default ``~/.cache/scan2cage/numba``) when the
package is imported, before numba is. :func:`announce_compiling` prints one line when
numba actually compiles (its ``numba:compile`` event fires only on a cache miss: no guess).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = [
    "announce_compiling",
    "default_cache_dir",
    "quiet_numba_threading",
    "sleeping_openmp_waits",
    "use_user_cache",
]


def sleeping_openmp_waits() -> None:
    """Let idle OpenMP threads sleep (``OMP_WAIT_POLICY=PASSIVE``) unless the user chose a policy.

    The solver alternates short parallel batches (``cage/propagate.py``) with sequential
    search. GNU OpenMP's default spins the idle threads between them, which on a busy
    machine takes the cores the search needs: φ = 2 on a 229-cell family took 11 s of CPU
    and 23 s in propagation with two threads spinning at load 8, 1.0 s and 1.5 s with them
    sleeping (``benchmarks/bench_threads.py``). libgomp reads the variable once, when it is
    loaded, so this runs when the package is imported, before numba or any other library
    has loaded it.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def quiet_numba_threading() -> None:
    """Silence numba's warning that the installed TBB is too old for its TBB threading layer:
    it then uses another layer, and the user can do nothing about it (said once per process
    on stderr before every command's output otherwise)."""
    import warnings

    warnings.filterwarnings("ignore", message=r".*TBB threading layer requires TBB")


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/scan2cage/numba`` (``~/.cache/scan2cage/numba`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "scan2cage" / "numba"


def use_user_cache() -> None:
    """Set ``NUMBA_CACHE_DIR`` to :func:`default_cache_dir` unless the user set it or the
    folder cannot be written (numba then keeps its own choice)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    folder = default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    if not os.access(folder, os.W_OK | os.X_OK):
        return
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:  # imported before us: make it read the variable again
        sys.modules["numba"].core.config.reload_config()


_announcing = False


def announce_compiling(prefix: str = "scan2cage") -> None:
    """From now on, print one line on stderr the first time numba compiles a kernel (once
    per process, however often this is called)."""
    global _announcing
    if _announcing:
        return
    _announcing = True
    from numba.core import event

    class _Announce(event.Listener):
        said = False

        def on_start(self, ev: event.Event) -> None:
            if not self.said:
                self.said = True
                where = os.environ.get("NUMBA_CACHE_DIR") or "next to the sources"
                print(f"{prefix}: compiling kernels (once; cached in {where}), this takes "
                      f"up to a minute or two…", file=sys.stderr, flush=True)

        def on_end(self, ev: event.Event) -> None:
            pass

    event.register("numba:compile", _Announce())
