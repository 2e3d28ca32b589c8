"""Closed-form posteriors agree with dense Gaussian conditioning done directly with numpy."""

import numpy as np
import pytest
from _shape_models import (
    block_diag,
    dense,
    dense_posterior,
    dense_posterior_precision,
    isotropic_model,
    mixed_model,
    model_cov,
    obs_index,
    rel,
)
from scipy.stats import multivariate_normal

TOL = 1e-8  # the bar; the maths is exact, so only rounding (~1e-14) separates the two


def _obs(model, ids, seed, sd=4.0):
    rng = np.random.default_rng(seed)
    return model.mean[ids] + rng.normal(0.0, sd, (len(ids), 3))


def _check(post, mean, cov):
    assert rel(post.mean.reshape(-1), mean) < TOL
    assert rel(model_cov(post), cov) < TOL


@pytest.mark.parametrize("kind", ["scalar", "per_axis", "covariance"])
def test_posterior_matches_dense_conditioning(kind):
    m = mixed_model()
    ids = np.array([3, 17, 50, 99, 120, 7])
    Y = _obs(m, ids, 1)
    rng = np.random.default_rng(2)
    if kind == "scalar":
        noise, blocks = 1.5, [np.eye(3) * 1.5**2] * len(ids)
    elif kind == "per_axis":
        noise = rng.uniform(0.3, 3.0, (len(ids), 3))
        blocks = [np.diag(s**2) for s in noise]
    else:
        A = rng.normal(size=(len(ids), 3, 3))
        noise = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3)
        blocks = list(noise)
    mean, cov = dense_posterior(m, ids, Y, block_diag(blocks))
    post = m.posterior(ids, Y, noise)
    _check(post, mean, cov)
    assert post.rank == m.rank
    assert np.abs(post.basis.T @ post.basis - np.eye(post.rank)).max() < 1e-12


def test_posterior_coefficients_and_model_agree():
    m = mixed_model()
    ids = [3, 17, 50]
    Y = _obs(m, ids, 3)
    a, S = m.posterior_coefficients(ids, Y, 2.0)
    post = m.posterior(ids, Y, 2.0)
    W = m.scaled_basis
    assert rel(post.mean.reshape(-1), m.mean.reshape(-1) + W @ a) < 1e-12
    assert rel(model_cov(post), W @ S @ W.T) < 1e-12
    # the coefficient posterior is the textbook one: (I + Wₒᵀ Wₒ / σ²)⁻¹
    Wo = W[obs_index(ids)]
    A = np.eye(m.rank) + Wo.T @ Wo / 4.0
    assert rel(S, np.linalg.inv(A)) < 1e-10
    assert rel(a, np.linalg.solve(A, Wo.T @ (np.asarray(Y).reshape(-1) - m.mean[ids].reshape(-1)) / 4.0)) < 1e-10


def test_landmark_names_work_as_point_ids():
    m = mixed_model()
    Y = _obs(m, [0, 5, 40], 4)
    a = m.posterior(["A", "B", "C"], Y, 1.0)
    b = m.posterior([0, 5, 40], Y, 1.0)
    assert np.array_equal(a.mean, b.mean)


def test_posterior_mutates_nothing():
    m = mixed_model()
    before = (m.mean.copy(), m.basis.copy(), m.eigenvalues.copy())
    Y = _obs(m, [1, 2], 5)
    m.posterior([1, 2], Y, 1.0)
    assert (
        np.array_equal(before[0], m.mean)
        and np.array_equal(before[1], m.basis)
        and np.array_equal(before[2], m.eigenvalues)
    )
    with pytest.raises(ValueError):
        m.mean[0, 0] = 1.0  # read-only arrays


def test_singular_precision_matches_dense():
    m = mixed_model()
    ids = np.array([3, 17, 50, 99])
    Y = _obs(m, ids, 6)
    rng = np.random.default_rng(7)
    blocks = []
    for _ in ids:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        blocks.append((np.eye(3) - np.outer(d, d)) / 0.8**2)  # ray along d: no information along it
    mean, cov = dense_posterior_precision(m, ids, Y, blocks)
    _check(m.posterior(ids, Y, precision=np.stack(blocks)), mean, cov)


def test_full_precision_equals_covariance_noise():
    m = mixed_model()
    ids = [4, 8, 15]
    Y = _obs(m, ids, 8)
    a = m.posterior(ids, Y, 1.3)
    b = m.posterior(ids, Y, precision=np.repeat(np.eye(3)[None] / 1.3**2, 3, axis=0))
    assert rel(a.mean, b.mean) < 1e-12 and rel(model_cov(a), model_cov(b)) < 1e-10


