"""The examples in the ingest modules' docstrings run and hold."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["camera", "colourimage", "depthimage", "fields", "laserscan", "laserscan_cdr", "loader",
           "neighbours",
           "pointcloud2", "schemas", "source", "tf", "writer"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"scan2cage.ingest.{name}")
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_fox_example():
    import convert_fox
    result = doctest.testmod(convert_fox)
    assert result.attempted > 0 and result.failed == 0
