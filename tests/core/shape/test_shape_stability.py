"""Hard cases stay finite and right, or fail with an InputError that says what to change (issue 3, item 7)."""

import numpy as np
import pytest
from _shape_models import dense_posterior, ellipsoid, mixed_model, model_cov, rel

from probscap.core.shape import GaussianKernel, LowRankGP, ScalingKernel
from probscap.errors import InconsistentConstraintsWarning, InputError


def _obs(model, ids, seed, sd=4.0):
    rng = np.random.default_rng(seed)
    return model.mean[ids] + rng.normal(0.0, sd, (len(ids), 3))


# ---------------------------------------------------------------- zero noise, duplicates, every vertex
def test_zero_noise_on_every_vertex_raises_or_gives_the_least_squares_projection_when_asked():
    m = mixed_model()
    rng = np.random.default_rng(1)
    X = m.mean + rng.normal(0, 3.0, m.mean.shape)
    ids = np.arange(m.n_vertices)
    with pytest.raises(InputError, match=r"zero noise, but the model cannot meet them all: only 40 of .* independent"):
        m.posterior(ids, X, 0.0)
    with pytest.warns(InconsistentConstraintsWarning, match="met in the least-squares sense") as caught:
        post = m.posterior(ids, X, 0.0, least_squares=True)
    proj = m.instance_points(m.coefficients(X))  # least squares B Bᵀ (x - μ) + μ
    assert rel(post.mean, proj) < 1e-10
    assert post.vertex_std().max() < 1e-6 * m.vertex_std().max()
    # the residual it reports is the projection's: the distance of each target from its least-squares fit
    residual = caught[0].message.residual_mm
    assert residual.shape == (m.n_vertices,)
    np.testing.assert_allclose(residual, np.linalg.norm(X - proj, axis=1), rtol=1e-8, atol=1e-9)


def test_exact_targets_the_model_can_meet_are_met_without_a_word():
    """More exact points than the rank, all on one instance of the model: consistent, so no error and no warning."""
    import warnings

    m = mixed_model()
    truth = m.instance(np.random.default_rng(12).normal(size=m.rank)).vertices
    ids = np.arange(0, m.n_vertices, 3)[:60]  # 180 exact coordinates, rank 40
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        post = m.posterior(ids, truth[ids], 0.0)
    assert np.abs(post.mean - truth).max() < 1e-8 * np.abs(truth).max()


def test_noisy_observation_of_every_vertex_matches_dense():
    m = mixed_model()
    ids = np.arange(m.n_vertices)
    Y = _obs(m, ids, 2)
    mean, cov = dense_posterior(m, ids, Y, 2.0**2 * np.eye(3 * len(ids)))
    post = m.posterior(ids, Y, 2.0)
    assert rel(post.mean.reshape(-1), mean) < 1e-8
    assert rel(model_cov(post), cov) < 1e-8


def test_duplicated_noisy_observations_equal_one_with_variance_halved():
    m = mixed_model()
    y = _obs(m, [12], 3)
    a = m.posterior([12, 12], np.vstack([y, y]), 1.0)
    b = m.posterior([12], y, 1.0 / np.sqrt(2.0))
    assert rel(a.mean, b.mean) < 1e-12 and rel(model_cov(a), model_cov(b)) < 1e-10


def test_duplicated_exact_observations_equal_one():
    m = mixed_model()
    ids = [12, 30]
    Y = _obs(m, ids, 4)
    a = m.posterior([12, 30, 12, 30, 12], np.vstack([Y, Y, Y[:1]]), 0.0)
    b = m.posterior(ids, Y, 0.0)
    assert rel(a.mean, b.mean) < 1e-9 and np.abs(model_cov(a) - model_cov(b)).max() < 1e-9 * model_cov(b).max()


def test_contradictory_exact_observations_raise():
    """The issue's case: vertex 10 exactly at t and exactly at t + 5 mm (model.posterior([10, 10], [t, t + 5], 0.0))."""
    m = mixed_model()
    t = m.mean[10] + 1.0
    with pytest.raises(InputError, match=r"misses them by up to 2.5 mm.*give those observations noise > 0"):
        m.posterior([10, 10], np.vstack([t, t + 5.0]), 0.0)
    with pytest.raises(InputError, match="cannot meet them all"):
        m.posterior_coefficients([10, 10], np.vstack([t, t + 5.0]), 0.0)