def test_ray_degenerate_observation_leaves_variance_along_the_ray_unchanged():
    """Proof: for an isotropic kernel the covariance is K_s ⊗ I3, so for any unit d the field dᵀu(·)
    is independent of the components across d (cross-covariance K_s ⊗ d d⊥ᵀ = 0). A precision
    (I - d dᵀ)/σ² observes only those across components, so the posterior of dᵀu(·) equals the prior:
    its variance at every vertex and its mean are unchanged, while across the ray the variance drops."""
    m = isotropic_model()
    d = np.array([1.0, 2.0, -0.5])
    d /= np.linalg.norm(d)
    ids = np.array([10, 60, 130])
    Y = _obs(m, ids, 9)
    P = np.repeat(((np.eye(3) - np.outer(d, d)) / 0.5**2)[None], len(ids), axis=0)
    post = m.posterior(ids, Y, precision=P)
    v0 = np.einsum("a,kab,b->k", d, m.vertex_covariance(), d)
    v1 = np.einsum("a,kab,b->k", d, post.vertex_covariance(), d)
    assert np.abs(v1 - v0).max() < 1e-9 * v0.max()
    assert np.abs((post.mean - m.mean) @ d).max() < 1e-9
    e = np.cross(d, [0.0, 0.0, 1.0])
    e /= np.linalg.norm(e)
    across0 = np.einsum("a,kab,b->k", e, m.vertex_covariance(ids), e)
    across1 = np.einsum("a,kab,b->k", e, post.vertex_covariance(ids), e)
    assert np.all(across1 < 0.1 * across0)


def test_two_views_constrain_all_three_coordinates():
    m = mixed_model()
    ids = np.array([30, 30])
    y = _obs(m, [30], 10)[0]
    ap, lat = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    P = np.stack([np.eye(3) - np.outer(ap, ap), np.eye(3) - np.outer(lat, lat)]) / 0.5**2
    post = m.posterior(ids, np.stack([y, y]), precision=P)
    # x seen once (AP), y once (LAT), z twice: precision diag(1, 1, 2)/σ²
    ref = m.posterior([30], y[None], np.array([[0.5, 0.5, 0.5 / np.sqrt(2)]]))
    assert rel(post.mean, ref.mean) < 1e-10 and rel(model_cov(post), model_cov(ref)) < 1e-10


def test_zero_noise_interpolates_and_matches_dense():
    m = mixed_model()
    ids = np.array([3, 17, 50])
    Y = _obs(m, ids, 11)
    mean, cov = dense_posterior(m, ids, Y, np.zeros((9, 9)))
    post = m.posterior(ids, Y, 0.0)
    _check(post, mean, cov)
    assert np.abs(post.mean[ids] - Y).max() < 1e-9
    assert post.vertex_std(ids).max() < 1e-6
    assert np.sum(post.eigenvalues > 1e-9 * m.eigenvalues[0]) == m.rank - 9


def test_log_marginal_likelihood_matches_dense_density():
    m = mixed_model()
    ids = np.array([3, 17, 50, 99])
    Y = _obs(m, ids, 12)
    mu, C = dense(m)
    o = obs_index(ids)
    for sd in [0.5, 2.0, 8.0]:
        want = multivariate_normal(mu[o], C[np.ix_(o, o)] + sd**2 * np.eye(len(o))).logpdf(Y.reshape(-1))
        assert m.log_marginal_likelihood(ids, Y, sd) == pytest.approx(want, rel=1e-10)
    want = multivariate_normal(mu[o], C[np.ix_(o, o)]).logpdf(Y.reshape(-1))
    assert m.log_marginal_likelihood(ids, Y, 0.0) == pytest.approx(want, rel=1e-8)


def test_log_marginal_likelihood_chooses_the_generating_noise():
    m = mixed_model()
    rng = np.random.default_rng(13)
    ids = rng.choice(m.n_vertices, 60, replace=False)
    truth = m.instance_points(m.sample_coefficients(rng, 1)[0])
    Y = truth[ids] + rng.normal(0, 2.0, (len(ids), 3))
    sds = [0.5, 1.0, 2.0, 4.0, 8.0]
    best = sds[int(np.argmax([m.log_marginal_likelihood(ids, Y, s) for s in sds]))]
    assert best == 2.0


def test_log_marginal_likelihood_with_singular_precision_is_density_of_observed_components():
    m = mixed_model()
    ids = np.array([5])
    Y = _obs(m, ids, 14)
    d = np.array([0.0, 1.0, 0.0])
    P = ((np.eye(3) - np.outer(d, d)) / 1.0)[None]
    mu, C = dense(m)
    o = obs_index(ids)[[0, 2]]  # x and z: the components across the AP ray
    want = multivariate_normal(mu[o], C[np.ix_(o, o)] + np.eye(2)).logpdf(Y[0, [0, 2]])
    assert m.log_marginal_likelihood(ids, Y, precision=P) == pytest.approx(want, rel=1e-10)
