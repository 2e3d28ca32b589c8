"""Likelihood terms against hand computations; the robust losses under outliers."""

import numpy as np
import pytest
from _shape_models import mixed_model
from scipy.optimize import minimize_scalar

from probscap.core.contours import Contours
from probscap.core.geometry.view import View
from probscap.core.inference._distance import SignedDistanceField
from probscap.core.inference.likelihoods import (
    Landmarks2D,
    Landmarks3D,
    Silhouette,
    project,
    robust_loss,
    robust_weight,
)


def circle(c=(50.0, 40.0), radius=20.0, n=2000):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([c[0] + radius * np.cos(t), c[1] + radius * np.sin(t)])


def test_landmarks3d_is_the_gaussian_quadratic_form():
    rng = np.random.default_rng(0)
    ids = np.array([1, 4, 9])
    y = rng.normal(0, 10, (3, 3))
    A = rng.normal(0, 1, (3, 3, 3))
    cov = A @ np.swapaxes(A, 1, 2) + np.eye(3)
    term = Landmarks3D(ids, y, cov, weight=0.5)
    X = rng.normal(0, 10, (4, 3, 3))
    want = [-0.25 * sum((X[w, k] - y[k]) @ np.linalg.solve(cov[k], X[w, k] - y[k]) for k in range(3)) for w in range(4)]
    assert np.allclose(term.log_likelihood(X), want, rtol=1e-12)
    obs = term.linearize(X[0])
    assert np.allclose(obs.covariance, cov / 0.5, atol=1e-10) and np.allclose(obs.targets, y)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_landmarks2d_reprojection_and_its_linearisation(kind):
    view = View.from_angle(30.0, kind=kind, image_shape=(120, 100), pixel_spacing=0.8, isocenter=(5.0, -3.0, 2.0))
    rng = np.random.default_rng(1)
    X0 = rng.normal(0, 20, (5, 3))
    px = view.project(X0) + rng.normal(0, 2, (5, 2))
    term = Landmarks2D(view, np.arange(5), px, 1.5)
    X = X0[None] + rng.normal(0, 0.5, (3, 5, 3))
    want = [-0.5 * np.sum((view.project(x) - px) ** 2) / 1.5**2 for x in X]
    assert np.allclose(term.log_likelihood(X), want, rtol=1e-10)
    assert np.allclose(project(view, X[0]), view.project(X[0]), atol=1e-9)
    obs = term.linearize(X0)
    # the Gaussian in 3D: exact for a parallel view, first order for a perspective one
    for x, w in zip(X, want):
        q = -0.5 * np.sum(obs.mahalanobis(x) ** 2)
        assert np.isclose(q, w, rtol=1e-9 if kind == "parallel" else 2e-2)
    assert np.all(np.sum(np.isinf(obs.variances), axis=1) == 1)  # the ray is not observed


def test_signed_distance_field_of_a_circle():
    f = SignedDistanceField([circle()], (80, 100))
    # the grid covers the circle's box (30..70, 20..60) grown by pad = 24 px, within the image grown by 24 px
    assert f.origin == (6.0, -4.0) and f.shape == ((84 - -4) * 2 + 1, (94 - 6) * 2 + 1)
    rng = np.random.default_rng(2)
    uv = rng.uniform([6, -4], [94, 84], (500, 2))
    rho = np.linalg.norm(uv - [50, 40], axis=1)
    far = np.abs(rho - 20) > 0.0
    # bilinear on a half-pixel grid: error ~ h²/(8 r) near the circle, and h²/8 / distance elsewhere
    assert np.abs(f(uv) - (rho - 20))[far].max() < 0.01
    # beyond the grid the value at its border: at least pad px from the contour, so a gross outlier for any SD
    outside = np.array([[-10.0, 40.0], [110.0, 80.0], [50.0, -30.0]])
    assert np.all(f(outside) >= f.pad - 1e-9)
    g = f.gradient(uv[np.abs(rho - 20) < 8])
    radial = (uv - [50, 40])[np.abs(rho - 20) < 8] / rho[np.abs(rho - 20) < 8, None]
    assert np.abs(g - radial).max() < 0.05
    # beyond the padded grid the border value (finite), never an error
    assert np.isfinite(f(np.array([[1e6, -1e6]])))[0]


