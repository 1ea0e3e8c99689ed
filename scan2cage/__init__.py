"""scan2cage: failsafe caging formations from recorded robot scans.

The public API, importable from the package root:

* :func:`bounds_from_log` — a log's sound bounds P⁻ ⊆ P_true ⊆ P⁺;
* :func:`load_family`, :func:`family_from_polygons` — a shape family from files or shapes;
* :func:`cage` — every caging set of a family (a :class:`~scan2cage.cage.cagemap.CageMap`);
* :func:`run_object` — the whole pipeline for one log, with its report;
* the errors of :mod:`scan2cage.errors`, and ``__version__``.

The functions are loaded on first use (PEP 562), so ``import scan2cage`` and
``python -m scan2cage --help`` stay fast. ``scan2cage.cage`` is the function,
even after the solver package of the same name is loaded; that package is
imported by its full name (``from scan2cage.cage.solver import solve``).

>>> import scan2cage
>>> from scan2cage.cage.solver import solve  # the solver package, by its full name
>>> scan2cage.cage is scan2cage.api.cage, scan2cage.InvalidInput.__module__
(True, 'scan2cage.errors')
>>> sorted(set(scan2cage.__all__) - set(dir(scan2cage)))
[]
"""

from __future__ import annotations

import sys
import types
from importlib import import_module
from typing import Any

from scan2cage.kernel_cache import sleeping_openmp_waits, use_user_cache

use_user_cache()  # before numba is imported: compiled kernels go to the user's cache
sleeping_openmp_waits()  # before libgomp is loaded: idle solver threads must not spin

from scan2cage.errors import (  # noqa: E402
    InvalidGeometry,
    InvalidInput,
    MissingTransform,
    Scan2CageError,
    SolverError,
    UnsupportedMessage,
)

_LAZY = {
    "bounds_from_log": "scan2cage.bounds_any",
    "cage": "scan2cage.api",
    "family_from_polygons": "scan2cage.api",
    "load_family": "scan2cage.api",
    "run_object": "scan2cage.app.pipeline",
}

__all__ = [
    "InvalidGeometry",
    "InvalidInput",
    "MissingTransform",
    "Scan2CageError",
    "SolverError",
    "UnsupportedMessage",
    "__version__",
    "bounds_from_log",
    "cage",
    "family_from_polygons",
    "load_family",
    "run_object",
]


def __getattr__(name: str) -> Any:
    """Load a public function (or ``__version__``) on first use and keep it."""
    if name == "__version__":
        from scan2cage.app.fingerprint import scan2cage_version

        value = scan2cage_version()
    elif name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
    else:
        raise AttributeError(f"module 'scan2cage' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Root(types.ModuleType):
    """The package module, keeping ``cage`` the function when the subpackage ``cage`` loads.

    Loading ``scan2cage.cage`` makes the import system set the parent's attribute ``cage``
    to the subpackage; that one assignment is dropped (the subpackage stays in
    ``sys.modules``), every other one goes through.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "cage" and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Root