def test_contradictory_exact_observations_meet_in_the_middle_when_least_squares_is_asked():
    """Zero noise is the limit of equal vanishing noise: two exact targets for one vertex average, each missed by
    half.
    """
    m = mixed_model()
    y1, y2 = _obs(m, [12], 5)[0], _obs(m, [12], 6)[0]
    with pytest.warns(InconsistentConstraintsWarning) as caught:
        post = m.posterior([12, 12], np.vstack([y1, y2]), 0.0, least_squares=True)
    assert np.abs(post.mean[12] - 0.5 * (y1 + y2)).max() < 1e-8
    half = 0.5 * np.linalg.norm(y1 - y2)
    np.testing.assert_allclose(caught[0].message.residual_mm, [half, half], rtol=1e-8)
    limit = m.posterior([12, 12], np.vstack([y1, y2]), 1e-5)
    assert np.abs(post.mean - limit.mean).max() < 1e-6


def test_zero_noise_log_marginal_likelihood_of_dependent_observations_says_give_noise():
    m = mixed_model()
    y = _obs(m, [12], 7)
    with pytest.raises(InputError, match="give noise > 0"):
        m.log_marginal_likelihood([12, 12], np.vstack([y, y]), 0.0)


def test_tiny_noise_is_continuous_with_zero_noise():
    m = mixed_model()
    ids = [3, 17, 50]
    Y = _obs(m, ids, 8)
    exact = m.posterior(ids, Y, 0.0)
    for sd in [1e-3, 1e-5, 1e-7]:
        near = m.posterior(ids, Y, sd)
        assert np.all(np.isfinite(near.mean)) and np.abs(near.mean - exact.mean).max() < 1e3 * sd**2 + 1e-8


# ---------------------------------------------------------------- rank and kernels
def test_rank_above_what_the_kernel_supports_is_refused_with_the_supported_rank():
    mesh = ellipsoid()
    with pytest.raises(InputError, match=r"1 components have non-zero variance"):
        LowRankGP.from_kernel(mesh, ScalingKernel(0.05, mesh.centroid()), rank=5)
    with pytest.raises(InputError, match="exceeds 3N"):
        LowRankGP.from_kernel(mesh, GaussianKernel(20.0, 1.0), rank=3 * mesh.n_vertices + 1)
    with pytest.raises(InputError, match="n_inducing"):
        LowRankGP.from_kernel(mesh, GaussianKernel(20.0, 1.0), rank=100, n_inducing=20)


def test_tiny_length_scale_gives_white_noise_at_the_inducing_points_only():
    mesh = ellipsoid()
    m_ind = 60
    for ls in [1e-6, 1e-200]:
        m = LowRankGP.from_kernel(mesh, GaussianKernel(ls, 2.0), rank=30, n_inducing=m_ind)
        assert np.all(np.isfinite(m.basis)) and np.all(np.isfinite(m.eigenvalues))
        assert np.allclose(m.eigenvalues, 4.0, rtol=1e-12)  # the kernel matrix is 4 I: every eigenvalue is sd²
        assert m.approximation.retained_variance == pytest.approx(30 / (3 * mesh.n_vertices), rel=1e-12)
        assert m.approximation.heldout_retained_variance == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_bad_kernel_parameters_are_refused(bad):
    with pytest.raises(InputError, match="length_scale"):
        GaussianKernel(bad, 1.0)


# ---------------------------------------------------------------- extreme coefficients, far targets, dtypes
def test_coefficients_at_ten_sd_round_trip():
    m = mixed_model()
    for sign in (+1, -1):
        a = np.full(m.rank, 10.0 * sign)
        pts = m.instance_points(a)
        assert np.all(np.isfinite(pts))
        assert np.abs(m.coefficients(pts) - a).max() < 1e-9
        assert m.logpdf(a) == pytest.approx(-0.5 * 100.0 * m.rank - 0.5 * m.rank * np.log(2 * np.pi), rel=1e-14)


