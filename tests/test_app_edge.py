"""Thread counts and log levels are decided at the process edge, not in the libraries."""

from __future__ import annotations

import os

import pycolmap

from scan2cage.app.edge import library_threads, quiet_library_logs
from scan2cage.bounds_any import _with_threads
from scan2cage.multiview import sfm
from scan2cage.multiview.dense import DenseOptions
from scan2cage.multiview.pipeline import MultiviewOptions
from scan2cage.multiview.sfm import SfmOptions


def test_matching_threads_are_the_parameter_not_the_environment(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    assert sfm._threads(SfmOptions()) == (os.cpu_count() or 1)
    assert sfm._threads(SfmOptions(num_threads=3)) == 3
    assert library_threads() == 7  # the edge reads it and passes it down


def test_the_edge_share_fills_only_the_pools_left_unset():
    filled = _with_threads(MultiviewOptions(dense=DenseOptions()), 1)
    assert filled.sfm.num_threads == 1 and filled.dense.num_threads == 1
    chosen = MultiviewOptions(sfm=SfmOptions(num_threads=2), dense=None)
    assert _with_threads(chosen, 1).sfm.num_threads == 2
    assert _with_threads(chosen, 1).dense is None
    assert _with_threads(chosen, None) is chosen


def test_quiet_library_logs_sets_pycolmap_unless_the_user_chose(monkeypatch):
    monkeypatch.delenv("GLOG_minloglevel", raising=False)
    monkeypatch.setattr(pycolmap.logging, "minloglevel", 0)
    quiet_library_logs()
    assert pycolmap.logging.minloglevel == 2 and os.environ["GLOG_minloglevel"] == "2"
    monkeypatch.setenv("GLOG_minloglevel", "1")
    quiet_library_logs()
    assert pycolmap.logging.minloglevel == 1
