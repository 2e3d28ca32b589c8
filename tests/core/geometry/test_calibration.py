"""dlt_calibrate: exact recovery, the dissertation's pinv form, models, refinement, hard cases."""

import json
import warnings

import numpy as np
import pytest
from _geometry_cases import random_points, random_view

from probscap.core.geometry import CalibrationFrame, View, dlt_calibrate
from probscap.errors import DegenerateGeometryError, IllConditionedWarning, InputError


def _same_projection(P, Q):
    """Relative difference of two projection matrices up to scale and sign."""
    P, Q = P / np.linalg.norm(P), Q / np.linalg.norm(Q)
    return min(np.abs(P - Q).max(), np.abs(P + Q).max())


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
@pytest.mark.parametrize("n", [6, 8, 40])
def test_exact_recovery_on_random_views(kind, n):
    rng = np.random.default_rng(100 + n)
    for _ in range(5):
        view = random_view(rng, kind)
        X = random_points(rng, n)
        fit = dlt_calibrate(X, view.project(X), image_shape=view.image_shape)
        assert fit.kind == kind
        assert _same_projection(fit.P, view.P) < 1e-10
        assert fit.rms < 1e-9
        test = random_points(rng, 20)
        np.testing.assert_allclose(fit.view.project(test), view.project(test), atol=1e-8)
        if kind == "perspective":
            np.testing.assert_allclose(fit.view.source, view.source, atol=1e-6)
        np.testing.assert_allclose(fit.dlt_parameters, view.dlt_parameters(), rtol=1e-9, atol=1e-12)


def test_matches_the_dissertations_pinv_solution_on_exact_data():
    """Equations (3.10)-(3.12): L = pinv(A) B with L12 = 1."""
    view = View.from_angle(0, kind="perspective")
    X = CalibrationFrame.centred_box().points
    uv = view.project(X)
    u, v = uv[:, :1], uv[:, 1:]
    ones, zeros = np.ones((8, 1)), np.zeros((8, 4))
    A = np.vstack([np.hstack([X, ones, zeros, -u * X]), np.hstack([zeros, X, ones, -v * X])])
    B = np.concatenate([uv[:, 0], uv[:, 1]])
    L = np.linalg.pinv(A) @ B
    fit = dlt_calibrate(X, uv)
    np.testing.assert_allclose(fit.dlt_parameters, L, rtol=1e-8, atol=1e-9)
    truth = view.dlt_parameters()
    assert np.abs(fit.dlt_parameters - truth).max() <= np.abs(L - truth).max()  # normalisation only helps


def test_auto_fits_affine_camera_to_exact_parallel_data_and_perspective_refuses_it():
    view = View.from_angle(30)
    X = CalibrationFrame.centred_box().points
    uv = view.project(X)
    auto = dlt_calibrate(X, uv)
    assert auto.kind == "parallel" and np.all(auto.dlt_parameters[8:] == 0)
    assert _same_projection(auto.P, view.P) < 1e-12
    with pytest.raises(DegenerateGeometryError, match="fit a parallel projection exactly.*kind='parallel'"):
        dlt_calibrate(X, uv, kind="perspective")


def test_parallel_fit_needs_only_four_points_and_is_least_squares():
    rng = np.random.default_rng(3)
    view = View.from_angle(75)
    X = np.array([[0.0, 0, 0], [50, 0, 0], [0, 50, 0], [0, 0, 50]])
    fit = dlt_calibrate(X, view.project(X), kind="parallel")
    assert _same_projection(fit.P, view.P) < 1e-12
    # with noise the affine fit is the linear least-squares solution of u = p1 . (X, 1), v = p2 . (X, 1)
    X = random_points(rng, 30)
    uv = view.project(X) + rng.normal(0, 0.7, (30, 2))
    fit = dlt_calibrate(X, uv, kind="parallel")
    Xh = np.hstack([X, np.ones((30, 1))])
    rows = np.linalg.lstsq(Xh, uv, rcond=None)[0].T
    np.testing.assert_allclose(fit.P[:2], rows, rtol=1e-9, atol=1e-9)


def test_parallel_model_on_perspective_data_shows_in_the_residuals():
    view = View.from_angle(0, kind="perspective", source_to_isocenter=400, source_to_detector=600)
    X = CalibrationFrame.centred_box().points
    fit = dlt_calibrate(X, view.project(X), kind="parallel")
    assert fit.kind == "parallel" and fit.rms > 1.0


def test_mirrored_detector_is_supported():
    view = View.from_angle(15, kind="perspective")
    X = CalibrationFrame.lattice([-60, -40, -50], [60, 40, 50]).points
    uv = view.project(X)
    uv[:, 0] = view.cols - 1 - uv[:, 0]  # a horizontally flipped image: det(P[:, :3]) < 0
    fit = dlt_calibrate(X, uv)
    assert np.linalg.det(fit.P[:, :3]) < 0
    np.testing.assert_allclose(fit.view.project(X), uv, atol=1e-9)
    assert np.all(fit.view.depth(X) > 0)


