"""Bad multi-view input: a clear error or a counted, reported skip — never a silent bound."""

from __future__ import annotations

import numpy as np
import pytest
from multiview_helpers import write_views

from scan2cage.errors import InvalidInput
from scan2cage.ingest.camera import CameraModel
from scan2cage.ingest.colourimage import CameraView
from scan2cage.multiview.pipeline import MultiviewOptions, multiview_bounds
from scan2cage.multiview.sfm import SfmOptions, reconstruct
from scan2cage.synthetic.viewpoints import OPTICAL_FROM_BODY, look_at

ROI = (-0.1, -0.1, 0.7, 0.1, 0.1, 0.9)


def _texture(seed: int) -> np.ndarray:
    """A random-blob picture (SIFT finds plenty in it): 8×8 blocks of random colour."""
    rng = np.random.default_rng(seed)
    return np.kron(rng.integers(0, 256, (30, 40, 3)), np.ones((8, 8, 1))).astype(np.uint8)


def _poses(count: int) -> list[np.ndarray]:
    return [look_at([0.3, 0.02 * i, 1.0], [0, 0, 0.8]) @ OPTICAL_FROM_BODY for i in range(count)]


def test_a_single_view_is_too_few(tmp_path):
    path = write_views(tmp_path / "one.mcap", [_texture(0)], _poses(1), roi=ROI)
    with pytest.raises(InvalidInput, match=r"1 usable view\(s\).*at least 2"):
        multiview_bounds(path)
    with pytest.raises(InvalidInput, match="at least 2 views"):
        reconstruct([])


def test_views_that_share_nothing(tmp_path):
    # unrelated pictures from nearby poses: no pair has enough verified matches
    images = [_texture(1), _texture(2), _texture(3)]
    path = write_views(tmp_path / "apart.mcap", images, _poses(3), roi=ROI)
    with pytest.raises(InvalidInput, match="share 15 verified feature matches"):
        multiview_bounds(path)
    # views facing away from each other are not even paired
    camera = CameraModel(320, 240, np.array([[262.5, 0, 159.5], [0, 262.5, 119.5], [0, 0, 1]]))
    back = [CameraView(0, f"/c#{i}", "c", _texture(4), camera,
                       look_at([0, 0, 1], [x, 0, 1]) @ OPTICAL_FROM_BODY)
            for i, x in enumerate((1.0, -1.0))]
    with pytest.raises(InvalidInput, match=r"pairs tried: 0"):
        reconstruct(back, SfmOptions())


def test_images_without_camera_info(tmp_path):
    path = write_views(tmp_path / "noinfo.mcap", [_texture(0)] * 3, _poses(3), roi=ROI,
                       info=False)
    with pytest.raises(InvalidInput, match="no colour Image or CompressedImage topic with a "
                                           "CameraInfo"):
        multiview_bounds(path)


@pytest.mark.parametrize("bad", ["garbage", "yuv422"])
def test_unreadable_images_are_counted_skips(tmp_path, bad):
    path = write_views(tmp_path / "bad.mcap", [_texture(0)] * 3, _poses(3), roi=ROI,
                       formats=[bad, "png", bad])
    with pytest.raises(InvalidInput) as err:
        multiview_bounds(path)
    message = str(err.value)
    assert "1 usable view(s)" in message
    reason = "cannot be decoded" if bad == "garbage" else "Image encoding 'yuv#'"
    assert reason in message and "1 read, 2 skipped" in message


def test_options_are_checked():
    with pytest.raises(InvalidInput, match="reconstruction path"):
        SfmOptions(path="guess")
    with pytest.raises(InvalidInput, match="see_through_fraction"):
        MultiviewOptions(see_through_fraction=0.0)
    with pytest.raises(InvalidInput, match="max_image_size"):
        SfmOptions(max_image_size=10)
