"""triangulate: OpenCV agreement, exact recovery, refinement, covariance against Monte Carlo, hard cases."""

import numpy as np
import pytest
from _geometry_cases import random_pair, random_points, random_scene, random_view

from probscap.core.geometry import View, point_covariance, projection_jacobians, reprojection_errors, triangulate
from probscap.errors import DegenerateGeometryError, IllConditionedWarning, InputError

cv2 = pytest.importorskip("cv2")


def _cv_triangulate(a, b, uv1, uv2):
    Xh = cv2.triangulatePoints(a.P, b.P, uv1.T.copy(), uv2.T.copy())
    return (Xh[:3] / Xh[3]).T


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_agrees_with_opencv_and_recovers_exact_points(kind):
    rng = np.random.default_rng(1 if kind == "parallel" else 2)
    for _ in range(10):
        a, b, X, uv1, uv2 = random_scene(rng, kind, 30)
        ours = triangulate([a, b], [uv1, uv2]).points
        theirs = _cv_triangulate(a, b, uv1, uv2)
        assert np.abs(ours - X).max() < 1e-6  # mm
        scale = np.abs(X).max()
        assert np.abs(ours - theirs).max() <= 1e-6 * scale


def test_accepts_matrices_and_a_stacked_array():
    a, b = View.from_angle(0), View.from_angle(90, kind="perspective")
    X = random_points(np.random.default_rng(0), 5)
    uv = np.stack([a.project(X), b.project(X)])
    np.testing.assert_allclose(triangulate([a.P, b.P], uv).points, X, atol=1e-9)


def test_three_views_exact_and_per_view_errors():
    rng = np.random.default_rng(4)
    views = [random_view(rng, "perspective", name=n) for n in "ABC"]
    X = random_points(rng, 15)
    uv = [v.project(X) for v in views]
    t = triangulate(views, uv, refine=True)
    np.testing.assert_allclose(t.points, X, atol=1e-8)
    assert t.residuals.shape == (3, 15, 2) and t.reprojection_errors.shape == (3, 15)
    assert t.rms.max() < 1e-8 and t.view_names == ("A", "B", "C")
    noisy = [p + rng.normal(0, 1, p.shape) for p in uv]
    t = triangulate(views, noisy)
    np.testing.assert_allclose(reprojection_errors(views, t.points, noisy), t.reprojection_errors, atol=1e-12)


def test_refinement_reaches_a_stationary_point_with_lower_error():
    rng = np.random.default_rng(8)
    a, b = random_pair(rng, "perspective")
    X = random_points(rng, 40)
    uv = [a.project(X) + rng.normal(0, 1.5, (40, 2)), b.project(X) + rng.normal(0, 1.5, (40, 2))]
    lin = triangulate([a, b], uv)
    ref = triangulate([a, b], uv, refine=True)
    cost_lin = np.sum(lin.residuals**2, axis=(0, 2))
    cost_ref = np.sum(ref.residuals**2, axis=(0, 2))
    assert np.all(cost_ref <= cost_lin + 1e-9)
    _, J, _ = projection_jacobians([a, b], ref.points)
    grad = np.einsum("vkai,vka->ki", J, ref.residuals)
    assert np.abs(grad).max() < 1e-7
    # OpenCV's unweighted homogeneous solution is another linear estimate: never better than the optimum
    theirs = _cv_triangulate(a, b, uv[0], uv[1])
    cost_cv = np.sum(reprojection_errors([a, b], theirs, uv) ** 2, axis=0)
    assert np.all(cost_ref <= cost_cv + 1e-9)


def test_linear_solution_does_not_depend_on_the_scale_of_P():
    rng = np.random.default_rng(10)
    a, b, X, uv1, uv2 = random_scene(rng, "perspective", 20, noise_sd=1.0)
    c = View.from_angle(40)
    uv = [uv1, uv2, c.project(X) + rng.normal(0, 1.0, (20, 2))]
    base = triangulate([a, b, c], uv).points
    scaled = triangulate([View(1e-3 * a.P, "perspective"), View(1e4 * b.P, "perspective"), c], uv).points
    np.testing.assert_allclose(scaled, base, atol=1e-9)


def test_parallel_views_linear_solution_is_already_optimal():
    rng = np.random.default_rng(9)
    a, b = random_pair(rng, "parallel")
    X = random_points(rng, 20)
    uv = [a.project(X) + rng.normal(0, 1, (20, 2)), b.project(X) + rng.normal(0, 1, (20, 2))]
    np.testing.assert_allclose(triangulate([a, b], uv).points, triangulate([a, b], uv, refine=True).points, atol=1e-9)


