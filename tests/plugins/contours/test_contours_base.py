"""Contours: sub-pixel extraction from masks and probability maps, orientation, normals, distances; image checks."""

import _contour_synthetic as synth
import numpy as np
import pytest

from probscap.core.contours import Contours, check_image, normalize_image
from probscap.core.geometry import polyline as _polyline
from probscap.core.geometry.view import View
from probscap.errors import InputError


def circle(cu, cv, r, n=2000):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([cu + r * np.cos(t), cv + r * np.sin(t)])


def test_from_mask_of_area_averaged_disc_is_the_circle():
    # the 0.5 iso-line of the linearly interpolated coverage lies within a few hundredths of a px of the true edge
    img = synth.render([circle(31.3, 30.6, 17.2)], (64, 64))
    c = Contours.from_mask(img)
    r = np.hypot(c.outer[:, 0] - 31.3, c.outer[:, 1] - 30.6)
    assert len(c) == 1
    assert np.abs(r - 17.2).mean() < 0.05 and np.abs(r - 17.2).max() < 0.15
    assert abs(c.areas[0] - np.pi * 17.2**2) < 0.01 * np.pi * 17.2**2


def test_from_mask_of_binary_mask_within_quantisation():
    # a binary mask fixes the edge only to within half a pixel; smoothing removes the staircase bias
    img = synth.render([circle(31.3, 30.6, 17.2)], (64, 64))
    c = Contours.from_mask(img >= 0.5)
    r = np.hypot(c.outer[:, 0] - 31.3, c.outer[:, 1] - 30.6)
    assert np.abs(r - 17.2).mean() < 0.25
    assert c.mask.dtype == bool and c.mask.shape == (64, 64)
    assert np.array_equal(c.mask, img >= 0.5)


def test_orientation_normals_and_order():
    big, small = circle(20, 20, 12, 400), circle(50, 48, 5, 400)
    img = synth.render([big, small], (64, 64))
    c = Contours.from_mask(img, min_area=1.0)
    assert len(c) == 2
    assert c.areas[0] > c.areas[1] > 0  # largest first, positive orientation
    for p, n in zip(c.polylines, c.normals):
        assert _polyline.signed_area(p) > 0
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
        centre = p.mean(axis=0)
        radial = (p - centre) / np.linalg.norm(p - centre, axis=1, keepdims=True)
        assert np.min(np.sum(radial * n, axis=1)) > 0.9  # outward
    # min_area drops the small one
    assert len(Contours.from_mask(img, min_area=200.0)) == 1


def test_holes_stay_in_the_mask_but_not_in_the_polylines():
    img = synth.render([circle(32, 32, 20)], (64, 64)) - synth.render([circle(32, 32, 8)], (64, 64))
    c = Contours.from_mask(img)
    assert len(c) == 1
    r = np.hypot(c.outer[:, 0] - 32, c.outer[:, 1] - 32)
    assert abs(r.mean() - 20) < 0.1
    assert not c.mask[32, 32] and c.mask[32, 18]


def test_region_touching_the_border_is_closed_along_it():
    mask = np.zeros((20, 30), dtype=bool)
    mask[:, :10] = True
    c = Contours.from_mask(mask, sigma=0.0)
    assert len(c) == 1
    u, v = c.outer[:, 0], c.outer[:, 1]
    assert u.min() == pytest.approx(-0.5) and v.min() == pytest.approx(-0.5) and v.max() == pytest.approx(19.5)
    assert u.max() == pytest.approx(9.5)


def test_distance_to_matches_the_analytic_circle_distance():
    c = Contours.from_polylines([circle(0, 0, 10, 4000)], (32, 32))
    pts = np.array([[0.0, 0.0], [20.0, 0.0], [3.0, 4.0], [7.0, 7.0]])
    expect = np.abs(np.hypot(pts[:, 0], pts[:, 1]) - 10)
    assert np.allclose(c.distance_to(pts), expect, atol=1e-3)
    nearest, d = c.closest_points(pts[1:])
    assert np.allclose(np.hypot(nearest[:, 0], nearest[:, 1]), 10, atol=1e-3)
    assert np.all(np.isinf(Contours.empty((5, 5)).distance_to(pts)))


