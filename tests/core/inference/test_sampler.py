"""emcee against the analytic GP posterior, the Laplace move, the stopping rule and HDF resume."""

import numpy as np
import pytest
from _shape_models import mixed_model

from probscap.core.inference.diagnostics import converged
from probscap.core.inference.likelihoods import Landmarks3D
from probscap.core.inference.moves import FittedMove, LaplaceMove, make_moves
from probscap.core.inference.parameters import Parameterization
from probscap.core.inference.posterior import LogPosterior, linearized_reference
from probscap.core.inference.sampler import Adaptation, fit_moments, run_ensemble, sample_posterior
from probscap.errors import InputError

IDS = np.array([0, 5, 40, 80, 120, 150])


def landmark_case(seed=0, sd=1.0):
    model = mixed_model()
    rng = np.random.default_rng(seed)
    truth = model.instance_points(rng.standard_normal(model.rank))
    targets = truth[IDS] + rng.normal(0, sd, (len(IDS), 3))
    return model, targets


def test_linearized_reference_of_gaussian_landmarks_is_the_exact_posterior():
    model, targets = landmark_case()
    where = np.random.default_rng(1).standard_normal(model.rank)
    m, F = linearized_reference(
        Parameterization(model, k=4, sample_pose=False), [Landmarks3D(IDS, targets, 1.0)], where
    )
    m_ref, C_ref = model.posterior_coefficients(IDS, targets, 1.0)
    assert np.allclose(m, m_ref, atol=1e-10) and np.allclose(F @ F.T, C_ref, atol=1e-10)
    # with the pose: the same conditioning with the linearised rigid motions as six more Gaussian coefficients
    p = Parameterization(model, k=4, rotation_sd=0.1, translation_sd=3.0)
    m6, F6 = linearized_reference(p, [Landmarks3D(IDS, targets, 1.0)], np.zeros(model.rank))
    J = p.pose_jacobian(model.mean[IDS]).reshape(-1, 6)
    Wo = model.scaled_basis.reshape(model.n_vertices, 3, -1)[IDS].reshape(-1, model.rank)
    A = np.hstack([J, Wo])
    prior = np.diag(np.concatenate([[0.01] * 3, [9.0] * 3, np.ones(model.rank)]))
    S = A @ prior @ A.T + np.eye(len(A))
    G = prior @ A.T @ np.linalg.inv(S)
    assert np.allclose(m6, G @ (targets - model.mean[IDS]).reshape(-1), atol=1e-9)
    assert np.allclose(F6 @ F6.T, prior - G @ A @ prior, atol=1e-9)


def test_log_posterior_is_prior_plus_terms():
    model, targets = landmark_case()
    term = Landmarks3D(IDS, targets, 1.0)
    p = Parameterization(model, k=4)
    lp = LogPosterior(p, [term])
    th = np.random.default_rng(2).normal(0, 0.05, (3, p.dim))
    want = p.log_prior(th) + term.log_likelihood(p.points(th)[:, IDS])
    assert np.allclose(lp(th), want, rtol=1e-12)
    assert isinstance(lp(th[0]), float)
    parts = lp.breakdown(th)
    assert np.allclose(parts["prior"] + parts["landmarks3d"], want)


def test_emcee_matches_the_analytic_posterior_for_a_known_pose_and_gaussian_landmarks():
    """Mean and per-vertex SD of the samples equal the closed-form posterior within Monte-Carlo error.

    k = 4 coefficients are sampled, the other 36 follow their exact Gaussian
    conditional. The Monte-Carlo SD of a sample mean is sd / sqrt(ESS) and
    of a sample SD about sd / sqrt(2 ESS); with the smallest ESS of the
    chain and 486 correlated coordinates, 5 of those bound every vertex.
    """
    model, targets = landmark_case()
    post = model.posterior(IDS, targets, 1.0)
    res = sample_posterior(
        model,
        [Landmarks3D(IDS, targets, 1.0)],
        settings={"k": 4, "pose": "fixed", "max_steps": 600, "n_samples": 6000, "seed": 3},
    )
    d = res.chain.diagnostics
    ess = float(d.ess.min())
    # the fitted proposal on an exactly Gaussian posterior: nearly every proposal is accepted, τ near 1
    assert ess > 1000 and d.acceptance_fraction > 0.8 and d.tau.max() < 2.0 and d.adaptation_steps == 200
    S = res.samples
    sd = post.vertex_std()
    # every vertex: |Δ mean| per coordinate within 5 Monte-Carlo SDs (its posterior SD per coordinate is at most its
    # √trace)
    assert np.all(np.abs(S.mean_points - post.mean).max(axis=1) < 5 * sd / np.sqrt(ess))
    assert np.abs(S.vertex_std() / sd - 1).max() < 5 / np.sqrt(2 * min(ess, len(S)))
    # the sampled leading coefficients have the analytic marginal
    m, C = model.posterior_coefficients(IDS, targets, 1.0)
    assert np.allclose(S.theta.mean(axis=0), m[:4], atol=5 * np.sqrt(np.diag(C)[:4].max() / ess))


