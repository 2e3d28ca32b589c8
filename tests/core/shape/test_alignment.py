"""Kabsch/Umeyama against known transforms; degenerate point sets refused."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from probscap.core.shape import procrustes, rigid_align, similarity_matrix
from probscap.errors import DegenerateGeometryError, InputError


def _points(seed, k=10):
    return np.random.default_rng(seed).normal(0, 40.0, (k, 3))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("scale", [False, True])
def test_recovers_a_known_transform_exactly(seed, scale):
    X = _points(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.random.default_rng(seed + 100).normal(0, 100.0, 3)
    s = 1.37 if scale else 1.0
    Y = s * X @ R.T + t
    R2, t2, s2 = rigid_align(X, Y, scale=scale)
    assert np.abs(R2 - R).max() < 1e-12 and np.abs(t2 - t).max() < 1e-10 and s2 == pytest.approx(s, rel=1e-13)
    assert np.linalg.det(R2) == pytest.approx(1.0, abs=1e-12)


def test_noisy_points_give_the_least_squares_fit():
    rng = np.random.default_rng(0)
    X = _points(1, 50)
    R = Rotation.random(random_state=1).as_matrix()
    Y = X @ R.T + 5.0 + rng.normal(0, 0.5, X.shape)
    R2, t2, _ = rigid_align(X, Y)
    best = np.sum((X @ R2.T + t2 - Y) ** 2)
    for _ in range(20):  # no nearby rotation does better
        dR = Rotation.from_rotvec(rng.normal(0, 1e-3, 3)).as_matrix()
        Rk = dR @ R2
        tk = Y.mean(0) - Rk @ X.mean(0)
        assert np.sum((X @ Rk.T + tk - Y) ** 2) >= best


def test_weights_select_points():
    X = _points(2, 8)
    R = Rotation.random(random_state=2).as_matrix()
    Y = X @ R.T
    Y[-1] += 100.0  # an outlier with zero weight does not matter
    w = np.ones(8)
    w[-1] = 0.0
    R2, t2, _ = rigid_align(X, Y, weights=w)
    assert np.abs(R2 - R).max() < 1e-12 and np.abs(t2).max() < 1e-10


def test_a_mirror_image_is_fitted_by_a_rotation_not_a_reflection():
    X = _points(3)
    Y = X * [-1.0, 1.0, 1.0]
    R, _, _ = rigid_align(X, Y)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_coplanar_points_are_fine_collinear_points_are_degenerate():
    X = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [10, 10, 0.0]])
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    R2, _, _ = rigid_align(X, X @ R.T)
    assert np.abs(R2 - R).max() < 1e-12
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        rigid_align(line, line + 1.0)
    with pytest.raises(DegenerateGeometryError, match="at least 3"):
        rigid_align(X[:2], X[:2])
    with pytest.raises(InputError, match="target"):
        rigid_align(X, X[:3])


def test_procrustes_returns_moved_points_and_matrix():
    X = _points(4)
    T = similarity_matrix(Rotation.random(random_state=4).as_matrix(), [1.0, 2.0, 3.0], 0.8)
    Y = X @ T[:3, :3].T + T[:3, 3]
    moved, T2 = procrustes(X, Y, scale=True)
    assert np.abs(moved - Y).max() < 1e-10 and np.abs(T2 - T).max() < 1e-12


@pytest.mark.parametrize("scale", [False, True])
def test_gpa_of_shapes_related_by_known_similarities_is_exact(scale):
    """Copies of one shape under known similarities align onto each other to 1e-9 mm, with the known transforms."""
    from probscap.core.shape import generalized_procrustes

    base = _points(7, 40)
    rng = np.random.default_rng(3)
    Ts = []
    for i in range(6):
        R = Rotation.random(random_state=20 + i).as_matrix()
        Ts.append(similarity_matrix(R, rng.normal(0, 100.0, 3), rng.uniform(0.7, 1.4) if scale else 1.0))
    shapes = np.stack([base @ T[:3, :3].T + T[:3, 3] for T in Ts])
    aligned, mean, transforms = generalized_procrustes(shapes, scale=scale)
    assert np.abs(aligned - aligned[0]).max() < 1e-9 and np.abs(mean - aligned[0]).max() < 1e-9
    for T, A in zip(Ts, transforms):  # A_i T_i is the same similarity for every i: A_i T_i = A_0 T_0
        assert np.abs(A @ T - transforms[0] @ Ts[0]).max() < 1e-9 * 100
    if scale:  # the mean keeps the shapes' average centroid size
        sizes = np.sqrt(np.sum((shapes - shapes.mean(1, keepdims=True)) ** 2, axis=(1, 2)))
        assert np.sqrt(np.sum((mean - mean.mean(0)) ** 2)) == pytest.approx(sizes.mean(), rel=1e-12)


@pytest.mark.parametrize("scale", [False, True])
def test_icp_recovers_a_small_known_motion_of_the_same_points(scale):
    """Same points moved by 10 degrees (and 5 % in size): once every pair is right, Kabsch/Umeyama is exact."""
    from probscap.core.shape import icp

    X = _points(11, 300)
    R = Rotation.from_rotvec([0.1, -0.12, 0.08]).as_matrix()
    T_true = similarity_matrix(R, [3.0, -2.0, 1.0], 1.05 if scale else 1.0)
    Y = X @ T_true[:3, :3].T + T_true[:3, 3]
    T, rms = icp(X, Y, scale=scale, trim=1.0)
    assert np.abs(T - T_true).max() < 1e-8 and rms < 1e-8
