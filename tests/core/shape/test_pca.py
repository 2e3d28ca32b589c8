"""GPA + PCA recovers a known generating model from posed meshes in correspondence; augmentation."""

import numpy as np
import pytest
from _shape_models import ellipsoid, isotropic_model, model_cov, rel
from scipy.linalg import subspace_angles
from scipy.spatial.transform import Rotation

from probscap.core.mesh import Mesh, write_mesh
from probscap.core.shape import GaussianKernel, LowRankGP, pca_model
from probscap.errors import InputError

LAMBDA = np.array([16.0, 9.0, 4.0])  # mm²: shape SDs of 4, 3 and 2 mm on a 100 x 60 x 40 mm ellipsoid


def _pose_free_modes(mean: np.ndarray, modes: np.ndarray, *, scale: bool) -> np.ndarray:
    """Modes made orthogonal to translations, rotations (and scaling) of the mean."""
    N = len(mean)
    c = mean - mean.mean(0)
    tangent = [np.tile(e, N) for e in np.eye(3)] + [np.cross(e, c).reshape(-1) for e in np.eye(3)]
    if scale:
        tangent.append(c.reshape(-1))
    Q, _ = np.linalg.qr(np.stack(tangent, axis=1))
    P = modes - Q @ (Q.T @ modes)
    U, _ = np.linalg.qr(P)
    return U


def _generate(n, seed, *, scale):
    mesh = ellipsoid()
    modes = _pose_free_modes(mesh.vertices, isotropic_model().basis[:, :3], scale=scale)
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, 3)) * np.sqrt(LAMBDA)
    shapes = mesh.vertices + (a @ modes.T).reshape(n, -1, 3)
    posed = []
    for i, x in enumerate(shapes):
        R = Rotation.random(random_state=seed * 1000 + i).as_matrix()
        s = rng.uniform(0.9, 1.1) if scale else 1.0
        posed.append(s * x @ R.T + rng.normal(0, 50.0, 3))
    return mesh, modes, shapes, np.stack(posed)


def test_rigid_gpa_pca_recovers_the_generating_model():
    mesh, modes, shapes, posed = _generate(150, 1, scale=False)
    model = pca_model([Mesh(x, mesh.faces) for x in posed], align="rigid")
    # reference answer: PCA of the shapes before they were posed (the sample covariance of the generator)
    D = (shapes - shapes.mean(0)).reshape(len(shapes), -1) / np.sqrt(len(shapes) - 1)
    want = np.linalg.svd(D, compute_uv=False)[:3] ** 2
    # GPA removes pose exactly up to second order in (shape variation / size) ≈ (4 / 50)²: well under 2 %
    assert np.allclose(model.eigenvalues[:3], want, rtol=0.02)
    assert model.rank == 3 or model.eigenvalues[3] < 0.02 * model.eigenvalues[2]  # no pose left over
    assert np.max(subspace_angles(model.basis[:, :3], modes)) < 0.03
    assert np.abs(model.basis.T @ model.basis - np.eye(model.rank)).max() < 1e-12
    assert np.array_equal(model.reference.faces, mesh.faces)


def test_similarity_gpa_removes_size():
    mesh, modes, _, posed = _generate(120, 2, scale=True)
    model = pca_model(list(posed), align="similarity", rank=3)
    assert model.rank == 3
    assert np.max(subspace_angles(model.basis, modes)) < 0.05


def test_rank_and_retained_variance():
    _, _, _, posed = _generate(40, 3, scale=False)
    full = pca_model(list(posed), align="rigid")
    assert full.rank <= 39
    part = pca_model(list(posed), align="rigid", retained_variance=0.9)
    frac = np.cumsum(full.eigenvalues) / full.eigenvalues.sum()
    assert part.rank == int(np.searchsorted(frac, 0.9) + 1)
    with pytest.raises(InputError, match="at most"):
        pca_model(list(posed), align="rigid", rank=200)


def test_meshes_not_in_correspondence_are_refused(tmp_path):
    mesh = ellipsoid()
    other = ellipsoid(1)
    with pytest.raises(InputError, match="vertices"):
        pca_model([mesh, other])
    bad = Mesh(mesh.vertices, mesh.faces[:, ::-1])
    with pytest.raises(InputError, match="faces differ"):
        pca_model([mesh, bad])
    path = tmp_path / "small.ply"
    write_mesh(other, path)
    with pytest.raises(InputError, match="small.ply"):
        pca_model([mesh, path])
    with pytest.raises(InputError, match="at least 2"):
        pca_model([mesh])
    with pytest.raises(InputError, match="no variation"):
        pca_model([mesh, mesh])


def test_augmented_model_holds_the_sum_of_both_covariances():
    _, _, _, posed = _generate(30, 4, scale=False)
    pca = pca_model(list(posed), align="rigid")
    kernel = GaussianKernel(30.0, 1.0)
    aug = pca.augmented(kernel, rank=pca.rank + 40, n_inducing=162)
    k_only = LowRankGP.from_kernel(pca.reference, kernel, rank=pca.rank + 40, n_inducing=162)
    want = model_cov(pca) + model_cov(k_only)
    assert aug.rank == pca.rank + 40
    assert np.abs(aug.basis.T @ aug.basis - np.eye(aug.rank)).max() < 1e-10
    # truncation drops only the smallest eigenvalues of the sum
    ev = np.linalg.eigvalsh(want)[::-1]
    assert rel(model_cov(aug), want) < 1.01 * np.sqrt(np.sum(ev[aug.rank :] ** 2)) / np.linalg.norm(want) + 1e-12
