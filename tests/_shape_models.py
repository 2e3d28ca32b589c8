"""Small meshes and models for the shape tests, built once per session, and dense references.

The dense references condition the full 3N-dimensional Gaussian directly
with numpy (``K = W Wᵀ``), independently of the coefficient-space code.
"""

import functools

import numpy as np

from probscap.core.mesh import Mesh
from probscap.core.shape import AffineKernel, GaussianKernel, LowRankGP, ScalingKernel, multiscale_gaussian


@functools.cache
def ellipsoid(subdivisions: int = 2) -> Mesh:
    """An ellipsoid (semi-axes 50, 30, 20 mm), 162 vertices at subdivision 2."""
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return Mesh(np.asarray(tm.vertices) * [50.0, 30.0, 20.0], np.asarray(tm.faces))


def mixed_kernel(mesh: Mesh):
    c = mesh.centroid()
    return (
        multiscale_gaussian([(40.0, 3.0), (15.0, 1.0)]) + ScalingKernel(0.06, c) + AffineKernel([0.03, 0.02, 0.01], c)
    )


@functools.cache
def mixed_model(rank: int = 40) -> LowRankGP:
    """Gaussian + scaling + stretch kernel on the ellipsoid: not isotropic, not axis-separable."""
    mesh = ellipsoid()
    return LowRankGP.from_kernel(
        mesh, mixed_kernel(mesh), rank=rank, n_inducing=120, landmark_ids={"A": 0, "B": 5, "C": 40}
    )


@functools.cache
def isotropic_model(rank: int = 45) -> LowRankGP:
    """A pure Gaussian kernel: covariance exactly K_s ⊗ I3."""
    mesh = ellipsoid()
    return LowRankGP.from_kernel(mesh, GaussianKernel(25.0, 3.0), rank=rank, n_inducing=120)


def dense(model: LowRankGP):
    """Mean (3N,) and covariance (3N, 3N) of the model, formed densely."""
    W = model.scaled_basis
    return model.mean.reshape(-1), W @ W.T


def obs_index(ids) -> np.ndarray:
    ids = np.asarray(ids)
    return (3 * ids[:, None] + np.arange(3)).reshape(-1)


def dense_posterior(model: LowRankGP, ids, targets, noise_cov):
    """Kriging with covariance noise: μ + K_xo (K_oo + Σ)⁻¹ (y - μ_o)."""
    mu, C = dense(model)
    o = obs_index(ids)
    S = C[np.ix_(o, o)] + noise_cov
    G = np.linalg.solve(S, C[o, :]).T
    return mu + G @ (np.asarray(targets).reshape(-1) - mu[o]), C - G @ C[o, :]


def dense_posterior_precision(model: LowRankGP, ids, targets, precision_blocks):
    """The same with a (possibly singular) noise precision P: μ + K_xo P (K_oo P + I)⁻¹ (y - μ_o)."""
    mu, C = dense(model)
    o = obs_index(ids)
    K = len(o) // 3
    P = np.zeros((3 * K, 3 * K))
    for k in range(K):
        P[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = precision_blocks[k]
    G = C[:, o] @ P @ np.linalg.inv(C[np.ix_(o, o)] @ P + np.eye(3 * K))
    return mu + G @ (np.asarray(targets).reshape(-1) - mu[o]), C - G @ C[o, :]


def model_cov(model: LowRankGP) -> np.ndarray:
    B = model.basis
    return (B * model.eigenvalues) @ B.T


def block_diag(blocks) -> np.ndarray:
    K = len(blocks)
    out = np.zeros((3 * K, 3 * K))
    for k, b in enumerate(blocks):
        out[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = b
    return out


def rel(a, b) -> float:
    """Relative error ‖a - b‖ / ‖b‖ (Frobenius)."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))