def test_laplace_move_alone_samples_its_target_even_with_a_wrong_proposal():
    """An independence proposal with the wrong centre and width still has the target as stationary law (MH ratio)."""
    mean, cov = np.array([1.0, -2.0]), np.array([[1.0, 0.6], [0.6, 2.0]])
    P = np.linalg.inv(cov)

    def log_prob(x):
        d = np.atleast_2d(x) - mean
        return -0.5 * np.einsum("wi,ij,wj->w", d, P, d)

    move = LaplaceMove(mean + [0.5, -0.5], 1.7 * cov, df=5.0)
    init = np.random.default_rng(4).normal(mean, 1.0, (32, 2))
    ch = run_ensemble(log_prob, init, moves=[(move, 1.0)], seed=5, max_steps=1500, check_every=500, autocorr_factor=1e9)
    x = ch.chain[200:].reshape(-1, 2)
    ess = float(ch.diagnostics.ess.min())
    assert np.abs(x.mean(axis=0) - mean).max() < 5 * np.sqrt(2.0 / ess)
    assert np.abs(np.cov(x.T) - cov).max() < 5 * 2.0 * np.sqrt(2.0 / ess)
    assert ch.diagnostics.tau.max() < 5  # nearly independent draws


def test_fitted_move_density_is_the_defensive_mixture():
    """Its log-density differs from (1 - h) N + h t (scipy's) by one constant, log det of the Cholesky factor."""
    from scipy import stats

    mean, cov = np.array([0.5, -1.0, 2.0]), np.array([[2.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 0.5]])
    move = FittedMove(mean, cov, heavy=0.2, df=4.0)
    x = np.random.default_rng(13).normal(0, 3, (50, 3))
    want = np.logaddexp(
        np.log(0.8) + stats.multivariate_normal(mean, cov).logpdf(x),
        np.log(0.2) + stats.multivariate_t(mean, cov, df=4.0).logpdf(x),
    )
    diff = move._log_density(x) - want
    assert np.allclose(diff, 0.5 * np.log(np.linalg.det(cov)), atol=1e-10)
    with pytest.raises(InputError, match="heavy"):
        FittedMove(mean, cov, heavy=0.0)
    with pytest.raises(InputError, match="finite"):
        FittedMove(mean, cov, df=np.inf)


def test_fitted_move_alone_samples_a_heavy_tailed_target_even_with_a_wrong_fit():
    """Target: x ~ N(1, 1), y ~ t_7 (variance 7/5); proposal centred off, too narrow: the MH ratio gives the moments."""

    def log_prob(p):
        p = np.atleast_2d(p)
        return -0.5 * (p[:, 0] - 1.0) ** 2 - 4.0 * np.log1p(p[:, 1] ** 2 / 7.0)

    move = FittedMove([1.4, 0.3], np.diag([0.6, 0.5]), heavy=0.1, df=5.0)
    init = np.random.default_rng(14).normal(0, 1, (32, 2))
    ch = run_ensemble(
        log_prob, init, moves=[(move, 1.0)], seed=15, max_steps=3000, check_every=1000, autocorr_factor=1e9
    )
    x = ch.chain[100:].reshape(-1, 2)
    ess = float(ch.diagnostics.ess.min())
    assert ess > 1000  # too narrow a fit mixes slowly in the tails (τ about 30 here), but it mixes
    assert abs(x[:, 0].mean() - 1.0) < 5 * np.sqrt(1.0 / ess) and abs(x[:, 1].mean()) < 5 * np.sqrt(1.4 / ess)
    # sample variance: SE about sd² sqrt(2 / ESS) for x; y's fourth moment (t_7: kurtosis 5 + 3) makes it sqrt(7 / ESS)
    assert abs(x[:, 0].var() - 1.0) < 5 * np.sqrt(2.0 / ess) and abs(x[:, 1].var() - 1.4) < 5 * 1.4 * np.sqrt(7.0 / ess)


