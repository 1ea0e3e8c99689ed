"""The real fox photos: reconstructed with their COLMAP poses held fixed, bounded, pictured.

The fox's true shape is unknown, so the checks are the reconstruction's own
quality (views registered, reprojection error, pose consistency) and that
every reconstructed point in the region lies in P⁺. Units are COLMAP's
(arbitrary): the cameras stand 4–6 units from the figurine.
"""

from __future__ import annotations

import numpy as np
import pytest
from convert_fox import convert
from ingest_helpers import REALDATA

from scan2cage.multiview.pipeline import MultiviewOptions, carve, multiview_rays
from scan2cage.multiview.selection import ViewSelection
from scan2cage.multiview.sfm import SfmOptions
from scan2cage.multiview.uncertainty import PointErrorModel
from scan2cage.perception.assumptions import SensorAssumptions
from scan2cage.report.plot_bounds import plot_bounds

CENTRE = np.array([0.1, -0.1, -0.1])  # where the 20 optical axes pass closest
ROI = (*(CENTRE - 2.0), *(CENTRE + 2.0))
FOX = SensorAssumptions(range_noise=0.0, min_thickness=0.4, min_feature_radius=0.2,
                        voxel_size=0.05)  # fox units; ears ≈ 0.5 thick
OPTIONS = MultiviewOptions(
    selection=ViewSelection(max_views=12),  # 12 of the 20 photos keep the test short
    sfm=SfmOptions(max_image_size=640),  # SIFT on 360×640 copies of the 1080×1920 photos
    errors=PointErrorModel(pixel_sigma=1.0),  # JPEG photos: keypoints good to 3 px
    max_grid_side=512)


@pytest.fixture(scope="module")
def fox(tmp_path_factory):
    path = tmp_path_factory.mktemp("fox") / "fox.mcap"
    assert convert(REALDATA / "fox", path) == 20
    return multiview_rays(path, roi=ROI, assumptions=FOX, options=OPTIONS)


def test_fox_reconstructs_with_the_given_poses(fox):
    report = fox.model.report
    assert report["path"] == "known_poses"
    assert report["views"] == 12 and report["views_registered"] == 12
    assert report["pose_check"]["median_px"] < 2.0  # the given poses explain the matches
    assert report["reprojection_error_px"]["mean"] < 2.5
    assert report["reprojection_error_px"]["max"] < 4.0 + 1e-9  # COLMAP's filter
    assert fox.points.usable.sum() > 50


def test_fox_points_lie_in_the_outer_bound_and_the_picture_is_written(fox, tmp_path):
    bounds = carve(fox)
    points = fox.points.points[fox.points.usable]
    inside = np.all((points >= ROI[:3]) & (points <= ROI[3:]), axis=1)
    assert inside.sum() > 10
    grid = bounds.outer.grid
    cells = np.floor((points[inside] - grid.origin) / grid.cell).astype(int)
    assert bounds.outer.mask[tuple(cells.T)].all()
    assert not bounds.inner.mask.any() or np.all(bounds.inner.mask <= bounds.outer.mask)
    assert 0.0 <= bounds.stats["unknown_fraction"]
    plot_bounds(bounds, tmp_path / "fox_bounds.png")
    assert (tmp_path / "fox_bounds.png").stat().st_size > 10_000