def test_covariance_of_ap_lat_is_analytic():
    """AP sees (x, z) with sd s1, LAT (y, z) with sd s2: var x = s1^2, var y = s2^2, 1/var z = 1/s1^2 + 1/s2^2."""
    ap, lat = View.from_angle(0), View.from_angle(90)
    X = np.array([[10.0, -5.0, 3.0], [0.0, 0.0, 0.0]])
    s1, s2 = 0.5, 2.0
    cov = point_covariance([ap, lat], X, pixel_covariance=np.stack([np.eye(2) * s1**2, np.eye(2) * s2**2]))
    expected = np.diag([s1**2, s2**2, 1 / (1 / s1**2 + 1 / s2**2)])
    np.testing.assert_allclose(cov, np.broadcast_to(expected, (2, 3, 3)), atol=1e-12)
    cov1 = point_covariance([ap, lat], X, pixel_sd=1.0)
    np.testing.assert_allclose(point_covariance([ap, lat], X, pixel_sd=3.0), 9 * cov1, rtol=1e-12)
    t = triangulate([ap, lat], [ap.project(X), lat.project(X)], pixel_sd=1.0)
    np.testing.assert_allclose(t.covariance, cov1, rtol=1e-12)
    np.testing.assert_allclose(t.std[0], np.sqrt([1.0, 1.0, 0.5]), rtol=1e-12)
    assert t.condition_number[0] == pytest.approx(np.sqrt(2.0))  # 1 / sin(45 deg)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_covariance_matches_monte_carlo(kind):
    """Mean squared Mahalanobis distance of the refined estimates is chi^2_3: 3 +- sqrt(6 / n)."""
    rng = np.random.default_rng(12)
    a, b = random_pair(rng, kind, min_angle_deg=30)
    X = random_points(rng, 4)
    S = np.array([[0.64, 0.2], [0.2, 0.36]])  # anisotropic, correlated px^2
    Lc = np.linalg.cholesky(S)
    n = 2000
    exact = [np.tile(a.project(X), (n, 1)), np.tile(b.project(X), (n, 1))]  # n trials of the 4 points at once
    noisy = [uv + rng.standard_normal(uv.shape) @ Lc.T for uv in exact]
    est = triangulate([a, b], noisy, refine=True, pixel_covariance=S).points.reshape(n, 4, 3)
    cov = point_covariance([a, b], X, pixel_covariance=S)
    d = est - X
    m = np.einsum("nki,kij,nkj->nk", d, np.linalg.inv(cov), d)
    tol = 5 * np.sqrt(6 / n) + 0.05  # 5 sigma of the mean plus the second-order bias of a 1 px noise
    np.testing.assert_allclose(m.mean(axis=0), 3.0, atol=tol)
    sample = np.einsum("nki,nkj->kij", d, d) / n
    np.testing.assert_allclose(np.einsum("kii->ki", sample), np.einsum("kii->ki", cov), rtol=5 * np.sqrt(2 / n) + 0.03)


# ---------------------------------------------------------------------- hard cases
AP, LAT = View.from_angle(0, kind="perspective"), View.from_angle(90, kind="perspective")
X0 = np.array([[10.0, 20.0, 30.0], [-40.0, 5.0, 0.0]])


def test_one_view_is_not_enough():
    with pytest.raises(DegenerateGeometryError, match="at least 2 views, got 1.*add a second view"):
        triangulate([AP], [AP.project(X0)])


def test_parallel_rays_same_view_twice():
    with pytest.raises(DegenerateGeometryError, match="parallel.*depth is undetermined.*different angles"):
        triangulate([AP, AP], [AP.project(X0)] * 2)
    par = View.from_angle(0)
    with pytest.raises(DegenerateGeometryError, match="parallel"):
        triangulate([par, View.from_angle(180)], [par.project(X0), View.from_angle(180).project(X0)])


def test_nearly_parallel_rays_warn_with_condition_number():
    a, b = View.from_angle(0), View.from_angle(0.5)
    with pytest.warns(IllConditionedWarning, match=r"condition number 229 > 1e\+02"):
        t = triangulate([a, b], [a.project(X0), b.project(X0)])
    np.testing.assert_allclose(t.points, X0, atol=1e-6)
    assert t.condition_number[0] == pytest.approx(1 / np.sin(np.radians(0.25)), rel=1e-6)


def test_point_behind_the_source():
    # pixels far on the opposite sides make the rays meet behind the AP source
    bad = [np.array([[127.5 + 200, 127.5]]), np.array([[127.5 - 6000.0, 127.5]])]
    with pytest.raises(DegenerateGeometryError, match="behind the source of view .*check the point order"):
        triangulate([AP, LAT], bad)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_pixels(bad):
    uv = [AP.project(X0), LAT.project(X0)]
    uv[1][1, 0] = bad
    with pytest.raises(
        DegenerateGeometryError,
        match=r"`points2d\[1\]` has 1 point\(s\) with NaN or infinite "
        r"coordinates \(rows 1\)",
    ):
        triangulate([AP, LAT], uv)


def test_bad_arguments():
    uv = [AP.project(X0), LAT.project(X0)]
    with pytest.raises(InputError, match="one \\(K, 2\\) array per view"):
        triangulate([AP, LAT], uv[:1])
    with pytest.raises(InputError, match="same number of points"):
        triangulate([AP, LAT], [uv[0], uv[1][:1]])
    with pytest.raises(InputError, match="either `pixel_sd` or `pixel_covariance`"):
        triangulate([AP, LAT], uv, pixel_sd=1.0, pixel_covariance=np.eye(2))
    with pytest.raises(InputError, match="positive definite"):
        triangulate([AP, LAT], uv, pixel_covariance=np.diag([1.0, -1.0]))
    with pytest.raises(InputError, match="shape \\(2, 2\\)"):
        triangulate([AP, LAT], uv, pixel_covariance=np.eye(3))
    with pytest.raises(InputError, match="pixel_sd"):
        point_covariance([AP, LAT], X0, pixel_sd=None)
