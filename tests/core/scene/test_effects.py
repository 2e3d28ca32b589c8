"""The effect functions against analytic results and statistics."""

import numpy as np
import pytest

from probscap.core.geometry.view import View
from probscap.core.scene import effects as fx
from probscap.core.scene.materials import MATERIALS, kvp_spectrum, mass_attenuation
from probscap.core.scene.settings import (
    BinaryParams,
    BlurParams,
    NoiseParams,
    PolyenergeticParams,
    ScatterParams,
    SoftTissueParams,
)


def test_elliptic_body_chords_are_exact():
    body = fx.EllipticBody(center=(10.0, -5.0), semi_axes=(150.0, 100.0), z_range=(-200.0, 100.0))
    ap = View.from_angle(0, image_shape=(5, 5), pixel_spacing=40.0, isocenter=(10.0, -5.0, 0.0))
    c = fx.soft_tissue_chords(ap, body)
    assert c[2, 2] == pytest.approx(200.0)  # through the axis: twice the AP semi-axis
    x = 40.0  # one pixel off the axis along x: 2 b sqrt(1 - (x/a)^2)
    assert c[2, 3] == pytest.approx(2 * 100.0 * np.sqrt(1 - (x / 150.0) ** 2))
    lat = View.from_angle(90, image_shape=(5, 5), pixel_spacing=40.0, isocenter=(10.0, -5.0, 0.0))
    assert fx.soft_tissue_chords(lat, body)[2, 2] == pytest.approx(300.0)
    # above the body's top: nothing; a vertical ray along z: the body's height
    assert (
        fx.soft_tissue_chords(View.from_angle(0, image_shape=(1, 1), isocenter=(10.0, -5.0, 150.0)), body)[0, 0] == 0.0
    )
    down = View.from_pose(
        np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]), image_shape=(1, 1), isocenter=(10.0, -5.0, 0.0)
    )
    assert fx.soft_tissue_chords(down, body)[0, 0] == pytest.approx(300.0)


def test_soft_tissue_body_from_the_skeleton_box():
    body = fx.soft_tissue_body(
        SoftTissueParams(margin_mm=10.0), rib_cage_bounds=np.array([[-100.0, -80, -200], [140, 60, 50]])
    )
    assert body.center == (20.0, -10.0) and body.semi_axes == (130.0, 80.0) and body.z_range == (-210.0, 60.0)


def test_monoenergetic_is_beer_lambert_and_polyenergetic_hardens():
    t = np.linspace(0.0, 300.0, 31)[None, :]  # mm of water
    paths = {"water": 1.0 * t}
    mono = fx.monoenergetic(paths, 60.0)
    assert np.allclose(mono, mass_attenuation("water", 60.0) / 10 * t)
    p = PolyenergeticParams(kvp=80.0, filtration_mm_al=2.5)
    poly = -np.log(fx.polyenergetic(paths, p))
    spec = kvp_spectrum(80.0, filtration_mm_al=2.5, bin_kev=p.bin_kev)
    # thin limit: the spectrum-weighted mean attenuation (d(-ln I)/dt at t = 0)
    mu_mean = np.sum(spec.weights * mass_attenuation("water", spec.energies_kev)) / 10
    thin = -np.log(fx.polyenergetic({"water": np.array([[1e-3]])}, p))[0, 0] / 1e-3
    assert thin == pytest.approx(mu_mean, rel=1e-4)
    # beam hardening: the effective attenuation falls with thickness
    eff = poly[0, 1:] / t[0, 1:]
    assert np.all(np.diff(eff) < 0) and eff[-1] < 0.85 * eff[0]


def test_scatter_adds_a_smooth_positive_signal():
    I = np.full((40, 40), 0.9)
    I[15:25, 15:25] = 0.1
    S = fx.scatter(I, ScatterParams(fraction=0.3, sigma_mm=5.0), pixel_spacing=1.0) - I
    assert np.all(S > 0)
    # uniform region far away: fraction * I * (-ln I)
    assert S[0, 0] == pytest.approx(0.3 * 0.9 * -np.log(0.9), rel=1e-3)
    assert fx.scatter(np.ones((5, 5)), ScatterParams(), pixel_spacing=1.0) == pytest.approx(np.ones((5, 5)))


def test_blur_keeps_the_mean_and_widens_an_edge():
    I = np.zeros((32, 64))
    I[:, 32:] = 1.0
    B = fx.blur(I, BlurParams(sigma_mm=2.0), pixel_spacing=0.5)
    assert B.mean() == pytest.approx(I.mean(), abs=1e-12)
    assert 0.0 < B[0, 30] < 0.5 < B[0, 33] < 1.0


def test_noise_has_poisson_statistics():
    I = np.full((200, 200), 0.25)
    n0 = 400.0
    noisy = fx.noise(I, NoiseParams(photons_per_pixel=n0, electronic_sd=0.0), np.random.default_rng(3))
    counts = noisy * n0
    assert counts.mean() == pytest.approx(100.0, rel=0.01)
    assert counts.var() == pytest.approx(100.0, rel=0.05)
    with_el = fx.noise(I, NoiseParams(photons_per_pixel=n0, electronic_sd=5.0), np.random.default_rng(3)) * n0
    assert with_el.var() == pytest.approx(125.0, rel=0.05)
    assert np.all(fx.noise(np.zeros((10, 10)), NoiseParams(photons_per_pixel=n0), 0) > 0)  # finite -ln


def test_binary_threshold():
    p = np.array([[0.0, 1e-9, 0.01, 2.0]])
    assert fx.binary(p, BinaryParams()).tolist() == [[0.0, 0.0, 1.0, 1.0]]
    assert fx.binary(p, BinaryParams(threshold=0.5)).tolist() == [[0.0, 0.0, 0.0, 1.0]]


def test_bone_contrast_falls_with_kvp():
    """High kVp flattens bone contrast (the dissertation's silhouettes), low kVp raises it."""
    paths = {"bone_cortical": np.array([[0.0, 1.92 * 10.0]]), "water": np.array([[200.0, 190.0]])}
    contrast = []
    for kvp in (50.0, 120.0):
        p = -np.log(fx.polyenergetic(paths, PolyenergeticParams(kvp=kvp)))
        contrast.append(p[0, 1] - p[0, 0])
    assert contrast[0] > 1.5 * contrast[1] > 0
    assert MATERIALS["bone"].mu(40.0) > MATERIALS["bone"].mu(100.0)
