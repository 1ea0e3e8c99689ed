"""The sparse reconstruction is reproducible: same views, same options → the same points.

A resumable batch skips a log whose input and settings are unchanged, and the Dask and
local paths must agree, so two runs may not differ. pycolmap's multi-threaded feature
extraction numbers the images in the order they finish; its points then differed from run
to run on this log (12 views), which is why extraction runs on one thread; incremental
mapping on two threads gave its points in a different order now and then (1 run in 4 or so),
so mapping runs on one too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scan2cage.ingest.loader import open_view_log
from scan2cage.multiview.selection import select_views
from scan2cage.multiview.sfm import SfmOptions, reconstruct

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"


@pytest.mark.parametrize("path", ["known_poses", "mapping"])
def test_two_reconstructions_of_the_same_views_give_the_same_points(path):
    with open_view_log(SAMPLE / "mug_colour_ring24_table.mcap") as src:
        views, _ = select_views(src.views())
    views = views[::2]
    options = SfmOptions(num_threads=2, path=path)  # matching on 2 threads
    runs = [reconstruct(views, options) for _ in range(3)]
    assert runs[0].path == path and len(runs[0].points) > 100
    for other in runs[1:]:
        assert np.array_equal(other.points, runs[0].points)
        assert np.array_equal(other.track_view, runs[0].track_view)