def test_signed_distance_field_grid_is_the_distance_to_the_polylines_within_its_resampling_bounds():
    """Grid values of a real silhouette against the exact distance to its segments.

    Within 4 px: a 0.05 px resample (at most 0.025 px over the distance);
    beyond: a 0.5 px resample plus the vertices (at most 0.5² / (8 d) over it).
    """
    from probscap.core.geometry import View
    from probscap.core.geometry.polyline import distances_to_polylines
    from probscap.core.geometry.silhouette import silhouette_contours
    from probscap.core.shape.reference import reference_scapula

    mesh = reference_scapula()
    view = View.from_angle(90, image_shape=(207, 207), isocenter=mesh.vertices.mean(axis=0))
    polys = silhouette_contours(mesh, view).polylines
    f = SignedDistanceField(polys, view.image_shape)
    rng = np.random.default_rng(7)
    i = rng.integers(0, f.shape[0], 4000)
    j = rng.integers(0, f.shape[1], 4000)
    uv = np.stack([j / f.s + f.origin[0], i / f.s + f.origin[1]], axis=1)
    exact = distances_to_polylines(uv, polys)
    over = np.abs(f.values_grid[i, j]) - exact
    near = exact < f.NEAR_PX + 0.5  # the field's own split is on the coarse distance, up to 0.25 px over the exact one
    assert near.sum() > 100 and (~near).sum() > 1000
    assert over.min() > -1e-9
    assert over[near].max() <= 0.025 + 1e-9
    assert np.all(over[~near] <= 0.5**2 / (8 * exact[~near]) + 1e-9)


