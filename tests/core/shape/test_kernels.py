"""Kernels: closed forms, algebra (+, *, scaling), positive semi-definiteness."""

import numpy as np
import pytest
from _shape_models import ellipsoid

from probscap.core.shape import AffineKernel, GaussianKernel, ScalingKernel, multiscale_gaussian
from probscap.core.shape.kernels import ProductKernel
from probscap.errors import InputError


def _pts(n=30, seed=0):
    return np.random.default_rng(seed).normal(0, 30.0, (n, 3))


def test_gaussian_closed_form_and_scalismo_relation():
    x, y = _pts(5, 1), _pts(7, 2)
    k = GaussianKernel(12.0, 2.5)
    d2 = ((x[:, None] - y[None]) ** 2).sum(-1)
    want = 2.5**2 * np.exp(-d2 / (2 * 12.0**2))
    b = k.block(x, y)
    assert b.shape == (5, 7, 3, 3)
    assert np.allclose(b, want[:, :, None, None] * np.eye(3), rtol=1e-14, atol=0)
    # Scalismo's GaussianKernel3D(σ) = exp(-|x-y|²/σ²) is ours with length_scale σ/√2
    sigma = 20.0
    assert np.allclose(GaussianKernel(sigma / np.sqrt(2), 1.0).scalar(x, y), np.exp(-d2 / sigma**2), rtol=1e-13)


def test_matrix_is_interleaved_blocks():
    x = _pts(4)
    k = AffineKernel([0.1, 0.2, 0.3], np.zeros(3))
    M, b = k.matrix(x), k.block(x, x)
    assert M[3 * 2 + 1, 3 * 3 + 2] == b[2, 3, 1, 2]


def test_algebra_of_blocks():
    x, y = _pts(6, 3), _pts(5, 4)
    g = GaussianKernel(20.0, 2.0)
    s = ScalingKernel(0.05, [1.0, 2.0, 3.0])
    a = AffineKernel(0.02, np.zeros(3))
    assert np.allclose((g + s + a).block(x, y), g.block(x, y) + s.block(x, y) + a.block(x, y))
    assert np.allclose((g * a).block(x, y), g.block(x, y) * a.block(x, y))
    assert np.allclose((3.0 * s).block(x, y), 3.0 * s.block(x, y))
    assert (g + 2.0 * g).is_scalar and not (g + s).is_scalar
    assert len((g + s + a).terms()) == 3 and len((2.0 * (g + s)).terms()) == 2
    assert np.allclose((g + s).diagonal(x), np.einsum("iiab->iab", (g + s).block(x, x)))


def test_scaling_and_affine_are_the_covariances_of_their_random_maps():
    x, y = _pts(5, 5), _pts(6, 6)
    c = np.array([1.0, -2.0, 0.5])
    assert np.allclose(ScalingKernel(0.07, c).block(x, y), 0.07**2 * np.einsum("ia,jb->ijab", x - c, y - c))
    rng = np.random.default_rng(7)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    S = rng.uniform(0, 0.1, (3, 3))
    # u(x) = R A Rᵀ (x - c), A_ij ~ N(0, S_ij²): cov(u_a(x), u_b(y)) = Σ_ij R_ai R_bi S_ij² x'_j y'_j
    xl, yl = (x - c) @ R, (y - c) @ R
    want = np.einsum("ai,bi,ij,nj,mj->nmab", R, R, S**2, xl, yl)
    assert np.allclose(AffineKernel(S, c, axes=R).block(x, y), want, rtol=1e-12, atol=1e-15)


def test_combined_kernel_matrix_is_positive_semidefinite():
    mesh = ellipsoid(1)
    c = mesh.centroid()
    k = (
        multiscale_gaussian([(30.0, 2.0), (8.0, 0.5)])
        + ScalingKernel(0.06, c)
        + ProductKernel(GaussianKernel(40.0), AffineKernel(0.05, c))
    )
    M = k.matrix(mesh.vertices)
    assert np.allclose(M, M.T, atol=1e-12)
    ev = np.linalg.eigvalsh(M)
    assert ev.min() > -1e-10 * ev.max()


