"""HierarchicalGP: the model at any amplitudes, its exact evidence and gradient, and the evidence fit, against dense
numpy."""

import functools

import numpy as np
import pytest
from _shape_models import dense, ellipsoid, obs_index
from scipy.stats import multivariate_normal

from probscap.core.shape import GaussianKernel, LowRankGP
from probscap.core.shape.hierarchical import Block, HierarchicalGP
from probscap.errors import InputError


@functools.cache
def factors():
    """A smooth (40 mm) and a rough (12 mm) block on the ellipsoid, at their nominal SDs."""
    m = ellipsoid()
    smooth = LowRankGP.from_kernel(m, GaussianKernel(40.0, 3.0), rank=30, n_inducing=120).scaled_basis
    rough = LowRankGP.from_kernel(m, GaussianKernel(12.0, 1.0), rank=60, n_inducing=120).scaled_basis
    return m, {"smooth": smooth, "rough": rough}


def model(amplitudes=None, bounds=((0.1, 10.0), (0.01, 10.0)), prior_sd=(np.inf, np.inf), unresolved=(0.0, 0.0)):
    m, F = factors()
    blocks = [Block(n, b, s, unresolved_sd=u) for n, b, s, u in zip(("smooth", "rough"), bounds, prior_sd, unresolved)]
    return HierarchicalGP.from_factors(m, None, F, blocks, amplitudes=amplitudes or {"smooth": 1.5, "rough": 0.7})


def test_the_model_at_any_amplitudes_is_the_weighted_sum_of_its_blocks():
    _, F = factors()
    for a in ({"smooth": 1.5, "rough": 0.7}, {"smooth": 0.2, "rough": 3.0}):
        h = model(a)
        K = a["smooth"] ** 2 * F["smooth"] @ F["smooth"].T + a["rough"] ** 2 * F["rough"] @ F["rough"].T
        _, C = dense(h)
        assert np.abs(C - K).max() < 1e-9 * np.abs(K).max()
        assert np.abs(h.basis.T @ h.basis - np.eye(h.rank)).max() < 1e-10
        assert np.all(np.diff(h.eigenvalues) <= 1e-12)  # descending
        for name in F:
            assert np.abs(h.block_factor(name) - F[name]).max() < 1e-9 * np.abs(F[name]).max()


def test_the_evidence_is_the_dense_gaussian_density_also_through_rays_and_noise_groups():
    h = model()
    rng = np.random.default_rng(0)
    ids = rng.choice(h.n_vertices, 50, replace=False)
    y = h.sample(1).vertices[ids] + rng.normal(0.0, 0.3, (50, 3))
    mu, C = dense(h)
    o = obs_index(ids)
    resid = (y - h.mean[ids]).reshape(-1)
    # isotropic noise
    want = multivariate_normal(np.zeros(len(o)), C[np.ix_(o, o)] + 0.09 * np.eye(len(o))).logpdf(resid)
    assert h.log_evidence(ids, y, 0.3) == pytest.approx(want, abs=1e-8)
    assert h.log_evidence(ids, y, 0.3) == pytest.approx(h.log_marginal_likelihood(ids, y, 0.3), abs=1e-8)
    # at other amplitudes, without forming that model
    other = model({"smooth": 0.5, "rough": 2.0})
    assert h.log_evidence(ids, y, 0.3, amplitudes={"smooth": 0.5, "rough": 2.0}) == pytest.approx(
        other.log_marginal_likelihood(ids, y, 0.3), abs=1e-8
    )
    # noise groups: the second half's noise SD scaled by κ = 2.5
    groups = np.repeat([0, 1], 25)
    sd = np.where(groups == 0, 0.3, 0.75)
    want = multivariate_normal(np.zeros(len(o)), C[np.ix_(o, o)] + np.diag(np.repeat(sd**2, 3))).logpdf(resid)
    assert h.log_evidence(ids, y, 0.3, noise_groups=groups, noise_scales={1: 2.5}) == pytest.approx(want, abs=1e-8)
    # ray-degenerate precisions (a point seen in one view): the density of the observed components
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = (np.eye(3) - np.einsum("ka,kb->kab", d, d)) / 0.09
    assert h.log_evidence(ids, y, precision=P) == pytest.approx(
        h.log_marginal_likelihood(ids, y, precision=P), abs=1e-8
    )


