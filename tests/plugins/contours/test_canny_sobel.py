"""canny and sobel: within 1 px (mean) of exact silhouettes; automatic and configured thresholds."""

import _contour_synthetic as synth
import numpy as np
import pytest

from probscap.core.geometry import polyline as _polyline
from probscap.errors import NoContourWarning
from probscap.plugins import registry
from probscap.plugins.contours._edges import auto_thresholds, gradients, noise_sd

EDGE = ["canny", "sobel"]


def mean_errors(contours, exact):
    """Mean distance detected -> exact and exact -> detected, px."""
    return (
        float(_polyline.distances_to_polylines(contours.points, [exact]).mean()),
        float(_polyline.distances_to_polylines(exact, contours.polylines).mean()),
    )


@pytest.mark.parametrize("name", EDGE)
@pytest.mark.parametrize("polarity", ["bright", "dark"])
def test_area_averaged_silhouettes_within_a_fraction_of_a_pixel(name, polarity):
    det = registry.select("contours", name)
    errs = []
    for seed in range(8):
        exact = synth.blob(seed, center=(64, 62), radius=34, amplitude=0.35)
        img = synth.render([exact], (128, 128))
        if polarity == "dark":
            img = 1.0 - img
        c = det.detect(img)
        assert len(c) == 1
        errs.append(mean_errors(c, exact))
    errs = np.array(errs)
    # gradient-maximum edges of an area-averaged step are exact up to interpolation and curvature (~0.1 px)
    assert errs.mean(axis=0).max() < 0.2 and errs.max() < 0.3


@pytest.mark.parametrize("name", EDGE)
def test_binary_masks_within_one_pixel(name):
    # a binary (not anti-aliased) silhouette: the edge is known only to +-0.5 px, so the mean error is about 0.25 px
    det = registry.select("contours", name)
    for seed in range(6):
        exact = synth.blob(100 + seed, center=(100, 104), radius=60, harmonics=5, amplitude=0.4)
        img = (synth.render([exact], (207, 207)) >= 0.5).astype(np.uint8) * 255
        c = det.detect(img)
        d_det, d_exact = mean_errors(c, exact)
        assert d_det < 0.5 and d_exact < 0.5
        dice = 2 * np.sum(c.mask & (img > 0)) / (c.mask.sum() + (img > 0).sum())
        assert dice > 0.98


@pytest.mark.parametrize("name, sd, tol", [("canny", 0.05, 0.3), ("canny", 0.1, 0.3), ("sobel", 0.05, 0.3)])
def test_noisy_silhouettes(name, sd, tol):
    det = registry.select("contours", name)
    rng = np.random.default_rng(5)
    for seed in range(4):
        exact = synth.blob(seed, center=(64, 62), radius=34, amplitude=0.3)
        img = synth.render([exact], (128, 128)) + rng.normal(0, sd, (128, 128))
        c = det.detect(img)
        assert max(mean_errors(c, exact)) < tol


def test_canny_follows_a_faint_blade_attached_to_a_bright_body():
    # a grayscale DRR-like object: faint everywhere (0.1) with a bright thick part; hysteresis keeps the faint outline
    exact = synth.blob(0, center=(64, 60), radius=35, amplitude=0.3)
    v, u = np.mgrid[0:128, 0:128]
    img = synth.render([exact], (128, 128)) * (0.1 + np.exp(-((u - 70) ** 2 + (v - 50) ** 2) / 200.0))
    c = registry.select("contours", "canny").detect(img)
    assert max(mean_errors(c, exact)) < 0.3


@pytest.mark.parametrize("name", EDGE)
def test_noise_alone_gives_no_contour(name):
    det = registry.select("contours", name)
    rng = np.random.default_rng(1)
    for img in (rng.normal(size=(64, 64)), rng.uniform(size=(64, 64))):
        with pytest.warns(NoContourWarning):
            assert det.detect(img).is_empty


@pytest.mark.parametrize("name", EDGE)
def test_thresholds_are_configurable(name):
    img = synth.render([synth.blob(1, center=(32, 32), radius=16)], (64, 64))
    too_high = registry.select("contours", name, {"low_threshold_per_mm": 5.0, "high_threshold_per_mm": 10.0})
    with pytest.warns(NoContourWarning):
        assert too_high.detect(img).is_empty
    unrefined = registry.select("contours", name, {"search_mm": 0.0, "spacing_mm": 2.0})
    c = unrefined.detect(img)
    assert len(c) == 1
    step = np.linalg.norm(np.diff(c.outer, axis=0), axis=1)
    assert abs(step.mean() - 2.0) < 0.1


def test_automatic_thresholds_follow_contrast_and_noise():
    img = synth.render([synth.blob(2, center=(32, 32), radius=16)], (64, 64))
    smooth, du, dv = gradients(img, 1.0)
    lo, hi = auto_thresholds(smooth, np.hypot(du, dv), 1.0, 0.1)
    # unit step, s = hypot(1, 0.5): peak gradient 1 / (s sqrt(2 pi)) = 0.357 per px; a tenth of it
    assert hi == pytest.approx(0.1 / (np.hypot(1.0, 0.5) * np.sqrt(2 * np.pi)), rel=0.1)
    assert lo == pytest.approx(0.4 * hi)
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.2, (200, 200))
    assert noise_sd(noise) == pytest.approx(0.2, rel=0.05)
    assert noise_sd(noise + img.repeat(4, 0).repeat(4, 1)[:200, :200]) == pytest.approx(0.2, rel=0.1)


@pytest.mark.parametrize("name", EDGE)
def test_sizes_in_mm_find_the_same_outline_at_any_pixel_size_and_the_pyramid_loses_nothing(name):
    """One 90 x 70 mm blob imaged at 1 mm and at 0.1 mm pixels (binary, so the edge is known to +-0.5 px).

    Every size is in mm at the object, so both give about one vertex per mm of outline (spacing_mm = 1). At 0.1 mm
    the regions are found on the image binned to 0.5 mm and refined at full resolution, which must stay within the
    binary image's +-0.5 px as the full-resolution detection does.
    """
    from probscap.core.geometry import View

    lengths, errors = {}, {}
    for pixel in (1.0, 0.1):
        n = int(round(120 / pixel))
        exact = synth.blob(7, center=(0.5 * n, 0.5 * n), radius=40 / pixel, harmonics=3, amplitude=0.2)
        img = _polyline.fill_polygons([exact], (n, n)).astype(np.uint8)  # pixel centres inside
        view = View.from_angle(0.0, image_shape=(n, n), pixel_spacing=pixel)
        runs = {"pyramid": {}} if pixel == 1.0 else {"pyramid": {}, "full resolution": {"coarse_mm": 0.0}}
        for run, params in runs.items():
            c = registry.select("contours", name, params).detect(img, view)
            assert len(c) == 1, run
            d_det, d_exact = mean_errors(c, exact)
            assert d_det < 0.5 and d_exact < 0.5, (pixel, run, d_det, d_exact)
            lengths[(pixel, run)] = len(c.outer)
            errors[(pixel, run)] = d_det
    perimeter_mm = float(np.sum(np.linalg.norm(np.diff(np.vstack([exact, exact[:1]]), axis=0), axis=1))) * 0.1
    for key, m in lengths.items():
        assert abs(m - perimeter_mm) < 0.03 * perimeter_mm, (key, m, perimeter_mm)
    # both refine onto the same gradient ridge, sampled at other points along it: the staircase's 0.29 px SD over
    # ~260 vertices leaves their means within a few hundredths of a pixel
    assert abs(errors[(0.1, "pyramid")] - errors[(0.1, "full resolution")]) < 0.05
