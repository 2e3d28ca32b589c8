"""Posterior summaries: bands, PIT values and coverage (against chi-square), sample meshes, maps."""

import numpy as np
import pytest
from _shape_models import mixed_model
from scipy.stats import chi2

from probscap.core.inference.parameters import Parameterization, RestConditional
from probscap.core.inference.samples import LEVELS, GaussianPosterior, PosteriorSamples, coverage_from_pit
from probscap.core.mesh import read_mesh
from probscap.core.shape import LowRankGP
from probscap.workflows.reports.maps import write_uncertainty_maps


def isotropic_points(n=50, sd=2.0):
    """A point-cloud GP whose every vertex has covariance sd² I (one independent 3D normal per vertex)."""
    ref = np.random.default_rng(0).normal(0, 10, (n, 3))
    return LowRankGP(ref, basis=np.eye(3 * n), eigenvalues=np.full(3 * n, sd * sd))


def test_gaussian_band_is_the_chi_square_ball():
    g = GaussianPosterior(isotropic_points(), n_draws=20000, rng=1)
    for q in (0.5, 0.95):
        # MC quantile with 20000 draws: relative error ~ sqrt(q (1 - q) / n) / (f(x) x) < 1 %
        assert np.allclose(g.radius(q), 2.0 * np.sqrt(chi2.ppf(q, 3)), rtol=0.02)
    d = np.linspace(0.1, 8.0, 50)
    truth = g.mean_points + d[:, None] * np.array([0.6, 0.0, 0.8])
    assert np.allclose(g.pit(truth), chi2.cdf(d**2 / 4.0, 3), atol=0.01)
    assert np.allclose(g.vertex_std(), 2.0 * np.sqrt(3))


def test_truths_drawn_from_the_posterior_are_covered_at_every_level():
    g = GaussianPosterior(isotropic_points(400), rng=2)
    rng = np.random.default_rng(3)
    cov = np.mean([list(g.coverage(g.mean_points + rng.normal(0, 2.0, (400, 3))).values()) for _ in range(10)], axis=0)
    # 4000 independent PIT values: binomial SD <= 0.008
    assert np.allclose(cov, LEVELS, atol=0.03)
    assert coverage_from_pit([0.1, 0.5, 0.96], (0.5, 0.95)) == {0.5: 2 / 3, 0.95: 2 / 3}


def samples_of(model, n=400, k=4, seed=4):
    """Samples of the prior through a Parameterization with the pose fixed: exact draws of N(0, I) coefficients."""
    p = Parameterization(model, k=k, sample_pose=False)
    rng = np.random.default_rng(seed)
    return PosteriorSamples(p, rng.standard_normal((n, k)), rest_noise=rng.standard_normal((n, model.rank - k)))


def test_sample_summaries_agree_with_the_model():
    model = mixed_model()
    S = samples_of(model, n=2000)
    # mean and SD of prior draws: Monte-Carlo error sd / sqrt(2000)
    sd = model.vertex_std()
    assert np.abs(S.mean_points - model.mean).max() < 5 * sd.max() / np.sqrt(2000)
    assert np.abs(S.vertex_std() / sd - 1).max() < 5 / np.sqrt(2 * 2000)
    # band and PIT agree: a vertex is inside the q-band exactly when its PIT <= q (up to ties)
    truth = model.instance_points(np.random.default_rng(5).standard_normal(model.rank))
    pit, r = S.pit(truth), S.radius(0.9)
    d = np.linalg.norm(truth - S.mean_points, axis=1)
    assert np.mean((pit <= 0.9) == (d <= r)) > 0.98
    g = GaussianPosterior(model, rng=6)
    assert np.allclose(S.radius(0.95), g.radius(0.95), rtol=0.1)


def test_rest_noise_adds_the_conditional_variance():
    model = mixed_model()
    k = 3
    p = Parameterization(model, k=k, sample_pose=False)
    held = p.with_rest(RestConditional.prior(model.rank - k, k, mode="held"))
    rng = np.random.default_rng(7)
    th = rng.standard_normal((300, k))
    z = rng.standard_normal((300, model.rank - k))
    full, fixed = PosteriorSamples(p, th, rest_noise=z), PosteriorSamples(held, th, rest_noise=z)
    assert np.allclose(fixed.coefficients[:, k:], 0.0) and not np.allclose(full.coefficients[:, k:], 0.0)
    assert np.all(full.vertex_std() > fixed.vertex_std())


def test_meshes_and_maps_are_written(tmp_path):
    model = mixed_model()
    S = samples_of(model, n=40)
    paths = S.write_meshes(tmp_path / "samples", 3)
    assert len(paths) == 3 and np.allclose(read_mesh(paths[0]).vertices, S.mesh(0).vertices, atol=1e-4)
    S.save(tmp_path / "s.npz")
    with np.load(tmp_path / "s.npz") as f:
        assert f["theta"].shape == (40, 4) and list(f["names"]) == list(S.parameterization.names)
    truth = model.instance(np.zeros(model.rank))
    files = write_uncertainty_maps(
        tmp_path / "maps", S.mean_mesh(), S.vertex_std(), band=S.radius(0.95), truth=truth, prefix="t"
    )
    assert set(files) == {"uncertainty_png", "uncertainty_ply", "uncertainty_vtk", "error_png"}
    assert files["uncertainty_png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    vtk = files["uncertainty_vtk"].read_text(errors="replace")
    assert "std_mm" in vtk and "band95_mm" in vtk and "error_mm" in vtk
    header = files["uncertainty_ply"].read_bytes()[:2000].decode("ascii", errors="replace")
    assert "property uchar red" in header and "std_mm" in header
    with pytest.raises(Exception, match="out of range"):
        S.mesh(40)


def test_a_per_vertex_model_error_adds_along_each_normal():
    from probscap.errors import InputError

    model = mixed_model()
    N = model.n_vertices
    tau = np.linspace(0.0, 3.0, N)
    g = GaussianPosterior(model, rng=8, unresolved_sd=tau)
    n = g.mean_mesh().vertex_normals()
    extra = g.vertex_covariance() - model.vertex_covariance()
    assert np.allclose(extra, (tau**2)[:, None, None] * np.einsum("ka,kb->kab", n, n), atol=1e-12)
    assert np.allclose(g.vertex_std() ** 2, model.vertex_std() ** 2 + tau**2, rtol=1e-12)
    # samples draw it: the mean squared distance of a vertex from the mean grows by tau² (Monte Carlo, 2000 draws)
    S0 = samples_of(model, n=2000)
    S1 = samples_of(model, n=2000)
    S1.unresolved_sd = tau
    grow = np.mean(S1.distances().astype(float) ** 2, axis=0) - np.mean(S0.distances().astype(float) ** 2, axis=0)
    far = tau > 1.5
    # E[d1²] - E[d0²] = tau², the draws' cross term has mean 0: relative error ~ a few / sqrt(2000) over the vertices
    assert np.mean(grow[far] / tau[far] ** 2) == pytest.approx(1.0, abs=0.05)
    with pytest.raises(InputError, match="one per vertex"):
        GaussianPosterior(model, unresolved_sd=np.ones(N + 1))
    with pytest.raises(InputError, match=">= 0"):
        GaussianPosterior(model, unresolved_sd=-tau)
