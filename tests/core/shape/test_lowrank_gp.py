"""LowRankGP: instances, sampling, coefficients, logpdf, truncate, marginal, moves, variances, validation."""

import numpy as np
import pytest
from _shape_models import dense, ellipsoid, mixed_model, model_cov, rel
from scipy.spatial.transform import Rotation

from probscap.core.mesh import Mesh, write_mesh
from probscap.core.shape import LowRankGP, similarity_matrix
from probscap.errors import InputError


def test_instance_is_mean_plus_scaled_basis():
    m = mixed_model()
    a = np.random.default_rng(0).standard_normal(m.rank)
    want = m.mean.reshape(-1) + m.basis @ (np.sqrt(m.eigenvalues) * a)
    mesh = m.instance(a)
    assert isinstance(mesh, Mesh) and np.array_equal(mesh.faces, m.reference.faces)
    assert np.allclose(mesh.vertices.reshape(-1), want, rtol=0, atol=1e-12)
    many = m.instance_points(np.stack([a, -a]))
    assert many.shape == (2, m.n_vertices, 3) and np.allclose(many[0], mesh.vertices)
    assert np.array_equal(m.instance(np.zeros(m.rank)).vertices, m.mean)


def test_samples_have_the_model_covariance():
    m = mixed_model()
    rng = np.random.default_rng(1)
    A = m.sample_coefficients(rng, 4000)
    assert A.shape == (4000, m.rank)
    X = m.instance_points(A).reshape(4000, -1)
    emp = np.cov(X.T)
    _, C = dense(m)
    assert rel(emp, C) < 0.1  # Monte Carlo: relative Frobenius error ~ sqrt(2 r / n) ≈ 0.14 · (effective rank / r)
    assert m.sample(np.random.default_rng(5)).n_vertices == m.n_vertices
    assert np.array_equal(m.sample(7).vertices, m.sample(7).vertices)


def test_coefficients_inverts_instance_and_is_map_with_noise():
    m = mixed_model()
    a = np.random.default_rng(2).standard_normal(m.rank)
    assert np.abs(m.coefficients(m.instance(a)) - a).max() < 1e-10
    x = m.instance_points(a) + np.random.default_rng(3).normal(0, 1.0, m.mean.shape)
    W = m.scaled_basis
    want = np.linalg.solve(W.T @ W + 1.0 * np.eye(m.rank), W.T @ (x - m.mean).reshape(-1))
    assert np.abs(m.coefficients(x, noise_variance=1.0) - want).max() < 1e-10


def test_coefficients_of_a_mesh_file_with_another_vertex_count_names_the_file(tmp_path):
    m = mixed_model()
    path = tmp_path / "other.ply"
    write_mesh(ellipsoid(1), path)
    with pytest.raises(InputError, match="other.ply.*42 vertices but the model has 162"):
        m.coefficients(path)
    bad = tmp_path / "bad.stl"
    bad.write_text("this is not a mesh")
    with pytest.raises(InputError, match="bad.stl"):
        m.coefficients(bad)
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(InputError, match="nan.obj"):
        m.coefficients(nan)


def test_logpdf_is_standard_normal():
    m = mixed_model()
    a = np.random.default_rng(4).standard_normal((3, m.rank))
    from scipy.stats import norm

    assert np.allclose(m.logpdf(a), norm.logpdf(a).sum(axis=1), rtol=1e-13)
    assert isinstance(m.logpdf(a[0]), float)


def test_truncate_keeps_the_leading_components():
    m = mixed_model()
    t = m.truncate(10)
    assert (
        t.rank == 10 and np.array_equal(t.basis, m.basis[:, :10]) and np.array_equal(t.eigenvalues, m.eigenvalues[:10])
    )
    assert t.landmark_ids == m.landmark_ids
    with pytest.raises(InputError, match=r"\[1, 40\]"):
        m.truncate(41)