def test_silhouette_term_by_hand():
    view = View.from_angle(0.0, image_shape=(80, 100))
    contours = Contours.from_polylines([circle()], (80, 100))
    term = Silhouette(
        view, contours, 0.5, loss="student_t", df=4.0, correlation_px=0.0, weight=2.0, vertex_ids=np.arange(3)
    )
    # points whose projections are at known signed distances from the circle
    d = np.array([[0.3, -0.2, 1.5], [2.0, 0.0, -4.0]])
    ang = np.array([0.3, 1.7, 4.0])
    uv = np.array([50.0, 40.0]) + (20.0 + d)[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    # invert the parallel projection: u = x + cu, v = -z + cv at 1 mm/px (y is along the beam)
    P = view.P
    X = np.stack([(uv[..., 0] - P[0, 3]) / P[0, 0], np.zeros_like(d), (uv[..., 1] - P[1, 3]) / P[1, 2]], axis=-1)
    assert np.allclose(project(view, X), uv, atol=1e-9)
    r = d / 0.5
    want = -2.0 * np.sum(2.5 * np.log1p(r * r / 4.0), axis=1)
    assert np.allclose(term.log_likelihood(X), want, atol=0.02)
    assert np.allclose(term.residuals(X), r, atol=0.02)


def test_losses_have_bounded_influence_and_student_t_redescends():
    r = np.linspace(-1e4, 1e4, 200001)
    for kind in ("huber", "student_t"):
        rho = robust_loss(r, kind, df=5.0, threshold=2.0)
        influence = np.gradient(rho, r)
        assert np.abs(influence).max() <= max(2.0, 6.0 / (2 * np.sqrt(5.0))) + 1e-6
        w = robust_weight(r, kind, df=5.0, threshold=2.0)
        assert np.all(w > 0) and np.all(w <= (6.0 / 5.0) + 1e-12)
    t = robust_loss(np.array([1e3, 1e6]), "student_t", df=5.0)
    assert np.isclose(t[1] - t[0], 6.0 * np.log(1e3), rtol=1e-5)  # logarithmic growth: (df + 1) log r
    assert np.allclose(robust_loss(r[:5], "gaussian"), 0.5 * r[:5] ** 2)


@pytest.mark.parametrize("kind, bound", [("student_t", 0.02), ("huber", 0.25), ("gaussian", np.inf)])
def test_an_outlier_moves_the_robust_estimate_a_bounded_amount(kind, bound):
    """The location estimate of 20 unit-SD residuals plus one gross outlier at distance D, as D grows."""
    rng = np.random.default_rng(3)
    x = rng.standard_normal(20)

    def estimate(extra):
        pts = np.append(x, extra)
        return minimize_scalar(
            lambda m: robust_loss(pts - m, kind).sum(), bounds=(-1e6, 1e6), method="bounded", options={"xatol": 1e-10}
        ).x

    clean = minimize_scalar(
        lambda m: robust_loss(x - m, kind).sum(), bounds=(-50, 50), method="bounded", options={"xatol": 1e-10}
    ).x
    shifts = np.array([abs(estimate(D) - clean) for D in (50.0, 500.0, 5000.0)])
    if np.isfinite(bound):
        assert shifts.max() < bound
        assert shifts[-1] <= shifts[0] + 1e-6  # does not grow with the outlier
    else:
        assert shifts[-1] > 100 * shifts[0] * 0.9  # the Gaussian mean follows the outlier


def test_silhouette_term_needs_a_contour_and_rim_vertices():
    from probscap.errors import InputError

    view = View.from_angle(0.0, image_shape=(80, 100))
    with pytest.raises(InputError, match="needs a detected contour"):
        Silhouette(view, Contours.empty((80, 100)))
    term = Silhouette(view, Contours.from_polylines([circle()], (80, 100)))
    with pytest.raises(InputError, match="no rim vertices yet"):
        term.log_likelihood(np.zeros((1, 0, 3)))


def test_silhouette_at_a_mesh_scores_its_outer_rim():
    from probscap.core.geometry.silhouette import silhouette_contours
    from probscap.core.mesh import Mesh

    model = mixed_model()
    view = View.from_angle(90.0, image_shape=(90, 130), isocenter=tuple(model.mean.mean(axis=0)))
    mesh = Mesh(model.mean, model.reference.faces)
    term = Silhouette(view, silhouette_contours(mesh, view, supersample=4), 0.5).at(mesh)
    assert len(term.vertex_ids) > 20 and 0 < term.density <= 1
    r = term.residuals(mesh.vertices[term.vertex_ids])
    assert np.abs(r).max() * 0.5 < 0.6  # the rim of a coarse mesh lies within half a pixel of its own silhouette


def test_the_silhouette_error_model_is_the_contours_own_unless_given():
    """Contours carry their detector's error model (generous 0.5 px / 3 px by default, in their own pixels);
    explicit [inference] values are mm at the object, in each view's pixels by its pixel size at the isocentre."""
    from probscap.core.inference.settings import InferenceSettings
    from probscap.core.inference.terms import silhouette_error

    one_mm = View.from_angle(0.0, image_shape=(16, 16), pixel_spacing=1.0)
    # 0.25 mm detector pixels, magnification 1100 / 800: 0.25 * 800 / 1100 mm at the isocentre
    clinical = View.from_angle(
        0.0,
        kind="perspective",
        image_shape=(16, 16),
        pixel_spacing=0.25,
        source_to_isocenter=800.0,
        source_to_detector=1100.0,
    )
    auto = InferenceSettings()
    plain = Contours.empty((16, 16))
    assert silhouette_error(plain, auto, clinical) == (0.5, 3.0)
    measured = plain.with_error_model(0.8, 15.0)
    assert silhouette_error(measured, auto, clinical) == (0.8, 15.0)
    given = InferenceSettings(silhouette_sd_mm=1.2, silhouette_correlation_mm=0.0)
    assert silhouette_error(measured, given, one_mm) == pytest.approx((1.2, 0.0), rel=1e-12)
    assert silhouette_error(measured, given, clinical) == pytest.approx((1.2 * 1100 / 200, 0.0), rel=1e-12)
