"""Detection that knows when it failed: fragmented, cropped, wrong area or shape -> a warning with the numbers."""

import warnings

import _contour_synthetic as synth
import numpy as np
import pytest

from probscap.core.contour_checks import (
    CheckParams,
    ExpectedSilhouette,
    _hu_signature,
    check_silhouette,
    shape_distance,
)
from probscap.core.contours import Contours
from probscap.core.geometry import polyline as _polyline
from probscap.errors import NoContourWarning, SuspectContourWarning
from probscap.plugins import registry
from probscap.plugins.contours.base import ContourDetector


def ellipse_mask(shape, center, a, b, angle_deg=0.0):
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    t = np.deg2rad(angle_deg)
    x = (u - center[0]) * np.cos(t) + (v - center[1]) * np.sin(t)
    y = -(u - center[0]) * np.sin(t) + (v - center[1]) * np.cos(t)
    return (x / a) ** 2 + (y / b) ** 2 <= 1.0


def test_one_piece_inside_the_image_passes():
    m = ellipse_mask((120, 120), (60, 60), 30, 15, 20)
    r = check_silhouette(m, expected=ExpectedSilhouette(ellipse_mask((120, 120), (50, 70), 30, 15, -40)))
    assert r.problems == () and r.pieces == 1 and r.largest_fraction == 1.0 and r.border_px == 0
    # same ellipse, moved and turned: same pixel count to ~1/perimeter
    assert r.area_ratio == pytest.approx(1.0, abs=0.01)
    assert r.shape_distance < 0.05


def test_two_equal_pieces_are_fragmented():
    m = np.zeros((60, 100), dtype=bool)
    m[10:30, 10:30] = True
    m[10:30, 60:80] = True
    r = check_silhouette(m)
    assert r.pieces == 2 and r.largest_fraction == 0.5 and r.area_px == 800
    assert len(r.problems) == 1 and "fragmented: 2 pieces" in r.problems[0] and "50 %" in r.problems[0]
    # a speck below min_piece_fraction is not a piece
    m2 = np.zeros((60, 100), dtype=bool)
    m2[10:30, 10:30] = True
    m2[50, 90] = True
    assert check_silhouette(m2).pieces == 1 and check_silhouette(m2).problems == ()


def test_border_contact_is_counted_exactly():
    m = np.zeros((50, 50), dtype=bool)
    m[0:10, 5:15] = True  # 10 pixels in row 0
    m[20:30, 40:50] = True  # 10 pixels in the last column (rows 20-29)
    r = check_silhouette(m, params=CheckParams(min_piece_fraction=0.9))
    assert r.border_px == 20 and r.cropped
    assert any("touches the image border along 20 px" in p for p in r.problems)


def test_area_ratio_and_its_threshold():
    m = np.zeros((80, 80), dtype=bool)
    m[20:40, 20:40] = True
    exp = np.zeros((80, 80), dtype=bool)
    exp[10:70, 10:70] = True  # 9 times the area
    r = check_silhouette(m, expected=ExpectedSilhouette(exp))
    assert r.area_ratio == pytest.approx(400 / 3600) and r.expected_area_px == 3600
    assert any("0.11 times the expected 3600" in p for p in r.problems)
    assert not any(
        "area" in p
        for p in check_silhouette(m, expected=ExpectedSilhouette(exp), params=CheckParams(area_ratio=10)).problems
    )


def test_hu_signature_of_an_ellipse_matches_its_closed_form():
    # first Hu invariant of a uniform ellipse with semi-axes a, b: (a/b + b/a) / (4 pi)
    a, b = 60.0, 20.0
    m = ellipse_mask((200, 200), (100, 100), a, b, 30)
    h1 = (a / b + b / a) / (4 * np.pi)
    # the digitised ellipse differs by about one pixel's width along its outline: relative error ~ 1 / b
    assert _hu_signature(m)[0] == pytest.approx(-np.log10(h1), abs=np.log10(1 + 1.0 / b))
    # invariant to translation, rotation and scale
    m2 = ellipse_mask((200, 200), (80, 120), 0.8 * a, 0.8 * b, -50)
    assert shape_distance(m, m2) < 0.05
    assert shape_distance(m, ellipse_mask((200, 200), (100, 100), 40, 40)) > 1.5  # a disc is not that ellipse


