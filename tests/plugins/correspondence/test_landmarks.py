"""The ``landmarks`` correspondence: triangulation with covariance, single-view rays, detection, bad input."""

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.geometry import point_covariance
from probscap.errors import InputError
from probscap.plugins import registry
from probscap.plugins.correspondence.landmarks import LandmarkCorrespondence


def test_it_is_registered():
    assert registry.load("correspondence", "landmarks") is LandmarkCorrespondence


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_exact_2d_landmarks_triangulate_to_the_3d_ones_with_the_dlt_covariance(kind):
    model, truth, vs, images, lm2, lm3 = rc.case(1, kind)
    plug = LandmarkCorrespondence(ids=["A", "C", "D"], sd_mm=0.7)
    obs = plug.observe({}, vs, model, landmarks2d=lm2)
    assert obs.labels == ("A", "C", "D") and set(obs.kinds) == {"landmark"}
    X = np.stack([lm3[k] for k in obs.labels])
    assert np.abs(obs.targets - X).max() < 1e-8
    # 0.7 mm at the object in each view's pixels: 0.7 px at 1 mm, 0.7 / (800 / 900) px for the perspective pair
    sd_px = 0.7 / (1.0 if kind == "parallel" else 800.0 / 900.0)
    assert np.allclose(obs.covariance, point_covariance(list(vs.values()), X, pixel_sd=sd_px), rtol=1e-6, atol=1e-12)
    assert obs.point_ids.tolist() == [model.landmark_ids[k] for k in "ACD"]
    # given directly in 3D: the same targets and covariance
    obs3 = plug.observe({}, vs, model, landmarks3d=lm3)
    assert np.allclose(obs3.targets, obs.targets, atol=1e-8) and np.allclose(obs3.covariance, obs.covariance, rtol=1e-6)
    assert obs3.provenance["in_3d"] == ["A", "C", "D"]


def test_zero_pixel_noise_makes_exact_observations():
    model, _, vs, _, lm2, _ = rc.case()
    obs = LandmarkCorrespondence(sd_mm=0.0).observe({}, vs, model, landmarks2d=lm2)
    assert obs.exact.all() and len(obs) == 6


def test_a_landmark_seen_in_one_view_constrains_only_across_its_ray():
    model, _, vs, _, lm2, _ = rc.case()
    lm = {"AP": dict(lm2["AP"]), "LAT": {k: v for k, v in lm2["LAT"].items() if k != "B"}}
    obs = LandmarkCorrespondence().observe({}, vs, model, landmarks2d=lm)
    b = obs.labels.index("B")
    assert obs.ray_degenerate[b] and not obs.ray_degenerate[np.arange(len(obs)) != b].any()
    axis = obs.axes[b][:, np.isinf(obs.variances[b])][:, 0]
    assert abs(abs(axis @ vs["AP"].direction) - 1) < 1e-9
    assert np.allclose(vs["AP"].project(obs.targets[b : b + 1]), lm["AP"]["B"], atol=1e-9)
    assert obs.provenance["single_view"] == ["B"]


def test_detected_landmarks_are_the_models_snapped_to_the_contour():
    model, truth, vs, _, _, _ = rc.case()
    contours = rc.analytic_contours(vs, rc.ellipsoid_matrix())
    plug = LandmarkCorrespondence(ids=["A", "E"], source="detected", snap_mm=10.0)
    assert plug.iterative and plug.needs_contours
    obs = plug.observe(contours, vs, model)
    for name in vs:
        assert contours[name].distance_to(obs.pixels[name]).max() < 1e-6
    assert obs.provenance["source"] == "detected"


@pytest.mark.parametrize(
    "landmarks, match",
    [
        ({"AP": {"A": (300.0, 10.0)}, "LAT": {"A": (10.0, 10.0)}}, r"landmark 'A' in view 'AP' lies outside the image"),
        ({"PA": {"A": (10.0, 10.0)}}, r"view 'PA', which is not among the views"),
        ({"AP": {"A": (np.nan, 1.0)}}, "two finite pixel coordinates"),
    ],
)
def test_bad_landmarks_name_the_view_and_landmark(landmarks, match):
    model, _, vs, _, _, _ = rc.case()
    with pytest.raises(InputError, match=match):
        LandmarkCorrespondence(ids=["A"]).observe({}, vs, model, landmarks2d=landmarks)


def test_unknown_ids_and_missing_landmarks():
    model, _, vs, _, lm2, _ = rc.case()
    with pytest.raises(InputError, match=r"no landmark\(s\) \['K9'\]"):
        LandmarkCorrespondence(ids=["A", "K9"]).observe({}, vs, model, landmarks2d=lm2)
    with pytest.raises(InputError, match="no landmarks were supplied"):
        LandmarkCorrespondence(source="given").observe({}, vs, model)
