"""The parameter vector: rotations, poses about the centroid, rebasing, and the rest's Gaussian conditional."""

import numpy as np
import pytest
from _shape_models import mixed_model
from scipy.spatial.transform import Rotation

from probscap.core.inference.parameters import (
    Parameterization,
    RestConditional,
    pose_matrix,
    rotation_matrices,
    rotation_vectors,
)
from probscap.core.shape.alignment import apply_transform
from probscap.errors import InputError


def test_rotation_matrices_match_scipy_including_tiny_angles():
    rng = np.random.default_rng(0)
    w = np.vstack([rng.normal(0, 1.0, (20, 3)), rng.normal(0, 1e-6, (5, 3)), np.zeros((1, 3))])
    R = rotation_matrices(w)
    assert np.abs(R - Rotation.from_rotvec(w).as_matrix()).max() < 1e-12
    assert np.abs(rotation_vectors(R) - w).max() < 1e-9


def test_points_at_zero_pose_are_the_instance_and_pose_moves_about_the_centroid():
    model = mixed_model()
    p = Parameterization(model, k=5, scale=True)
    rng = np.random.default_rng(1)
    alpha = rng.standard_normal(5)
    theta = np.concatenate([np.zeros(7), alpha])
    full = np.concatenate([alpha, np.zeros(model.rank - 5)])  # the prior rest: conditional mean 0
    assert np.allclose(p.points(theta)[0], model.instance_points(full), atol=1e-12)
    pose = np.array([0.05, -0.02, 0.1, 1.0, -2.0, 0.5, 0.03])
    theta = np.concatenate([pose, alpha])
    T = pose_matrix(pose[:3], pose[3:6], pose[6], model.mean.mean(axis=0))
    assert np.allclose(p.points(theta)[0], apply_transform(T, model.instance_points(full)), atol=1e-10)
    assert np.allclose(p.pose_matrices(theta)[0], T, atol=1e-12)
    ids = np.array([3, 7, 100])
    assert np.allclose(p.points(theta, ids)[0], p.points(theta)[0][ids], atol=1e-12)


def test_rebased_keeps_positions_and_the_prior_centred_on_the_original_base():
    model = mixed_model()
    p = Parameterization(model, k=3, rotation_sd=0.1, translation_sd=5.0)
    a = np.array([0.04, -0.03, 0.02, 1.5, -1.0, 0.7, 0.3, -0.2, 0.5])
    q, theta0, T = p.rebased(a)
    assert np.allclose(theta0[:6], 0.0) and np.allclose(theta0[6:], a[6:])
    assert np.allclose(q.points(theta0)[0], p.points(a)[0], atol=1e-9)
    assert np.isclose(q.log_prior(theta0)[0], p.log_prior(a)[0], rtol=1e-10)
    # a further small pose on the new base composes with the first (rotation about the moved centroid)
    b = np.array([0.01, 0.02, -0.015, -0.3, 0.2, 0.1, 0.3, -0.2, 0.5])
    R = Rotation.from_rotvec(b[:3]) * Rotation.from_rotvec(a[:3])
    composed = np.concatenate([R.as_rotvec(), a[3:6] + b[3:6], a[6:]])
    assert np.allclose(q.points(b)[0], p.points(composed)[0], atol=1e-9)
    assert np.isclose(q.log_prior(b)[0], p.log_prior(composed)[0], rtol=1e-10)


def test_rest_conditional_matches_dense_gaussian_conditioning():
    rng = np.random.default_rng(2)
    r, k = 9, 3
    F = rng.standard_normal((r, r)) * 0.5
    m = rng.standard_normal(r)
    C = F @ F.T
    rest = RestConditional.from_gaussian(m, F, k)
    Cll, Crl, Crr = C[:k, :k], C[k:, :k], C[k:, k:]
    a = rng.standard_normal((4, k))
    want_mean = m[k:] + (Crl @ np.linalg.solve(Cll, (a - m[:k]).T)).T
    assert np.allclose(rest.mean(a), want_mean, atol=1e-10)
    assert np.allclose(rest.factor @ rest.factor.T, Crr - Crl @ np.linalg.solve(Cll, Crl.T), atol=1e-10)
    held = RestConditional.from_gaussian(m, F, k, mode="held")
    assert np.allclose(held.draw(a, rng.standard_normal((4, r - k))), m[k:])
    # a factor with fewer columns than the rank (a rank-deficient covariance) is padded
    rest2 = RestConditional.from_gaussian(m, F[:, :5], k)
    assert np.allclose(
        rest2.factor @ rest2.factor.T + rest2.gain @ (F[:k, :5] @ F[:k, :5].T) @ rest2.gain.T,
        (F[:, :5] @ F[:, :5].T)[k:, k:],
        atol=1e-9,
    )


def test_errors_name_what_to_change():
    model = mixed_model()
    with pytest.raises(InputError, match=r"k.*\[0, 40\]"):
        Parameterization(model, k=41)
    with pytest.raises(InputError, match="nothing to sample"):
        Parameterization(model, k=0, sample_pose=False)
    with pytest.raises(InputError, match="scale.*needs `sample_pose`"):
        Parameterization(model, k=2, sample_pose=False, scale=True)
    p = Parameterization(model, k=2)
    with pytest.raises(InputError, match=r"shape \(8,\) or \(W, 8\)"):
        p.points(np.zeros(5))
