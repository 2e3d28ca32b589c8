"""Calibration frames: box corners, lattices, projections, calibrating views from them."""

import numpy as np
import pytest
from _geometry_cases import random_view

from probscap.core.geometry import DEFAULT_BOX_SIZE, CalibrationFrame, View, box_corners
from probscap.errors import DegenerateGeometryError, InputError


def test_box_corners_order():
    c = box_corners([0, 0, 0], [1, 2, 3])
    assert c.shape == (8, 3)
    np.testing.assert_array_equal(c[0], [0, 0, 0])
    np.testing.assert_array_equal(c[1], [0, 0, 3])
    np.testing.assert_array_equal(c[2], [0, 2, 0])
    np.testing.assert_array_equal(c[4], [1, 0, 0])
    np.testing.assert_array_equal(c[7], [1, 2, 3])
    assert len({tuple(p) for p in c}) == 8


def test_centred_box_is_the_dissertations_volume():
    f = CalibrationFrame.centred_box()
    np.testing.assert_allclose(f.upper - f.lower, DEFAULT_BOX_SIZE)
    np.testing.assert_allclose(f.points.mean(axis=0), 0.0)
    assert DEFAULT_BOX_SIZE == (207.0, 89.0, 135.0)


def test_around_points_with_margin():
    pts = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, 0.0], [0.0, -1.0, 9.0]])
    f = CalibrationFrame.around(pts, margin=2.0)
    np.testing.assert_allclose(f.lower, [-6.0, -3.0, -2.0])
    np.testing.assert_allclose(f.upper, [3.0, 7.0, 11.0])
    with pytest.raises(InputError, match="empty"):
        CalibrationFrame.around(np.zeros((0, 3)))


def test_lattice():
    f = CalibrationFrame.lattice([0, 0, 0], [2, 4, 6], (3, 2, 4))
    assert f.points.shape == (24, 3)
    assert {tuple(p) for p in box_corners([0, 0, 0], [2, 4, 6])} <= {tuple(p) for p in f.points}
    same = CalibrationFrame.lattice([0, 0, 0], [2, 4, 6], (2, 2, 2))
    assert {tuple(p) for p in same.points} == {tuple(p) for p in box_corners([0, 0, 0], [2, 4, 6])}
    with pytest.raises(InputError, match="three counts >= 2"):
        CalibrationFrame.lattice([0, 0, 0], [1, 1, 1], (1, 2, 2))


def test_flat_box_is_degenerate():
    with pytest.raises(DegenerateGeometryError, match="no positive extent along y.*coplanar"):
        box_corners([0, 5, 0], [1, 5, 1])


def test_points_are_read_only():
    f = CalibrationFrame.centred_box()
    with pytest.raises(ValueError):
        f.points[0, 0] = 1.0


def test_project_and_observe():
    views = [View.from_angle(0), View.from_angle(90, kind="perspective")]
    f = CalibrationFrame.centred_box()
    exact = f.project(views)
    for v, uv in zip(views, exact):
        np.testing.assert_array_equal(uv, v.project(f.points))
    a = f.observe(views, noise_sd=0.5, rng=3)
    b = f.observe(views, noise_sd=0.5, rng=3)
    np.testing.assert_array_equal(a[0], b[0])
    assert 0.1 < np.std(a[0] - exact[0]) < 1.0
    r = f.observe(views, round_to_pixel=True)
    assert np.all(r[1] == np.round(r[1])) and np.abs(r[1] - exact[1]).max() <= 0.5
    np.testing.assert_array_equal(f.observe(views)[0], exact[0])


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_calibrate_any_set_of_views_from_the_frame(kind):
    rng = np.random.default_rng(21)
    views = [random_view(rng, kind, name=f"v{i}") for i in range(3)]
    f = CalibrationFrame.lattice([-80, -60, -70], [80, 60, 70])
    results = f.calibrate(views)
    for view, res in zip(views, results):
        assert res.view.name == view.name and res.view.image_shape == view.image_shape
        assert res.kind == kind
        np.testing.assert_allclose(res.view.project(f.points), view.project(f.points), atol=1e-8)
    with pytest.raises(InputError, match="one \\(K, 2\\) array per view"):
        f.calibrate(views, pixels=f.project(views)[:2])