def test_the_evidence_gradient_is_exact():
    h = model()
    rng = np.random.default_rng(1)
    ids = rng.choice(h.n_vertices, 60, replace=False)
    groups = np.repeat([0, 1], 30)
    y = h.sample(2).vertices[ids] + rng.normal(0.0, 0.3, (60, 3)) * np.where(groups == 0, 1.0, 2.0)[:, None]
    f = h._evidence_function(ids, y, 0.3, None, groups)
    theta = np.array([np.log(1.3), np.log(0.6), 0.2, 0.5])
    _, g = f(theta)
    e = 1e-6
    num = [(f(theta + e * np.eye(4)[j])[0] - f(theta - e * np.eye(4)[j])[0]) / (2 * e) for j in range(4)]
    assert np.allclose(g, num, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_evidence_fit_recovers_the_amplitudes_of_synthetic_data(seed):
    """Every vertex observed with 0.1 mm noise: each amplitude is known to ~1/sqrt(2 r) in log (a chi-square with r
    dof)."""
    truth = model({"smooth": 2.0, "rough": 0.5})
    start = model({"smooth": 1.0, "rough": 1.0})
    rng = np.random.default_rng(seed)
    ids = np.arange(truth.n_vertices)
    y = truth.sample(rng).vertices + rng.normal(0.0, 0.1, (truth.n_vertices, 3))
    fit = start.evidence_fit(ids, y, 0.1)
    for name, r in start.block_ranks().items():
        tol = 4.0 / np.sqrt(2.0 * r)  # four standard deviations of log(a_hat)
        assert abs(np.log(fit.amplitudes[name]) - np.log(truth.amplitudes[name])) < tol, (name, fit.amplitudes)
    assert fit.log_evidence >= fit.log_evidence_start and not fit.at_upper_bound
    # the noise scale too: data made with 2.5x the stated noise
    y2 = truth.sample(rng).vertices + rng.normal(0.0, 0.25, (truth.n_vertices, 3))
    fit2 = start.evidence_fit(ids, y2, 0.1, noise_groups=np.zeros(len(ids), int), noise_scale_bounds=(0.5, 10.0))
    # 3N = 486 noise components: log(κ_hat) has SD about 1 / sqrt(2 · 486) = 0.03
    assert abs(np.log(fit2.noise_scales[0]) - np.log(2.5)) < 0.15


def test_bounds_and_the_hyperprior_hold_the_fit():
    truth = model({"smooth": 2.0, "rough": 0.5})
    rng = np.random.default_rng(3)
    ids = np.arange(truth.n_vertices)
    y = truth.sample(rng).vertices + rng.normal(0.0, 0.1, (truth.n_vertices, 3))
    capped = model({"smooth": 1.0, "rough": 1.0}, bounds=((1.0, 1.5), (0.01, 10.0)))
    fit = capped.evidence_fit(ids, y, 0.1)
    assert fit.amplitudes["smooth"] == pytest.approx(1.5) and fit.at_upper_bound == ("smooth",)
    fixed = model({"smooth": 1.0, "rough": 1.0}, bounds=((1.0, 1.0), (0.01, 10.0)))
    assert fixed.evidence_fit(ids, y, 0.1).amplitudes["smooth"] == 1.0
    # a tight hyperprior about 1 pulls the estimate towards it
    tight = model({"smooth": 1.0, "rough": 1.0}, prior_sd=(0.05, np.inf)).evidence_fit(ids, y, 0.1)
    free = model({"smooth": 1.0, "rough": 1.0}).evidence_fit(ids, y, 0.1)
    assert abs(np.log(tight.amplitudes["smooth"])) < abs(np.log(free.amplitudes["smooth"]))


def test_moving_the_model_keeps_its_blocks_and_amplitudes():
    from scipy.spatial.transform import Rotation

    from probscap.core.shape import similarity_matrix

    h = model()
    T = similarity_matrix(Rotation.from_rotvec([0.2, -0.1, 0.3]).as_matrix(), [5.0, -3.0, 2.0], 1.2)
    moved = h.transformed(T)
    plain = LowRankGP.transformed(h, T)
    assert isinstance(moved, HierarchicalGP) and moved.amplitudes == h.amplitudes
    assert np.allclose(dense(moved)[1], dense(plain)[1], atol=1e-9) and np.allclose(moved.mean, plain.mean)
    again = moved.with_amplitudes({"rough": 2.0})
    want = model({"smooth": 1.5, "rough": 2.0}).transformed(T)
    assert np.allclose(dense(again)[1], dense(want)[1], atol=1e-8)
    # a derived model (the posterior) is a plain LowRankGP
    post = moved.posterior([0, 1], moved.mean[[0, 1]], 1.0)
    assert type(post) is LowRankGP


def test_unresolved_error_scales_with_the_amplitudes():
    h = model({"smooth": 1.0, "rough": 2.0}, unresolved=(0.0, 0.5))
    assert h.unresolved_sd == pytest.approx(1.0)
    assert h.with_amplitudes({"rough": 0.5}).unresolved_sd == pytest.approx(0.25)


def test_bad_blocks_and_amplitudes_are_refused():
    with pytest.raises(InputError, match="bounds"):
        Block("x", (0.0, 1.0))
    with pytest.raises(InputError, match="prior_sd"):
        Block("x", (1.0, 2.0), 0.0)
    with pytest.raises(InputError, match=r"\[0.01, 10\]"):
        model().with_amplitudes({"rough": 20.0})
    with pytest.raises(InputError, match="unknown block"):
        model().with_amplitudes({"bone": 1.0})
    m, F = factors()
    with pytest.raises(InputError, match="same blocks"):
        HierarchicalGP.from_factors(m, None, F, [Block("smooth", (1, 2))])
    h = model()
    with pytest.raises(InputError, match="noise > 0"):
        h.evidence_fit([0, 1], h.mean[[0, 1]], 0.0)


def test_an_amplitude_the_observations_cannot_see_follows_its_prior_mean_block():
    m, F = factors()
    rng = np.random.default_rng(11)
    ids = rng.choice(m.n_vertices, 80, replace=False)
    # the rough block moves no observed vertex: the evidence is flat in its amplitude
    local = F["rough"].copy().reshape(m.n_vertices, 3, -1)
    local[ids] = 0.0
    local = local.reshape(3 * m.n_vertices, -1)
    factors_ = {"smooth": F["smooth"], "local": local}

    def fitted(parent):
        blocks = [Block("smooth", (0.1, 10.0)), Block("local", (0.5, 10.0), 1.0, prior_mean_block=parent)]
        h = HierarchicalGP.from_factors(m, None, factors_, blocks, amplitudes={"smooth": 1.0, "local": 1.0})
        truth = h.with_amplitudes({"smooth": 2.5}).sample(np.random.default_rng(12))
        return h.evidence_fit(ids, truth.vertices[ids], 0.2)

    tied, free = fitted("smooth"), fitted(None)
    assert tied.amplitudes["smooth"] == pytest.approx(free.amplitudes["smooth"], rel=1e-6)  # the same data
    assert tied.amplitudes["smooth"] > 1.5
    # the hyperprior N(log a_smooth, 1) alone decides: at its centre, where it is 0
    assert tied.amplitudes["local"] == pytest.approx(tied.amplitudes["smooth"], rel=1e-4)
    assert tied.log_hyperprior == pytest.approx(0.0, abs=1e-8)
    assert free.amplitudes["local"] == pytest.approx(1.0, rel=1e-4)  # N(0, 1) on log a: at 1
    with pytest.raises(InputError, match="another block"):
        Block("local", prior_mean_block="local")
    with pytest.raises(InputError, match="not a block"):
        HierarchicalGP.from_factors(
            m, None, factors_, [Block("smooth"), Block("local", prior_mean_block="shape")], amplitudes=None
        )