def test_fit_moments_of_draws_and_its_fallback():
    rng = np.random.default_rng(16)
    C = np.array([[1.0, 0.8], [0.8, 2.0]])
    x = rng.multivariate_normal([3.0, -1.0], C, 20000)
    m, S = fit_moments(x.reshape(100, 200, 2), None)
    assert np.allclose(m, [3.0, -1.0], atol=5 * np.sqrt(2.0 / 20000))
    assert np.allclose(S, C, atol=5 * 2.0 * np.sqrt(2.0 / 20000))
    fallback = (np.zeros(2), np.eye(2))
    assert fit_moments(np.ones((50, 2)), fallback) is fallback  # walkers that never moved
    assert fit_moments(x[:3], fallback) is fallback  # fewer than 2 D draws
    # perfectly correlated draws: still positive definite (eigenvalue floor)
    m, S = fit_moments(np.stack([x[:, 0], 2 * x[:, 0]], axis=1), fallback)
    assert np.all(np.linalg.eigvalsh(S) > 0)


def test_adaptation_of_nothing_is_the_plain_run():
    """No pilot and no rounds: the schedule on the start fit, the very chain ``moves`` alone would make."""
    init = np.random.default_rng(17).normal(0, 1, (16, 2))
    start = (np.zeros(2), np.diag([1.0, 4.0]))
    moves = lambda *fit: make_moves({"stretch": 0.6, "laplace": 0.4}, laplace=start)  # noqa: E731
    kw = dict(seed=18, max_steps=200, check_every=100, autocorr_factor=1e9)
    plain = run_ensemble(gaussian_target, init, moves=moves(), **kw)
    adapted = run_ensemble(gaussian_target, init, adaptation=Adaptation(moves, start), **kw)
    assert np.array_equal(plain.chain, adapted.chain) and adapted.diagnostics.adaptation_steps == 0
    assert np.array_equal(plain.diagnostics.acceptance, adapted.diagnostics.acceptance)
    with pytest.raises(InputError, match="either `moves` or an `adaptation`"):
        run_ensemble(gaussian_target, init, moves=moves(), adaptation=Adaptation(moves, start), max_steps=10)


def test_the_adaptation_fits_the_proposal_and_resumes_bit_for_bit(tmp_path):
    """A pilot far too narrow and off-centre, refitted twice: the kept chain mixes like independent draws.

    Stopped inside the pilot, inside a round and inside the kept chain, and
    continued from the file each time: the uninterrupted run's chain.
    """
    init = np.random.default_rng(19).normal(0, 0.1, (16, 2)) + 2.0
    start = (np.array([2.0, 2.0]), np.diag([0.01, 0.01]))

    def adaptation():
        fitted = lambda m, C: make_moves({"fitted": 1.0}, fitted=(m, C))  # noqa: E731
        pilot = make_moves({"stretch": 0.6, "laplace": 0.4}, laplace=start)
        return Adaptation(fitted, start, pilot, pilot_steps=60, rounds=2, round_steps=30)

    kw = dict(seed=20, check_every=50, autocorr_factor=1e9, autocorr_rtol=1.0)
    whole = run_ensemble(gaussian_target, init, adaptation=adaptation(), max_steps=200, **kw)
    d = whole.diagnostics
    assert d.adaptation_steps == 120 and [p["phase"] for p in d.adaptation] == ["pilot", "round 1", "round 2"]
    assert len(whole.chain) == 200 and d.acceptance_fraction > 0.7 and d.tau.max() < 2.0
    x = whole.chain.reshape(-1, 2)
    ess = float(d.ess.min())
    assert np.all(np.abs(x.mean(axis=0)) < 5 * np.sqrt(np.array([1.0, 4.0]) / ess))
    # killed (the log-density raises) inside the pilot, inside round 1 and inside the kept chain, resumed each time
    import emcee

    path = tmp_path / "adapted.h5"
    where = []
    for calls in (40, 70, 70):  # evaluations of each run (a stretch step makes two, the others one)
        with pytest.raises(RuntimeError, match="killed"):
            run_ensemble(
                Killed(gaussian_target, calls), init, adaptation=adaptation(), max_steps=200, backend=path, **kw
            )
        where.append(emcee.backends.HDFBackend(str(path), read_only=True).iteration)
    assert where[0] < 60 < where[1] < 90 < 120 < where[2], where  # pilot, round 1, kept chain
    rest = run_ensemble(
        gaussian_target, init * 0, adaptation=adaptation(), max_steps=200, backend=path, **{**kw, "seed": 99}
    )
    assert rest.diagnostics.resumed_from == where[2] - 120 and np.array_equal(rest.chain, whole.chain)
    assert np.array_equal(rest.log_prob, whole.log_prob)


