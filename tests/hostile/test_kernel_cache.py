"""Compiled kernels go to the user's cache (a read-only install still caches them), and the
program says when it compiles them. Each case in a fresh interpreter: numba reads its
configuration when it is imported."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _python(code: str, **env: str | None) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    for key, value in env.items():
        if value is None:
            environ.pop(key, None)
        else:
            environ[key] = value
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=environ,
                          capture_output=True, text=True, timeout=300, check=True)


def test_kernels_are_cached_in_the_users_cache_folder(tmp_path):
    """A scan2cage kernel compiled with NUMBA_CACHE_DIR unset lands under
    $XDG_CACHE_HOME/scan2cage/numba, not next to the (possibly read-only) sources."""
    code = """
        import numpy as np
        import scan2cage, numba
        from scan2cage.cage.roadmap import _ranks, binomial_table
        print(numba.config.CACHE_DIR)
        _ranks(np.zeros((1, 2), np.int64), True, 3, binomial_table(3, 2))
    """
    run = _python(code, XDG_CACHE_HOME=str(tmp_path))
    folder = tmp_path / "scan2cage" / "numba"
    assert run.stdout.strip() == str(folder)
    assert list(folder.glob("cage_*/roadmap._ranks-*.nbi")), sorted(folder.rglob("*"))


def test_the_users_own_cache_folder_wins(tmp_path):
    run = _python("import scan2cage, numba; print(numba.config.CACHE_DIR)",
                  XDG_CACHE_HOME=str(tmp_path / "xdg"), NUMBA_CACHE_DIR=str(tmp_path / "mine"))
    assert run.stdout.strip() == str(tmp_path / "mine")
    assert not (tmp_path / "xdg").exists()


def test_an_unwritable_cache_folder_leaves_numba_its_own_choice(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    run = _python("import scan2cage, numba; print(repr(numba.config.CACHE_DIR))",
                  XDG_CACHE_HOME=str(blocked))
    assert run.stdout.strip() == "''"


def test_compiling_is_said_once_and_not_when_cached(tmp_path):
    """numba's compile event fires on a cache miss only: the line comes on the first run."""
    module = tmp_path / "tiny_kernel.py"
    module.write_text("from numba import njit\n\n\n@njit(cache=True)\ndef twice(x):\n"
                      "    return 2 * x\n\n\n@njit(cache=True)\ndef thrice(x):\n"
                      "    return 3 * x\n")
    code = f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        from scan2cage.kernel_cache import announce_compiling
        announce_compiling("scan2cage test")
        announce_compiling("scan2cage test")  # twice: still one listener
        import tiny_kernel
        print(tiny_kernel.twice(2), tiny_kernel.thrice(2))
    """
    cache = str(tmp_path / "cache")
    cold = _python(code, NUMBA_CACHE_DIR=cache)
    assert cold.stdout.split() == ["4", "6"]
    lines = [ln for ln in cold.stderr.splitlines() if "compiling kernels" in ln]
    assert lines == [f"scan2cage test: compiling kernels (once; cached in {cache}), this "
                     f"takes up to a minute or two…"]
    warm = _python(code, NUMBA_CACHE_DIR=cache)
    assert warm.stdout.split() == ["4", "6"] and "compiling" not in warm.stderr


def test_idle_openmp_threads_sleep_unless_the_user_chose():
    """``import scan2cage`` sets OMP_WAIT_POLICY=PASSIVE before libgomp is loaded (it reads the
    variable once, when loaded), and keeps a policy the user set."""
    code = """
        import os
        import scan2cage
        maps = open("/proc/self/maps").read()
        print(os.environ.get("OMP_WAIT_POLICY"), "libgomp" in maps)
    """
    assert _python(code, OMP_WAIT_POLICY=None).stdout.split() == ["PASSIVE", "False"]
    assert _python(code, OMP_WAIT_POLICY="ACTIVE").stdout.split()[0] == "ACTIVE"