def test_marginal_has_the_same_distribution_on_its_vertices():
    m = mixed_model()
    ids = [0, 5, 40, 77]
    g = m.marginal(ids)
    assert g.n_vertices == 4 and g.reference.n_faces == 0 and g.rank <= 12
    _, C = dense(m)
    o = (3 * np.array(ids)[:, None] + np.arange(3)).reshape(-1)
    assert rel(model_cov(g), C[np.ix_(o, o)]) < 1e-12
    assert np.array_equal(g.mean, m.mean[ids])
    assert g.landmark_ids == {"A": 0, "B": 1, "C": 2}
    assert np.abs(g.basis.T @ g.basis - np.eye(g.rank)).max() < 1e-12


def test_vertex_covariance_and_std():
    m = mixed_model()
    _, C = dense(m)
    V = m.vertex_covariance()
    assert V.shape == (m.n_vertices, 3, 3)
    assert np.allclose(V[7], C[21:24, 21:24], rtol=1e-12)
    assert np.allclose(m.vertex_std(), np.sqrt(np.trace(V, axis1=1, axis2=2)), rtol=1e-12)
    assert np.allclose(m.vertex_std([7, 8]), m.vertex_std()[[7, 8]])


def test_transformed_moves_mean_reference_and_covariance():
    m = mixed_model()
    R = Rotation.random(random_state=0).as_matrix()
    T = similarity_matrix(R, [10.0, -5.0, 3.0], 1.2)
    t = m.transformed(T)
    assert np.allclose(t.mean, 1.2 * m.mean @ R.T + [10.0, -5.0, 3.0])
    assert np.allclose(t.reference.vertices, 1.2 * m.reference.vertices @ R.T + [10.0, -5.0, 3.0])
    Rb = np.kron(np.eye(m.n_vertices), R)
    assert rel(model_cov(t), 1.44 * Rb @ model_cov(m) @ Rb.T) < 1e-12
    a = np.random.default_rng(1).standard_normal(m.rank)  # coefficients keep their meaning
    assert np.allclose(t.instance_points(a), 1.2 * m.instance_points(a) @ R.T + [10.0, -5.0, 3.0])
    shear = np.eye(4)
    shear[0, 1] = 0.3
    with pytest.raises(InputError, match="shear"):
        m.transformed(shear)
    with pytest.raises(InputError, match="reflection"):
        m.transformed(np.diag([-1.0, 1.0, 1.0, 1.0]))


def test_aligned_fits_landmarks_to_targets():
    m = mixed_model()
    R = Rotation.random(random_state=2).as_matrix()
    targets = m.mean[[0, 5, 40]] @ R.T + 7.0
    moved, T = m.aligned(["A", "B", "C"], targets)
    assert np.abs(moved.mean[[0, 5, 40]] - targets).max() < 1e-10
    assert np.abs(T[:3, :3] - R).max() < 1e-12


def test_constructor_validation():
    m = mixed_model()
    with pytest.raises(InputError, match="orthonormal"):
        LowRankGP(m.reference, m.mean, 2.0 * m.basis, m.eigenvalues)
    with pytest.raises(InputError, match=">= 0"):
        LowRankGP(m.reference, m.mean, m.basis, -m.eigenvalues)
    with pytest.raises(InputError, match="vertex id"):
        LowRankGP(m.reference, m.mean, m.basis, m.eigenvalues, landmark_ids={"A": 10**6})
    with pytest.raises(InputError, match="mean"):
        LowRankGP(m.reference, m.mean[:-1], m.basis, m.eigenvalues)
    f = LowRankGP.from_factor(m.reference, m.mean, 2.0 * m.scaled_basis)
    assert rel(model_cov(f), 4.0 * model_cov(m)) < 1e-12


def test_without_pose_projects_out_rigid_motion():
    from probscap.core.shape.alignment import pose_basis

    m = mixed_model()
    p = m.without_pose()
    Q = pose_basis(m.mean)
    P = np.eye(3 * m.n_vertices) - Q @ Q.T
    assert rel(model_cov(p), P @ model_cov(m) @ P) < 1e-12
    assert np.abs(Q.T @ p.scaled_basis).max() < 1e-9 * np.abs(p.scaled_basis).max()
    assert p.rank <= m.rank and np.abs(p.basis.T @ p.basis - np.eye(p.rank)).max() < 1e-12
    s = m.without_pose(scale=True)
    assert s.total_variance() < p.total_variance()