def test_targets_far_outside_the_model_stay_exact():
    m = mixed_model()
    ids = np.array([3, 17, 50])
    Y = _obs(m, ids, 9) + 1e6
    mean, cov = dense_posterior(m, ids, Y, np.eye(9))
    post = m.posterior(ids, Y, 1.0)
    assert np.all(np.isfinite(post.mean))
    assert rel(post.mean.reshape(-1) - m.mean.reshape(-1), mean - m.mean.reshape(-1)) < 1e-8
    near = m.posterior(ids, _obs(m, ids, 9), 1.0)
    assert rel(model_cov(post), model_cov(near)) < 1e-10  # the covariance does not depend on the targets


def test_targets_that_overflow_say_what_to_do():
    m = mixed_model()
    with pytest.raises(InputError, match="align the model"):
        m.posterior([3], np.full((1, 3), 1.7e308), 1e-3)
    with pytest.raises(InputError, match="align the model"):
        m.log_marginal_likelihood([3], np.full((1, 3), 1e200), 1.0)


def test_float32_input_gives_the_float64_answer():
    m = mixed_model()
    ids = [3, 17, 50]
    Y32 = _obs(m, ids, 10).astype(np.float32)
    a = m.posterior(ids, Y32, np.float32(1.5))
    b = m.posterior(ids, Y32.astype(np.float64), 1.5)
    assert a.mean.dtype == np.float64 and np.array_equal(a.mean, b.mean)
    m32 = LowRankGP(m.reference, m.mean.astype(np.float32), m.basis, m.eigenvalues.astype(np.float32))
    assert m32.mean.dtype == np.float64
    c32 = m.coefficients(m.instance_points(np.ones(m.rank)).astype(np.float32))
    assert np.abs(c32 - 1.0).max() < 1e-3  # float32 rounding of ~50 mm coordinates, divided by √λ


# ---------------------------------------------------------------- NaN and malformed input
def test_nan_input_is_refused_with_the_parameter_named():
    m = mixed_model()
    Y = _obs(m, [3, 4], 11)
    Y[1, 2] = np.nan
    with pytest.raises(InputError, match="targets"):
        m.posterior([3, 4], Y, 1.0)
    with pytest.raises(InputError, match="noise"):
        m.posterior([3, 4], _obs(m, [3, 4], 11), np.nan)
    with pytest.raises(InputError, match="coefficients"):
        m.instance(np.full(m.rank, np.nan))
    with pytest.raises(InputError, match="shape"):
        m.coefficients(np.full((m.n_vertices, 3), np.nan))
    with pytest.raises(InputError, match="reference"):
        LowRankGP(np.full((4, 3), np.nan), basis=np.zeros((12, 0)), eigenvalues=np.zeros(0))


def test_malformed_noise_is_refused():
    m = mixed_model()
    Y = _obs(m, [3, 4], 12)
    with pytest.raises(InputError, match=">= 0"):
        m.posterior([3, 4], Y, -1.0)
    with pytest.raises(InputError, match="positive semi-definite"):
        m.posterior([3, 4], Y, np.stack([np.eye(3), -np.eye(3)]))
    with pytest.raises(InputError, match="symmetric"):
        m.posterior([3, 4], Y, precision=np.stack([np.eye(3), np.triu(np.ones((3, 3)))]))
    with pytest.raises(InputError, match="not both"):
        m.posterior([3, 4], Y, 1.0, precision=np.stack([np.eye(3)] * 2))
    with pytest.raises(InputError, match=r"\(2, 3\)"):
        m.posterior([3, 4], Y, np.ones((3, 3)))
    with pytest.raises(InputError, match="out of range"):
        m.posterior([3, 10**6], Y, 1.0)
    with pytest.raises(InputError, match="unknown landmark"):
        m.posterior(["A", "Z"], Y, 1.0)
    with pytest.raises(InputError, match="shape"):
        m.posterior([3, 4, 5], Y, 1.0)


@pytest.mark.parametrize("noise", [1e300, np.full((1, 3), 1e300)])
def test_a_noise_sd_without_a_finite_variance_is_an_input_error(noise):
    m = mixed_model()
    with pytest.raises(InputError, match=r"standard deviation in mm\) of 1e\+300 has no finite variance"):
        m.posterior([1], m.mean[[1]], noise)