class Killed:
    """A log-density that raises after ``calls`` evaluations since the start, like a killed process."""

    def __init__(self, log_prob, calls):
        self.log_prob, self.left = log_prob, calls

    def __call__(self, x):
        self.left -= 1
        if self.left < 0:
            raise RuntimeError("killed")
        return self.log_prob(x)


def gaussian_target(x):
    x = np.atleast_2d(x)
    return -0.5 * np.sum(x * x / np.array([1.0, 4.0]), axis=1)


def test_stopping_rule_says_why():
    ok, why = converged(1000, [10.0, 12.0], [10.05, 12.05], factor=50, rtol=0.01)
    assert ok and "1000 steps > 50 x max τ = 600" in why
    ok, why = converged(500, [10.0, 12.0], [10.05, 12.05], factor=50, rtol=0.01)
    assert not ok and "500 steps <= 50 x max τ = 600" in why
    ok, why = converged(5000, [10.0, 12.0], [9.0, 12.0], factor=50, rtol=0.01)
    assert not ok and "τ changed 10.0 %" in why
    assert not converged(5000, [10.0, 12.0], None)[0]
    assert "not yet" in converged(5000, [np.nan, 1.0], [1.0, 1.0])[1]
    ok, why = converged(1000, [10.0, 12.0], [10.05, 12.05], factor=50, rtol=0.01, ess=[1500.0, 900.0], min_ess=1000)
    assert not ok and "min ESS 900 < 1000" in why
    ok, why = converged(1000, [10.0, 12.0], [10.05, 12.05], factor=50, rtol=0.01, ess=[1500.0, 1100.0], min_ess=1000)
    assert ok and "min ESS 1100 >= 1000" in why


def test_run_ensemble_stops_on_convergence_or_on_its_budget():
    init = np.random.default_rng(6).normal(0, 1, (16, 2))
    moves = make_moves({"stretch": 0.5, "de": 0.5})
    ch = run_ensemble(gaussian_target, init, moves=moves, seed=7, max_steps=4000, check_every=100, autocorr_rtol=0.05)
    d = ch.diagnostics
    assert d.stopped_by == "converged" and d.steps > 50 * d.tau.max() and d.steps < 4000
    assert d.burn_in >= 2 * d.tau.max() - 1 and d.thin >= 1
    short = run_ensemble(gaussian_target, init, seed=7, max_steps=150, check_every=100)
    assert (
        short.diagnostics.stopped_by == "max_steps"
        and short.diagnostics.steps == 150
        and "budget of 150 steps" in short.diagnostics.reason
    )
    timed = run_ensemble(gaussian_target, init, seed=7, max_steps=10**6, max_seconds=1e-9, check_every=10)
    assert timed.diagnostics.stopped_by == "max_seconds" and timed.diagnostics.steps == 10
    with pytest.raises(InputError, match="twice the 2 parameters"):
        run_ensemble(gaussian_target, init[:3], max_steps=10)


def test_a_run_continued_from_its_hdf_backend_equals_the_uninterrupted_run(tmp_path):
    init = np.random.default_rng(8).normal(0, 1, (16, 2))

    def moves():
        return make_moves({"stretch": 0.6, "laplace": 0.4}, laplace=(np.zeros(2), np.diag([1.0, 4.0])))

    whole = run_ensemble(
        gaussian_target, init, moves=moves(), seed=9, max_steps=300, check_every=100, autocorr_factor=1e9
    )
    path = tmp_path / "chain.h5"
    first = run_ensemble(
        gaussian_target, init, moves=moves(), seed=9, backend=path, max_steps=200, check_every=100, autocorr_factor=1e9
    )
    assert first.diagnostics.steps == 200
    # a new process would build everything again: new moves, another (ignored) start
    rest = run_ensemble(
        gaussian_target,
        init * 0 + 5,
        moves=moves(),
        seed=123,
        backend=path,
        max_steps=300,
        check_every=100,
        autocorr_factor=1e9,
    )
    assert rest.diagnostics.resumed_from == 200 and rest.diagnostics.steps == 300
    assert np.array_equal(rest.chain, whole.chain) and np.array_equal(rest.log_prob, whole.log_prob)
    with pytest.raises(InputError, match="holds 16 walkers x 2 parameters"):
        run_ensemble(gaussian_target, np.zeros((8, 3)) + np.arange(24).reshape(8, 3), backend=path, max_steps=400)


