"""The verdict's silhouette limits grow with the contours' measured error (issue 15).

A fit is flagged when its silhouette misfit is more than the model and the
detector's errors explain: limit = hypot(model's share in mm, k x error SD x mm
per px). The statistical case is a sphere (its silhouette an exact circle)
against a contour whose radius errs by a smooth random function e of RMS sigma
(slopes small, so the distance is the radial error to first order): at the
true shape the mean distance is the mean of |e|, about sigma sqrt(2/pi) (e is
Gaussian at every angle), which the limit of a detector that claims its own
sigma must accept and the limit of one that claims far less must not.
"""

import warnings

import _reconstruction_cases as rc
import numpy as np
import pytest
from _scene_helpers import sphere_mesh

from probscap.core.contours import Contours
from probscap.core.geometry import View
from probscap.core.pipeline import silhouette_limits, silhouette_residuals, silhouette_verdict
from probscap.core.pipeline_settings import ReconstructSettings
from probscap.errors import UnreliableReconstructionWarning
from probscap.workflows.config import load_config
from probscap.workflows.reconstruct import reconstruct


def test_the_limits_add_the_detector_error_in_quadrature():
    s = ReconstructSettings()
    assert silhouette_limits(s) == (s.max_silhouette_mm, s.max_silhouette_p95_mm)  # no error model: mm alone
    mean, p95 = silhouette_limits(s, 2.0, 0.5)  # 2 px of 0.5 mm: 1 mm
    assert mean == pytest.approx(np.sqrt(1.5**2 + (1.25 * 1.0) ** 2), rel=1e-12)
    assert p95 == pytest.approx(np.sqrt(3.0**2 + (3.5 * 1.0) ** 2), rel=1e-12)
    off = ReconstructSettings(max_silhouette_sd=0.0, max_silhouette_p95_sd=0.0)
    assert silhouette_limits(off, 2.0, 0.5) == (1.5, 3.0)


def test_the_verdict_takes_each_views_error_sd_and_pixel_size():
    s = ReconstructSettings()
    sd = {"AP": 2.0, "LAT": 2.0}
    lim = np.hypot(1.5, 1.25 * 2.0)  # 2.915 mm at 1 mm per px
    res = {
        "AP": {"mean": lim - 0.01, "p95": 4.0, "mm_per_px": 1.0},
        "LAT": {"mean": lim + 0.01, "p95": 4.0, "mm_per_px": 1.0},
    }
    (reason,) = silhouette_verdict(res, s, sd)
    assert "view 'LAT'" in reason and f"limit {lim:.3g} mm" in reason and "error SD of 2 px" in reason
    assert silhouette_verdict(res, s) != []  # without the error model both views are beyond 1.5 mm
    # the same misfit at 0.5 mm pixels: the detector's 2 px are 1 mm, the limit hypot(1.5, 1.25) = 1.95 mm
    half = {n: {**d, "mm_per_px": 0.5} for n, d in res.items()}
    assert len(silhouette_verdict(half, s, sd)) == 2
    lim95 = np.hypot(3.0, 3.5 * 2.0)
    tail = {"AP": {"mean": 1.0, "p95": lim95 + 0.01, "mm_per_px": 1.0}}
    (reason,) = silhouette_verdict(tail, s, {"AP": 2.0})
    assert "95th percentile" in reason and f"limit {lim95:.3g} mm" in reason


def _wobbly_circle(view: View, centre_px: np.ndarray, radius_px: float, sd_px: float, seed: int):
    """Contours at the 0.5 iso-line of a smooth field whose boundary is the circle's radius plus a smooth error of
    RMS ``sd_px`` (Fourier modes 2-8), and the error's mean absolute value over the angle, px."""
    rng = np.random.default_rng(seed)
    k = np.arange(2, 9)[:, None, None]
    a, b = rng.normal(size=k.shape), rng.normal(size=k.shape)

    def error(ang: np.ndarray) -> np.ndarray:
        return (a * np.cos(k * ang) + b * np.sin(k * ang)).sum(axis=0)

    theta = np.linspace(0.0, 2.0 * np.pi, 4096, endpoint=False)[None]
    scale = sd_px / np.sqrt(np.mean(error(theta) ** 2))
    rows, cols = view.image_shape
    v, u = np.mgrid[0:rows, 0:cols].astype(float)
    du, dv = u - centre_px[0], v - centre_px[1]
    boundary = radius_px + scale * error(np.arctan2(dv, du))
    prob = 1.0 / (1.0 + np.exp(-(boundary - np.hypot(du, dv)) / 0.7))
    return Contours.from_mask(prob, binary=False, method="test"), float(np.mean(np.abs(scale * error(theta))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_true_shape_passes_with_the_detectors_own_error_and_fails_with_a_smaller_claim(seed):
    sd = 3.0
    view = View.from_angle(0.0, name="AP", image_shape=(207, 207), pixel_spacing=1.0)
    sphere = sphere_mesh((0.0, 0.0, 0.0), 80.0)
    centre = view.project(np.zeros((1, 3)))[0]
    detected, mean_abs = _wobbly_circle(view, centre, 80.0, sd, seed)
    assert mean_abs == pytest.approx(sd * np.sqrt(2.0 / np.pi), rel=0.3)  # one draw of a Gaussian process
    res = silhouette_residuals(sphere, {"AP": view}, {"AP": detected})
    # the misfit at the true shape is the detector's error (the sphere's 80 mm facets: 0.3 px within the circle)
    assert res["AP"]["mean"] == pytest.approx(mean_abs, rel=0.15)
    assert res["AP"]["p95"] == pytest.approx(1.96 * sd, rel=0.15)  # the 95th percentile of |N(0, sd^2)|
    s = ReconstructSettings()
    assert silhouette_verdict(res, s, {"AP": sd}) == []  # the detector's own error explains it
    (reason,) = silhouette_verdict(res, s, {"AP": 0.5})  # a detector claiming 0.5 px cannot explain it
    assert "more than the model and the detector's measured error explain" in reason


def test_the_reconstruction_reports_the_limits_from_its_contours_error_model():
    model, truth, vs, images, _, _ = rc.case(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)  # the ellipsoid's half turn: ambiguous
        rec = reconstruct(images, vs, load_config({"reconstruct": {"measure_memory": False}}), model=model)
    s = ReconstructSettings()
    for name, d in rec.diagnostics["silhouette_mm"].items():
        sd = rec.contours[name].error_sd_px
        assert (d["limit_mean"], d["limit_p95"]) == pytest.approx(silhouette_limits(s, sd, d["mm_per_px"]), rel=1e-12)
        assert d["limit_mean"] > s.max_silhouette_mm  # the detector's share is there
