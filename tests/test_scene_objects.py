"""Objects on a support plane (perception/scene_objects.py) on point sets made by hand."""

import numpy as np
import pytest

from scan2cage.errors import InvalidInput
from scan2cage.perception.scene_objects import SceneObjectOptions, find_objects


def _table(rng, z=0.7, tilt=0.0, n=20_000):
    xy = rng.uniform(-0.5, 0.5, size=(n, 2))
    return np.column_stack([xy, z + tilt * xy[:, 0] + rng.normal(0, 0.002, n)])


def _box(rng, lo, hi, n=20_000):
    return rng.uniform(lo, hi, size=(n, 3))


def test_three_boxes_on_a_table_are_three_objects_largest_first():
    rng = np.random.default_rng(0)
    boxes = [((-0.3, -0.3, 0.7), (-0.2, -0.2, 0.9), 30_000),
             ((0.1, 0.1, 0.7), (0.2, 0.25, 0.8), 20_000),
             ((0.3, -0.3, 0.7), (0.35, -0.25, 0.75), 5000)]
    points = np.vstack([_table(rng), *(_box(rng, lo, hi, n) for lo, hi, n in boxes)])
    found = find_objects(points)
    assert found.plane_z == pytest.approx(0.7, abs=0.002)
    assert found.tilt_deg < 1
    assert len(found.objects) == 3
    margin = found.options.margin
    for (roi, count), (lo, hi, n) in zip(found.objects, boxes, strict=True):
        lo_found, hi_found = np.array(roi[:3]), np.array(roi[3:])
        above = lo[2] + 2 * found.options.plane_distance  # returns on the table are cut
        assert count == pytest.approx(n * (hi[2] - above) / (hi[2] - lo[2]), rel=0.1)
        assert np.allclose(lo_found[:2], np.array(lo[:2]) - margin, atol=0.005)
        assert np.allclose(hi_found, np.array(hi) + margin, atol=0.005)
        assert lo_found[2] == pytest.approx(0.7 - margin, abs=0.003)
    assert found.z_cut == pytest.approx(0.71, abs=0.002)


def test_objects_closer_than_the_gap_are_one():
    rng = np.random.default_rng(1)
    points = np.vstack([_table(rng), _box(rng, (0, 0, 0.7), (0.1, 0.1, 0.8)),
                        _box(rng, (0.11, 0, 0.7), (0.2, 0.1, 0.8))])
    assert len(find_objects(points).objects) == 1
    apart = find_objects(points, SceneObjectOptions(cluster_gap=0.005, min_points=10))
    (a, na), (b, nb) = apart.objects[:2]  # then the two boxes (and specks of sparse sampling)
    centres = sorted(0.5 * (roi[0] + roi[3]) for roi in (a, b))
    assert centres == pytest.approx([0.05, 0.155], abs=0.01)
    assert min(na, nb) > 10 * max((n for _, n in apart.objects[2:]), default=0)


def test_a_tilted_plane_or_an_empty_table_is_refused():
    rng = np.random.default_rng(2)
    with pytest.raises(InvalidInput, match="tilted"):
        find_objects(np.vstack([_table(rng, tilt=0.5), _box(rng, (0, 0, 0.8), (0.1, 0.1, 0.9))]))
    with pytest.raises(InvalidInput, match="nothing stands"):
        find_objects(_table(rng))