def test_sample_posterior_resumes_from_its_backend_and_refuses_other_inputs(tmp_path):
    model, targets = landmark_case(seed=1)
    terms = [Landmarks3D(IDS, targets, 1.0)]
    settings = {"k": 3, "max_steps": 200, "check_every": 100, "backend": str(tmp_path / "run.h5"), "n_samples": 200}
    first = sample_posterior(model, terms, settings=settings)
    again = sample_posterior(model, terms, settings={**settings, "max_steps": 300})
    assert "setup_from_backend" in again.timings and again.chain.diagnostics.resumed_from == 200
    assert np.array_equal(again.chain.chain[:200], first.chain.chain)
    assert np.array_equal(again.map_theta, first.map_theta)
    with pytest.raises(InputError, match="holds a run of other inputs"):
        sample_posterior(model, [Landmarks3D(IDS, targets + 1.0, 1.0)], settings=settings)


def test_sampled_pose_recovers_a_known_rigid_motion():
    """3D landmarks of a moved instance: the pose samples cover the true motion, the shape the truth."""
    from probscap.core.inference.parameters import pose_matrix
    from probscap.core.shape.alignment import apply_transform

    model = mixed_model()
    rng = np.random.default_rng(10)
    alpha = rng.standard_normal(model.rank)
    ids = np.arange(0, model.n_vertices, 8)
    c = model.mean.mean(axis=0)
    T = pose_matrix([0.03, -0.02, 0.05], [1.0, -0.5, 2.0], 0.0, c)
    targets = apply_transform(T, model.instance_points(alpha)[ids]) + rng.normal(0, 0.3, (len(ids), 3))
    res = sample_posterior(
        model,
        [Landmarks3D(ids, targets, 0.3)],
        settings={"k": 6, "max_steps": 400, "n_samples": 2000, "relinearize": 2},
    )
    S = res.samples
    truth = apply_transform(T, model.instance_points(alpha))
    z = S.errors(truth) / S.vertex_std()
    assert np.sqrt(np.mean(z**2)) < 2.0  # errors of the order of the posterior SD
    assert S.coverage(truth)[0.99] > 0.8


def test_flat_keeps_every_walker_and_at_most_n():
    init = np.random.default_rng(11).normal(0, 1, (16, 2))
    ch = run_ensemble(gaussian_target, init, seed=12, max_steps=400, check_every=100, autocorr_factor=1e9)
    for n in (50, 160, 999):
        x, lp = ch.flat(n)
        assert len(x) <= n and len(x) == len(lp) and len(x) >= min(n, 16) * 0.9
        # every walker contributes: the samples come from all 16 columns of the chain
        d = ch.diagnostics
        kept = ch.chain[d.burn_in :: d.thin]
        walkers = {int(np.argwhere(np.all(kept == xi, axis=2))[0, 1]) for xi in x}
        assert len(walkers) == 16
    x_all, _ = ch.flat()
    assert len(x_all) == (400 - ch.diagnostics.burn_in + ch.diagnostics.thin - 1) // ch.diagnostics.thin * 16


def test_every_move_the_config_accepts_is_made_from_emcee_or_probscap():
    """MOVES is built from the table make_moves uses, so the config's list cannot drift from the factory."""
    import emcee

    from probscap.core.inference.moves import FittedMove, LaplaceMove, make_moves
    from probscap.core.inference.settings import EMCEE_MOVES, MOVES

    assert set(MOVES) == {*EMCEE_MOVES, "laplace", "fitted"}
    lap = (np.zeros(2), np.eye(2))
    ours = {"laplace": LaplaceMove, "fitted": FittedMove}
    for name in MOVES:
        ((move, weight),) = make_moves({name: 1.0}, laplace=lap)
        expected = ours[name] if name in ours else getattr(emcee.moves, EMCEE_MOVES[name])
        assert type(move) is expected and weight == 1.0
