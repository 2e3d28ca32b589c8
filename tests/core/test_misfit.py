"""The model error the silhouettes show: distances both ways, and the kernel-weighted excess variance."""

import _reconstruction_cases as rc
import numpy as np
import pytest
from _scene_helpers import sphere_mesh

from probscap.core.contours import Contours
from probscap.core.misfit import local_misfit_variance, misfit_sd, silhouette_misfit
from probscap.errors import InputError


def test_the_local_variance_is_the_weighted_mean_of_the_excesses():
    X = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    P = np.array([[10.0, 0.0, 0.0], [0.0, 20.0, 0.0]])
    e = np.array([9.0, 0.0])
    L = 20.0
    w = np.exp(-0.5 * (np.array([10.0, 20.0]) / L) ** 2)
    got = local_misfit_variance(X, P, e, length_mm=L, prior_weight=1.0)
    # the zero-excess sample counts in the denominator; the far vertex (90 and 102 mm: beyond 4 l) keeps nothing
    assert got[0] == pytest.approx(9.0 * w[0] / (1.0 + w[0] + w[1]), rel=1e-12)
    assert got[1] == 0.0
    # without the pseudo-sample, samples all at the vertex give their plain mean
    same = local_misfit_variance(X[:1], np.zeros((3, 3)), [1.0, 4.0, 7.0], length_mm=L, prior_weight=0.0)
    assert same[0] == pytest.approx(4.0, rel=1e-12)
    assert np.all(local_misfit_variance(X, P, [0.0, 0.0], length_mm=L) == 0.0)
    with pytest.raises(InputError, match="excess"):
        local_misfit_variance(X, P, [-1.0, 0.0], length_mm=L)
    with pytest.raises(InputError, match="length_mm"):
        local_misfit_variance(X, P, e, length_mm=0.0)


def _sphere_case(radius_px: float):
    """A 30 mm sphere at the origin and, in each parallel view (1 mm pixels), a circular contour of ``radius_px``."""
    vs = rc.views()
    mesh = sphere_mesh((0.0, 0.0, 0.0), 30.0, subdivisions=4)
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    contours = {}
    for name, v in vs.items():
        c = v.project(np.zeros((1, 3)))[0]
        poly = c + radius_px * np.stack([np.cos(t), np.sin(t)], axis=1)
        contours[name] = Contours.from_polylines([poly], v.image_shape)
    return mesh, vs, contours


def test_silhouette_distances_both_ways_are_the_radial_offset():
    n_samples = {}
    for delta in (-4.0, 0.0, 4.0):
        mesh, vs, contours = _sphere_case(30.0 + delta)
        P, d = silhouette_misfit(mesh, vs, contours, spacing_mm=2.0)
        # rim vertices lie on the 30 mm circle up to the mesh's chords (< 0.1 mm) and the silhouette's 0.5 mm raster
        assert np.allclose(d, abs(delta), atol=0.5), (delta, d.min(), d.max())
        # every point is an outer rim vertex: on the sphere's great circles across the views' rays
        assert np.allclose(np.linalg.norm(P, axis=1), 30.0, atol=1e-9)
        n_samples[delta] = len(d)
    # a contour outside the silhouette: its rim vertices lie inside the detected mask and are left to the contour's
    # samples, 2 pi 34 / 2 = 107 per view
    assert n_samples[4.0] == pytest.approx(2 * 2 * np.pi * 34.0 / 2.0, abs=4)
    # a contour inside it: the rim vertices outside the mask count too
    assert n_samples[-4.0] > n_samples[4.0] + 100


def test_the_misfit_sd_is_the_excess_over_the_noise_near_the_rim_and_nothing_on_a_fit():
    mesh, vs, contours = _sphere_case(30.0)
    assert np.all(misfit_sd(mesh, vs, contours, noise_mm=1.0, length_mm=20.0) == 0.0)
    mesh, vs, contours = _sphere_case(34.0)
    sd = misfit_sd(mesh, vs, contours, noise_mm=1.0, length_mm=20.0, prior_weight=0.0)
    # every sample has d = 4 +- 0.5: the weighted mean of d² - 1 lies in [3.5² - 1, 4.5² - 1]
    assert np.all((sd >= np.sqrt(3.5**2 - 1)) & (sd <= np.sqrt(4.5**2 - 1)))