def test_expected_silhouette_of_a_sphere_has_its_disc_area():
    from _scene_helpers import sphere_mesh

    from probscap.core.geometry import View

    R = 20.0
    mesh = sphere_mesh((0.0, 0.0, 0.0), R, subdivisions=4)
    e = ExpectedSilhouette.from_mesh(mesh, View.from_angle(0.0, image_shape=(64, 64), isocenter=(0.0, 0.0, 0.0)))
    # pi R^2 px², give or take the outline (2 pi R px) times half a pixel: the projected triangles are filled
    # conservatively (their boundary pixels included) at twice the resolution, then averaged down
    assert e.area_px == pytest.approx(np.pi * R**2, abs=0.5 * 2 * np.pi * R)


class _Fixed(ContourDetector):
    """A detector that returns a given mask."""

    name = "fixed"

    def __init__(self, mask):
        super().__init__()
        self._mask = mask

    def _detect(self, image, view):
        return Contours.from_mask(self._mask, method=self.name)


def test_detect_warns_with_the_numbers_and_keeps_them():
    m = np.zeros((64, 64), dtype=bool)
    m[10:30, 10:30] = True
    m[40:60, 35:55] = True
    det = _Fixed(m)
    with pytest.warns(
        SuspectContourWarning,
        match=r"fixed: the contour found is suspect: the mask is fragmented: 2 "
        r"pieces",
    ):
        c = det.detect(np.random.default_rng(0).random((64, 64)))
    assert isinstance(SuspectContourWarning("x"), NoContourWarning)
    assert c.checks["pieces"] == 2 and c.checks["area_px"] == 800 and len(c.polylines) == 2
    one = np.zeros((64, 64), dtype=bool)
    one[20:40, 20:40] = True
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoContourWarning)
        c = _Fixed(one).detect(np.ones((64, 64)) + np.eye(64), expected=one)
    assert c.checks["problems"] == [] and c.checks["area_ratio"] == 1.0


@pytest.mark.parametrize("name", ["canny", "sobel"])
@pytest.mark.parametrize("polarity", ["bright", "dark"])
def test_edge_detectors_close_a_silhouette_cut_by_the_border_and_warn(name, polarity):
    det = registry.select("contours", name)
    for seed in range(4):
        exact = synth.blob(seed, center=(18, 60), radius=30, amplitude=0.3)  # reaches past u = 0
        img = synth.render([exact], (128, 128))
        if polarity == "dark":
            img = 1.0 - img
        truth = _polyline.fill_polygons([exact], img.shape)
        with pytest.warns(SuspectContourWarning, match="cropped"):
            c = det.detect(img)
        dice = 2 * np.count_nonzero(c.mask & truth) / (np.count_nonzero(c.mask) + np.count_nonzero(truth))
        # the whole visible part is found (before, only interior holes were left), to about the boundary pixels
        assert dice > 0.98, (seed, dice)
        # the run along the border, each of its two ends to within a pixel
        assert abs(c.checks["border_px"] - np.count_nonzero(truth[:, 0])) <= 2
        # off the border the outline is the bone's: within a fraction of a pixel of the exact polygon
        pts = c.outer[c.outer[:, 0] > 2.0]
        assert float(_polyline.distances_to_polylines(pts, [exact]).mean()) < 0.3
        # along the border the outline is the border (u = -0.5 within a pixel), not pulled inwards
        on = c.outer[c.outer[:, 0] <= 2.0]
        assert len(on) > 0 and np.all(on[:, 0] > -1.5)


def test_a_silhouette_inside_the_image_is_not_touched_by_the_border_rule():
    det = registry.select("contours", "canny")
    exact = synth.blob(3, center=(64, 64), radius=30, amplitude=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoContourWarning)
        c = det.detect(synth.render([exact], (128, 128)))
    assert c.checks["border_px"] == 0 and c.checks["problems"] == []
