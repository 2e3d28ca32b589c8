"""The Observations record: noise forms, validation, combination, and conditioning against dense references."""

import numpy as np
import pytest
from _shape_models import dense, mixed_model, obs_index

from probscap.core.observations import Observations
from probscap.errors import InputError


def random_spd(rng, k, scale=1.0):
    A = rng.normal(size=(k, 3, 3))
    return scale * (A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(3))


def test_covariance_round_trip_and_precision_is_its_inverse():
    rng = np.random.default_rng(0)
    C = random_spd(rng, 5)
    obs = Observations.from_covariance(
        np.arange(5), rng.normal(size=(5, 3)), C, kinds=("landmark",) * 5, labels=tuple("abcde")
    )
    assert np.allclose(obs.covariance, C, rtol=1e-12, atol=1e-12)
    assert np.allclose(obs.precision, np.linalg.inv(C), rtol=1e-10, atol=1e-12)
    assert not obs.ray_degenerate.any() and not obs.exact.any()
    assert obs.count() == {"landmark": 5}


def test_scalar_and_per_axis_sds():
    obs = Observations.from_covariance([0, 1], np.zeros((2, 3)), 2.0)
    assert np.allclose(obs.covariance, 4.0 * np.eye(3))
    obs = Observations.from_covariance([0, 1], np.zeros((2, 3)), [[1.0, 2.0, 3.0], [1.0, 1.0, 0.0]])
    assert np.allclose(np.diagonal(obs.covariance, axis1=1, axis2=2), [[1, 4, 9], [1, 1, 0]])
    assert obs.exact.tolist() == [False, True]


def test_singular_precision_has_infinite_variance_along_its_null_space():
    d = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    P = (np.eye(3) - np.outer(d, d)) / 0.25
    obs = Observations.from_precision([3], np.ones((1, 3)), P[None])
    assert obs.ray_degenerate.tolist() == [True]
    k = int(np.flatnonzero(np.isinf(obs.variances[0]))[0])
    assert abs(abs(obs.axes[0][:, k] @ d) - 1.0) < 1e-12  # the unobserved axis is the null direction
    assert np.allclose(np.sort(obs.variances[0])[:2], 0.25)
    assert np.allclose(obs.precision[0], P, atol=1e-12)
    with pytest.raises(InputError, match="precision, not a covariance"):
        _ = obs.covariance


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(targets=np.full((2, 3), np.nan)), "finite"),
        (dict(variances=-np.ones((2, 3))), ">= 0"),
        (dict(variances=np.full((2, 3), np.inf)), "constrains nothing"),
        (dict(axes=np.ones((2, 3, 3))), "orthonormal"),
        (dict(kinds=("rim",)), "one kind"),
        (dict(kinds=("rim", "guess")), "unknown observation kind"),
        (dict(point_ids=np.array([0.5, 1.0])), "vertex ids"),
        (dict(point_ids=np.array([-1, 1])), ">= 0"),
    ],
)
def test_invalid_observations_are_refused(kwargs, match):
    base = dict(
        point_ids=np.array([0, 1]),
        targets=np.zeros((2, 3)),
        axes=np.broadcast_to(np.eye(3), (2, 3, 3)),
        variances=np.ones((2, 3)),
    )
    base.update(kwargs)
    with pytest.raises(InputError, match=match):
        Observations(**base)


def test_concatenate_subset_and_pixels():
    a = Observations.from_covariance(
        [0, 1], np.zeros((2, 3)), 1.0, kinds=("landmark",) * 2, labels=("A", "B"), pixels={"AP": np.ones((2, 2))}
    )
    b = Observations.from_covariance(
        [5], np.ones((1, 3)), 2.0, kinds=("frontier",), labels=("f",), pixels={"LAT": np.zeros((1, 2))}
    )
    c = a + b
    assert len(c) == 3 and c.labels == ("A", "B", "f") and c.kinds == ("landmark", "landmark", "frontier")
    assert np.all(np.isnan(c.pixels["LAT"][:2])) and np.all(np.isnan(c.pixels["AP"][2]))
    s = c.subset(np.array([False, True, True]))
    assert s.point_ids.tolist() == [1, 5] and s.labels == ("B", "f")
    assert len(Observations.concatenate([])) == 0