def test_bad_kernel_arguments():
    with pytest.raises(InputError, match="axes"):
        AffineKernel(0.1, np.zeros(3), axes=np.ones((3, 3)))
    with pytest.raises(InputError, match=">= 0"):
        AffineKernel(-0.1, np.zeros(3))
    with pytest.raises(InputError, match="sd"):
        ScalingKernel(-1.0, np.zeros(3))
    with pytest.raises(InputError, match="at least one"):
        multiscale_gaussian([])
    with pytest.raises(InputError, match="pair"):
        multiscale_gaussian([(1.0, 2.0, 3.0)])
    with pytest.raises(InputError, match="center"):
        ScalingKernel(0.1, [np.nan, 0, 0])


def test_windowed_kernel_is_the_window_times_the_field():
    from probscap.core.shape.kernels import WindowedKernel

    x, y = _pts(6, 5), _pts(8, 6)
    c = np.array([10.0, -5.0, 3.0])
    g = GaussianKernel(15.0, 2.0)
    k = WindowedKernel(g, c, 12.0)
    wx = np.exp(-np.sum((x - c) ** 2, axis=1) / (2 * 12.0**2))
    wy = np.exp(-np.sum((y - c) ** 2, axis=1) / (2 * 12.0**2))
    assert np.allclose(k.scalar(x, y), wx[:, None] * g.scalar(x, y) * wy[None, :], rtol=1e-13, atol=0)
    assert np.allclose(k.scalar_diagonal(x), 4.0 * wx**2, rtol=1e-13)
    assert k.window(c[None])[0] == 1.0 and k.window((c + [12.0, 0, 0])[None])[0] == pytest.approx(np.exp(-0.5))
    with pytest.raises(InputError, match="scalar kernel"):
        WindowedKernel(ScalingKernel(0.1, c), c, 5.0)
    with pytest.raises(InputError, match="radius"):
        WindowedKernel(g, c, 0.0)


@pytest.mark.parametrize("seed", range(5))
def test_windowed_kernels_are_positive_semidefinite_on_random_point_sets(seed):
    from probscap.core.shape.kernels import SumKernel, WindowedKernel

    rng = np.random.default_rng(seed)
    x = rng.normal(0, 40.0, (40, 3))
    windows = [
        WindowedKernel(
            GaussianKernel(rng.uniform(5, 30), rng.uniform(0.5, 3)), rng.normal(0, 30, 3), rng.uniform(5, 25)
        )
        for _ in range(4)
    ]
    k = SumKernel(windows) + GaussianKernel(20.0, 1.0)
    ev = np.linalg.eigvalsh(k.matrix(x))
    assert ev.min() > -1e-10 * ev.max()


def test_the_default_models_blocks_are_approximated_within_their_reports():
    """The regional (windowed) and model-error kernels of the default model, low-rank on the ellipsoid: the reported
    retained variance is a true fraction and the held-out error small."""
    from probscap.core.shape.kernels import SumKernel, WindowedKernel
    from probscap.core.shape.lowrank import low_rank

    mesh = ellipsoid(3)
    X = mesh.vertices
    k = SumKernel([WindowedKernel(GaussianKernel(12.0, 1.5), X[i], 15.0) for i in (0, 100, 300)])
    B, ev, rep = low_rank(k, X, retained_variance=0.99, n_inducing=400)
    K = k.matrix(X)
    approx = (B * ev) @ B.T
    assert np.linalg.eigvalsh(K - approx).min() > -1e-8 * np.abs(K).max()  # Nyström stays below K (Loewner order)
    assert rep.retained_variance == pytest.approx(np.trace(approx) / np.trace(K), rel=1e-10)
    assert rep.retained_variance >= 0.99 and np.linalg.norm(K - approx) / np.linalg.norm(K) < 0.05
