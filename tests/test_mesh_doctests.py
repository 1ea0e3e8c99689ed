"""The examples in the 3D geometry modules' docstrings run and hold."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["scan2cage.geometry.polyhedron", "scan2cage.geometry.containment",
           "scan2cage.geometry.mesh", "scan2cage.geometry.simplify", "scan2cage.cells.spatial"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name),
                             optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
