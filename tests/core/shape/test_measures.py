"""Compactness, generalisation and specificity against closed forms on shapes from a known linear model."""

import numpy as np
import pytest
from _shape_models import ellipsoid
from scipy.spatial.transform import Rotation

from probscap.core.shape import pca_model
from probscap.core.shape.alignment import pose_basis, similarity_matrix
from probscap.core.shape.measures import compactness, generalisation, specificity

SDS = np.array([4.0, 2.5, 1.5])  # mm RMS per vertex: three pose-free modes on the 100 x 60 x 40 mm ellipsoid


def _bones(n, seed=0, *, posed=True, noise=0.0):
    """n shapes mean + Σ a_k SD_k u_k (+ white noise), each under a random similarity."""
    mesh = ellipsoid()
    X0 = mesh.vertices
    rng = np.random.default_rng(seed)
    raw = rng.standard_normal((3 * len(X0), 3))
    Q = pose_basis(X0, scale=True)
    U, _ = np.linalg.qr(raw - Q @ (Q.T @ raw))
    a = rng.standard_normal((n, 3)) * SDS * np.sqrt(len(X0))
    shapes = X0 + (a @ U.T).reshape(n, -1, 3) + rng.normal(0, noise, (n, len(X0), 3))
    if posed:
        for i in range(n):
            T = similarity_matrix(
                Rotation.random(random_state=seed + i).as_matrix(), rng.normal(0, 30, 3), rng.uniform(0.9, 1.1)
            )
            shapes[i] = shapes[i] @ T[:3, :3].T + T[:3, 3]
    return shapes, mesh.faces


def test_compactness_is_the_cumulative_eigenvalue_sum():
    c = compactness(np.array([9.0, 4.0, 1.0]), n_shapes=8)
    assert c.modes.tolist() == [1, 2, 3]
    assert np.allclose(c.variance, [9, 13, 14]) and np.allclose(c.fraction, [9 / 14, 13 / 14, 1.0])
    assert np.allclose(c.standard_error, np.sqrt(2 / 8) * np.sqrt(np.cumsum([81.0, 16.0, 1.0])))


def test_training_bone_is_reproduced_within_the_rank_error():
    """Σ_i |x_i - x̂_i(r)|² = (n - 1) Σ_{m > r} λ_m for the aligned training shapes (least squares identity)."""
    shapes, faces = _bones(8, seed=1, noise=0.2)
    full = pca_model(list(shapes), align="rigid")
    from probscap.core.shape import generalized_procrustes

    aligned = generalized_procrustes(shapes, scale=False)[0]
    D = (aligned - full.mean).reshape(8, -1)
    for r in (1, 3, full.rank):
        B = full.basis[:, :r]
        resid = D - (D @ B) @ B.T
        assert np.sum(resid**2) == pytest.approx((8 - 1) * full.eigenvalues[r:].sum(), rel=1e-9, abs=1e-9)
    assert full.rank == 7 and np.abs(D - (D @ full.basis) @ full.basis.T).max() < 1e-9  # full rank: exact


def test_generalisation_is_exact_once_the_modes_are_spanned():
    """Unposed shapes of a three-mode model, no alignment: any 7 of them span the modes, so G(M >= 3) = 0."""
    shapes, faces = _bones(8, seed=2, posed=False)
    g = generalisation(shapes, faces, align=None, distance="vertex")
    assert g.modes.tolist() == list(range(1, 7)) and g.values.shape == (8, 6)
    assert g.mean[0] > 0.5 and g.mean[2:].max() < 1e-9


def test_generalisation_falls_with_modes():
    """Posed shapes, similarity alignment: nested least-squares subspaces, so each left-out error can only fall."""
    shapes, faces = _bones(8, seed=2, noise=0.1)
    g = generalisation(shapes, faces, align="similarity", distance="vertex")
    B = np.diff(g.values, axis=1)
    rms = np.sqrt(np.mean(g.values**2, axis=0))
    assert np.all(np.diff(rms) <= 1e-9) and g.mean[0] > 4 * g.mean[3]
    assert (B <= 1e-9).mean() > 0.9  # the mean distance (not the RMS) may rise rarely


def test_surface_generalisation_is_at_most_the_vertex_one():
    """Each vertex's distance to the other surface is at most its distance to the corresponding vertex."""
    shapes, faces = _bones(5, seed=3, noise=0.3)
    gs = generalisation(shapes, faces, align="rigid", distance="surface", modes=[1, 2])
    gv = generalisation(shapes, faces, align="rigid", distance="vertex", modes=[1, 2])
    assert np.all(gs.values <= gv.values + 1e-12) and np.all(gs.values > 0)


def test_specificity_of_an_exact_three_mode_model():
    """Instances of M modes of a noise-free model: each value is the distance to the nearest training shape."""
    shapes, faces = _bones(6, seed=4, posed=False)
    s = specificity(shapes, faces, align=None, n_samples=40, distance="vertex", rng=0)
    assert s.values.shape == (40, 3) and np.all(s.values > 0)  # exactly three modes of non-zero variance
    model = pca_model(list(shapes), align=None)  # the definition, for M = 2: nearest training shape of each instance
    alpha = np.random.default_rng(0).standard_normal((40, model.rank))[:, :2]
    inst = model.mean + (alpha @ model.scaled_basis[:, :2].T).reshape(40, -1, 3)
    want = [min(np.linalg.norm(x - y, axis=1).mean() for y in shapes) for x in inst]
    assert np.allclose(s.values[:, 1], want, rtol=1e-12)
    again = specificity(shapes, faces, align=None, n_samples=40, distance="vertex", rng=0)
    assert np.array_equal(s.values, again.values)  # fixed seed: reproducible


def test_measures_refuse_too_few_shapes():
    shapes, faces = _bones(2)
    with pytest.raises(Exception, match="at least 3 shapes"):
        generalisation(shapes, faces)