def test_transformed_moves_targets_and_noise():
    rng = np.random.default_rng(1)
    C = random_spd(rng, 4)
    y = rng.normal(size=(4, 3))
    obs = Observations.from_covariance(np.arange(4), y, C)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    T = np.eye(4)
    T[:3, :3] = 2.0 * Q
    T[:3, 3] = [1, -2, 3]
    moved = obs.transformed(T)
    assert np.allclose(moved.targets, 2.0 * y @ Q.T + T[:3, 3])
    assert np.allclose(moved.covariance, 4.0 * Q @ C @ Q.T)


def test_condition_with_covariances_matches_the_posterior():
    model = mixed_model()
    rng = np.random.default_rng(2)
    ids = np.array([3, 50, 100, 150])
    y = model.mean[ids] + rng.normal(0, 2.0, (4, 3))
    C = random_spd(rng, 4, 0.5)
    post = Observations.from_covariance(ids, y, C).condition(model)
    ref = model.posterior(ids, y, C)
    assert np.allclose(post.mean, ref.mean, atol=1e-10)


def test_condition_mixing_exact_and_ray_observations_matches_a_dense_reference():
    """Exact landmarks and rank-2 (ray) observations together: sequential conditioning equals dense kriging."""
    model = mixed_model()
    rng = np.random.default_rng(3)
    exact_ids, ray_ids = np.array([10, 90]), np.array([20, 60, 120])
    y_exact = model.mean[exact_ids] + rng.normal(0, 1.0, (2, 3))
    y_ray = model.mean[ray_ids] + rng.normal(0, 1.0, (3, 3))
    d = rng.normal(size=(3, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = np.stack([(np.eye(3) - np.outer(v, v)) / 0.3 for v in d])
    obs = Observations.from_covariance(exact_ids, y_exact, 0.0) + Observations.from_precision(ray_ids, y_ray, P)
    post = obs.condition(model)
    # dense: exact first (zero noise), then the precision observations on that Gaussian
    mu, K = dense(model)
    o = obs_index(exact_ids)
    G = np.linalg.lstsq(K[np.ix_(o, o)], K[o, :], rcond=1e-12)[0].T
    mu1 = mu + G @ (y_exact.reshape(-1) - mu[o])
    K1 = K - G @ K[o, :]
    o2 = obs_index(ray_ids)
    Pb = np.zeros((9, 9))
    for k in range(3):
        Pb[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = P[k]
    G2 = K1[:, o2] @ Pb @ np.linalg.inv(K1[np.ix_(o2, o2)] @ Pb + np.eye(9))
    mu2 = mu1 + G2 @ (y_ray.reshape(-1) - mu1[o2])
    assert np.abs(post.mean.reshape(-1) - mu2).max() < 1e-6 * (1 + np.abs(mu2).max())
    assert np.allclose(post.mean[exact_ids], y_exact, atol=1e-6)


def test_condition_refuses_ids_beyond_the_model_and_empty_observations():
    model = mixed_model()
    with pytest.raises(InputError, match="has 162 vertices"):
        Observations.from_covariance([500], np.zeros((1, 3)), 1.0).condition(model)
    with pytest.raises(InputError, match="no observations"):
        Observations.empty().condition(model)


def test_mahalanobis_ignores_the_unobserved_direction():
    d = np.array([0.0, 1.0, 0.0])
    P = ((np.eye(3) - np.outer(d, d)) / 4.0)[None]
    obs = Observations.from_precision([0], np.zeros((1, 3)), P)
    assert np.allclose(obs.mahalanobis([[0.0, 100.0, 0.0]]), 0.0)
    assert np.allclose(obs.mahalanobis([[2.0, 100.0, 0.0]]), 1.0)