def closest_points_reference(points, polylines):
    """Every point against every segment (what ``closest_points_on_polylines`` computed before its KD-tree)."""
    a = np.vstack([p for p in polylines if len(p)])
    d = np.vstack([np.roll(p, -1, axis=0) for p in polylines if len(p)]) - a
    dd = np.einsum("ij,ij->i", d, d)
    dd[dd == 0] = 1.0
    t = np.clip(np.einsum("kij,ij->ki", points[:, None, :] - a[None], d) / dd, 0.0, 1.0)
    q = a[None] + t[..., None] * d[None]
    d2 = np.sum((points[:, None, :] - q) ** 2, axis=2)
    j = np.argmin(d2, axis=1)
    rows = np.arange(len(points))
    return q[rows, j], np.sqrt(d2[rows, j])


def test_closest_points_equal_every_point_against_every_segment():
    """The KD-tree candidates give the all-segments answer exactly: near and far points, ties, tiny polylines."""
    rng = np.random.default_rng(5)
    for trial in range(120):
        polys = synth.irregular_polylines(rng, integer=trial % 3 == 0)  # integer vertices: many equal distances
        pts = rng.uniform(-60, 260, (int(rng.integers(1, 400)), 2))
        if trial % 3 == 0:
            pts = np.round(pts * 2) / 2
        q, d = _polyline.closest_points_on_polylines(pts, polys)
        q_ref, d_ref = closest_points_reference(pts, polys)
        assert np.array_equal(d, d_ref) and np.array_equal(q, q_ref)


def test_from_polylines_orients_drops_duplicates_and_resamples():
    # negative orientation, repeated end
    square = np.array([[0.5, 0.5], [0.5, 9.5], [9.5, 9.5], [9.5, 0.5], [0.5, 0.5]])
    c = Contours.from_polylines([square], (12, 12), spacing=1.0)
    assert len(c.outer) == 36
    assert c.areas[0] == pytest.approx(81.0)
    assert c.mask.sum() == 81 and c.mask[1:10, 1:10].all()  # the pixel centres inside
    e = Contours.empty((4, 6), method="x")
    assert e.is_empty and e.mask.shape == (4, 6) and e.outer.shape == (0, 2) and e.points.shape == (0, 2)


def test_contours_are_read_only_and_validated():
    c = Contours.from_mask(synth.render([circle(10, 10, 5)], (20, 20)))
    with pytest.raises(ValueError):
        c.outer[0, 0] = 1.0
    with pytest.raises(InputError, match="normals"):
        Contours((np.zeros((3, 2)),), (), np.zeros((4, 4), bool))
    with pytest.raises(InputError, match="bool"):
        Contours((), (), np.zeros((4, 4)))


@pytest.mark.parametrize(
    "image, match",
    [
        (None, "None"),
        (np.zeros((16, 16), dtype=complex), "dtype complex128"),
        (np.array([["a"] * 16] * 16), "dtype <U1"),
        (np.zeros(16), "2-dimensional"),
        (np.zeros((16, 16, 3)), "grayscale"),
        (np.zeros((0, 16)), "at least 8x8"),
        (np.zeros((4, 16)), "at least 8x8"),
        (np.full((16, 16), np.nan), "finite"),
        (np.full((16, 16), 3.0), "constant"),
    ],
)
def test_check_image_rejects_bad_images(image, match):
    with pytest.raises(InputError, match=match):
        check_image(image)


def test_check_image_accepts_integer_and_bool_and_checks_the_view():
    img = (synth.render([circle(10, 10, 5)], (20, 24)) * 65535).astype(np.uint16)
    out = check_image(img)
    assert out.dtype == np.float64 and out.shape == (20, 24)
    assert check_image(img > 1000).max() == 1.0
    with pytest.raises(InputError, match="image_shape"):
        check_image(img, view=View.from_angle(0.0, image_shape=(24, 20)))
    check_image(img, view=View.from_angle(0.0, image_shape=(20, 24)))


def test_normalize_image_robust_range():
    rng = np.random.default_rng(0)
    img = rng.normal(100.0, 5.0, (50, 50))
    img[0, 0] = 1e6  # one hot pixel does not squash the rest
    n = normalize_image(img)
    assert n.min() == 0.0 and n.max() == 1.0
    assert 0.3 < np.median(n) < 0.7
