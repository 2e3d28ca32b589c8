"""Nyström and pivoted Cholesky against dense eigendecompositions; rank, retained variance and the report."""

import numpy as np
import pytest
from _shape_models import ellipsoid, mixed_kernel, rel

from probscap.core.shape import AffineKernel, GaussianKernel, ScalingKernel, low_rank
from probscap.core.shape.kernels import ProductKernel
from probscap.core.shape.lowrank import add_factor, farthest_point_sampling
from probscap.errors import InputError


def _dense_top(kernel, X, r):
    ev, V = np.linalg.eigh(kernel.matrix(X))
    return ev[::-1][:r], V[:, ::-1][:, :r]


@pytest.mark.parametrize("method", ["nystrom", "pivoted_cholesky"])
def test_with_every_point_the_approximation_is_the_best_rank_r(method):
    """Nyström on all N points (or N pivots) reproduces K, so its top r are the exact eigenpairs."""
    X = ellipsoid(1).vertices  # 42 points
    k = mixed_kernel(ellipsoid(1))
    r = 32  # pivoted Cholesky takes rank + 10 = 42 = N pivots
    B, ev, rep = low_rank(k, X, rank=r, method=method, n_inducing=len(X))
    want, V = _dense_top(k, X, r)
    assert np.allclose(ev, want, rtol=1e-8)
    assert np.abs(B.T @ B - np.eye(r)).max() < 1e-12
    P = B @ B.T
    assert rel(P @ V[:, :20], V[:, :20]) < 1e-6  # leading eigenvectors span the same space (gaps are clear there)
    K = k.matrix(X)
    assert rep.retained_variance == pytest.approx(ev.sum() / np.trace(K), rel=1e-12)
    assert rep.n_heldout == 0 and rep.heldout_relative_error is None


def test_general_kernel_path_matches_dense():
    X = ellipsoid(1).vertices
    k = ProductKernel(GaussianKernel(40.0, 1.0), AffineKernel(0.05, X.mean(0)))  # neither scalar nor finite-rank
    B, ev, _ = low_rank(k, X, rank=12, n_inducing=len(X))
    assert np.allclose(ev, _dense_top(k, X, 12)[0], rtol=1e-8)


def test_finite_rank_kernels_are_exact():
    X = ellipsoid().vertices
    k = ScalingKernel(0.05, X.mean(0)) + AffineKernel([0.02, 0.03, 0.01], X.mean(0))
    B, ev, rep = low_rank(k, X, rank=3)  # the scaling lies in the span of the three stretches
    assert rep.method == "exact" and rep.n_inducing is None
    assert rel((B * ev) @ B.T, k.matrix(X)) < 1e-12
    assert rep.retained_variance == pytest.approx(1.0, rel=1e-12)


def test_nystrom_subsample_report_is_consistent_and_deterministic():
    mesh = ellipsoid()
    k = mixed_kernel(mesh)
    X = mesh.vertices
    B, ev, rep = low_rank(k, X, rank=40, n_inducing=80, n_heldout=50, rng=3)
    B2, ev2, rep2 = low_rank(k, X, rank=40, n_inducing=80, n_heldout=50, rng=3)
    assert np.array_equal(B, B2) and rep == rep2
    assert rep.n_inducing == 80 and rep.n_heldout == 50 and rep.rank == 40
    K = k.matrix(X)
    assert rep.total_variance == pytest.approx(np.trace(K), rel=1e-12)
    assert 0 < rep.retained_variance < 1 and rep.heldout_relative_error < 0.2
    # Nyström is below K in the Loewner order: K - K̃ is PSD
    assert np.linalg.eigvalsh(K - (B * ev) @ B.T).min() > -1e-8 * ev[0]


def test_retained_variance_picks_the_fewest_components():
    mesh = ellipsoid()
    k = GaussianKernel(30.0, 2.0)
    B, ev, rep = low_rank(k, mesh.vertices, retained_variance=0.95, n_inducing=mesh.n_vertices)
    total = rep.total_variance
    assert ev.sum() / total >= 0.95 and ev[:-1].sum() / total < 0.95
    _, ev_pc, rep_pc = low_rank(
        k, mesh.vertices, retained_variance=0.95, method="pivoted_cholesky", n_inducing=mesh.n_vertices
    )
    assert rep_pc.retained_variance >= 0.95
    with pytest.raises(InputError, match="not reachable"):
        low_rank(k, mesh.vertices, retained_variance=0.999999, n_inducing=10)


def test_bad_arguments():
    X = ellipsoid(1).vertices
    k = GaussianKernel(20.0)
    with pytest.raises(InputError, match="rank"):
        low_rank(k, X)
    with pytest.raises(InputError, match="method"):
        low_rank(k, X, rank=3, method="svd")
    with pytest.raises(InputError, match="Kernel"):
        low_rank("gaussian", X, rank=3)
    with pytest.raises(InputError, match="positive integer"):
        low_rank(k, X, rank=0)
    with pytest.raises(InputError, match="zero variance"):
        low_rank(GaussianKernel(20.0, 0.0), X, rank=3)


def test_farthest_point_sampling_spreads_points():
    X = ellipsoid().vertices
    ids = farthest_point_sampling(X, 40, start=0)
    assert len(set(ids.tolist())) == 40 and ids[0] == 0
    d = np.linalg.norm(X[:, None] - X[ids][None], axis=-1).min(axis=1)
    rand = np.random.default_rng(0).choice(len(X), 40, replace=False)
    d_rand = np.linalg.norm(X[:, None] - X[rand][None], axis=-1).min(axis=1)
    assert d.max() < d_rand.max()  # smaller covering radius than a random subset


def test_add_factor_is_exact():
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(60, 8)))
    d = np.sort(rng.uniform(1, 5, 8))[::-1]
    F = rng.normal(size=(60, 3))
    B, ev = add_factor(Q, d, F)
    assert rel((B * ev) @ B.T, (Q * d) @ Q.T + F @ F.T) < 1e-13
    assert np.abs(B.T @ B - np.eye(B.shape[1])).max() < 1e-13
    F_in = Q[:, :2] @ rng.normal(size=(2, 2))  # inside the span: no new columns
    B2, _ = add_factor(Q, d, F_in)
    assert B2.shape[1] == 8


def test_kernel_apply_equals_the_dense_product():
    from probscap.core.shape.lowrank import kernel_apply

    mesh = ellipsoid()
    k = mixed_kernel(mesh) + ProductKernel(GaussianKernel(40.0), AffineKernel(0.05, mesh.centroid()))
    V = np.random.default_rng(0).normal(size=(3 * mesh.n_vertices, 4))
    assert rel(kernel_apply(k, mesh.vertices, V, chunk=50), k.matrix(mesh.vertices) @ V) < 1e-13