def test_refinement_lowers_reprojection_error():
    rng = np.random.default_rng(11)
    view = random_view(rng, "perspective")
    X = random_points(rng, 12)
    uv = view.project(X) + rng.normal(0, 1.0, (12, 2))
    linear = dlt_calibrate(X, uv)
    refined = dlt_calibrate(X, uv, refine=True)
    assert refined.rms <= linear.rms + 1e-12
    assert refined.rms < linear.rms  # noise makes the algebraic and geometric optima differ
    np.testing.assert_allclose(np.sqrt(np.mean(np.sum(refined.residuals**2, axis=1))), refined.rms)


def test_condition_number_and_result_record():
    X = CalibrationFrame.centred_box().points
    fit = dlt_calibrate(X, View.from_angle(0, kind="perspective").project(X), name="AP", image_shape=(300, 200))
    assert 1.0 < fit.condition_number < 10.0
    assert fit.view.name == "AP" and fit.view.image_shape == (300, 200)
    d = fit.to_dict()
    json.dumps(d)
    assert d["kind"] == "perspective" and len(d["dlt_parameters"]) == 11
    assert fit.max_error < 1e-9


def test_near_coplanar_points_warn_with_condition_number():
    view = View.from_angle(20, kind="perspective")
    X = CalibrationFrame.centred_box().points * [1.0, 1e-6, 1.0]
    with pytest.warns(IllConditionedWarning, match=r"condition number [0-9.e+]+ > 1e\+05"):
        dlt_calibrate(X, view.project(X))


# ---------------------------------------------------------------------- hard cases
BOX = CalibrationFrame.centred_box().points
VIEW = View.from_angle(20, kind="perspective")


def test_fewer_than_six_points():
    with pytest.raises(
        DegenerateGeometryError, match="has 5 point.*11-parameter DLT needs at least 6: add more points"
    ):
        dlt_calibrate(BOX[:5], VIEW.project(BOX[:5]))
    with pytest.raises(DegenerateGeometryError, match="affine .* needs at least 4"):
        dlt_calibrate(BOX[:3], VIEW.project(BOX[:3]), kind="parallel")


def test_coplanar_points():
    X = BOX.copy()
    X[:, 2] = 0.0
    X = np.vstack([X, [[5.0, 7.0, 0.0]]])
    with pytest.raises(DegenerateGeometryError, match="coplanar.*at least 6 points not on one plane"):
        dlt_calibrate(X, VIEW.project(X))


def test_collinear_points():
    X = np.outer(np.linspace(-50, 50, 8), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        dlt_calibrate(X, VIEW.project(X))


def test_duplicated_points():
    X = np.vstack([BOX, BOX[3:4]])
    with pytest.raises(DegenerateGeometryError, match="rows 3 and 8 coincide.*remove the duplicates"):
        dlt_calibrate(X, VIEW.project(X))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_points(bad):
    X = BOX.copy()
    X[2, 1] = bad
    uv = VIEW.project(BOX)
    with pytest.raises(
        DegenerateGeometryError,
        match=r"`points3d` has 1 point\(s\) with NaN or infinite coordinates "
        r"\(rows 2\)",
    ):
        dlt_calibrate(X, uv)
    uv[5, 0] = bad
    with pytest.raises(DegenerateGeometryError, match=r"`points2d` .* \(rows 5\)"):
        dlt_calibrate(BOX, uv)


def test_mismatched_points():
    with pytest.raises(InputError, match="same number of points, got 8 and 7"):
        dlt_calibrate(BOX, VIEW.project(BOX)[:7])
    with pytest.raises(InputError, match="kind"):
        dlt_calibrate(BOX, VIEW.project(BOX), kind="orthographic")


def test_points_in_the_wrong_order_put_the_source_among_them():
    rng = np.random.default_rng(5)
    X = rng.uniform(-100, 100, (10, 3))
    view = View.from_angle(20, kind="perspective", source_to_isocenter=300, source_to_detector=500)
    uv = view.project(X)[np.random.default_rng(0).permutation(10)]
    with pytest.raises(DegenerateGeometryError, match="fitted source lies among the control points.*same order"):
        dlt_calibrate(X, uv)


def test_no_warning_on_a_good_frame():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dlt_calibrate(BOX, VIEW.project(BOX))


def test_camera_at_infinity_that_is_not_affine():
    """w varies across the points but not with depth: P[:, :3] singular. Pixel rounding of symmetric frames can fit
    this."""
    P = np.array([[1.0, 0, 0, 127.5], [0, 0, -1.0, 127.5], [0.001, 0, 0, 1.0]])
    Xh = np.hstack([BOX, np.ones((8, 1))]) @ P.T
    uv = Xh[:, :2] / Xh[:, 2:]
    with pytest.raises(DegenerateGeometryError, match="source at infinity.*kind='parallel' or kind='auto'"):
        dlt_calibrate(BOX, uv, kind="perspective")
    fit = dlt_calibrate(BOX, uv)
    assert fit.kind == "parallel" and fit.rms > 0.1
