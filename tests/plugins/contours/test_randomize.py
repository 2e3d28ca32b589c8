"""Domain randomisation for the U-Net: each change is what it says, the target is never covered, the batch is seeded."""

import numpy as np
import pytest

from probscap.core.scene import effects as fx
from probscap.plugins.contours.unet.data import RandomizeParams, _clear_span, randomize_batch, randomize_line_integral

OFF = dict(
    p_slice_blur=0.0, p_fov_cut=0.0, p_occluders=0.0, p_collimation=0.0, scatter_fraction=(0.0, 0.0), blur_px=(0.0, 0.0)
)


def disc(size=64, r=12.0, c=(32.0, 30.0)):
    v, u = np.mgrid[0:size, 0:size]
    return (np.hypot(u - c[0], v - c[1]) <= r).astype(float)


def test_bone_density_scales_the_bones_share_exactly():
    rng = np.random.default_rng(0)
    soft, bone = 2.0 + 0.01 * np.arange(64)[None, :] * np.ones((64, 1)), 0.4 * disc()
    P = RandomizeParams(density=(0.3, 0.3), **OFF)
    x = randomize_line_integral(soft + bone, bone, True, False, disc(), rng, P)
    assert np.allclose(x, soft + 0.3 * bone)
    # without a bone component nothing changes
    assert np.allclose(randomize_line_integral(soft + bone, bone, False, False, disc(), rng, P), soft + bone)


def test_quantum_noise_has_the_variance_of_counting_statistics():
    # -ln(N / N0) of a Poisson count with mean N0 exp(-p): variance exp(p) / N0 (delta method), here 7.4e-4
    rng = np.random.default_rng(1)
    p0, n0 = 2.0, 1e4
    P = RandomizeParams(photons=(n0, n0), electronic_sd=0.0, **OFF)
    x = randomize_line_integral(
        np.full((128, 128), p0), np.zeros((128, 128)), False, True, np.zeros((128, 128)), rng, P
    )
    var = np.exp(p0) / n0
    # 16384 samples: the sample variance's relative SD is sqrt(2 / 16384) = 1.1 %; the delta method's bias ~ var: 0.1 %
    assert x.var() == pytest.approx(var, rel=0.05)
    assert x.mean() == pytest.approx(p0, abs=4 * np.sqrt(var / x.size) + var)


def test_scatter_adds_the_ohnesorge_estimate():
    rng = np.random.default_rng(2)
    p = 1.0 + disc()
    P = RandomizeParams(photons=(1e12, 1e12), scatter_sigma_px=(5.0, 5.0), **{**OFF, "scatter_fraction": (0.2, 0.2)})
    x = randomize_line_integral(p, np.zeros_like(p), False, True, disc(), rng, P)
    params = type("S", (), {"fraction": 0.2, "sigma_mm": 5.0})
    want = -np.log(fx.scatter(np.exp(-p), params, pixel_spacing=1.0))
    assert np.allclose(x, want, atol=1e-5)  # 1e12 photons: the noise is below 1e-5


def test_blades_and_cuts_stay_clear_of_the_target():
    rng = np.random.default_rng(3)
    for _ in range(200):
        size = 64
        m = np.zeros((size, size), dtype=bool)
        r0, c0 = rng.integers(0, 40, 2)
        m[r0 : r0 + rng.integers(1, 24), c0 : c0 + rng.integers(1, 24)] = True
        a, b, c, d, t = fx.collimation_window((size, size), m, rng, margin_px=4.0)
        rows, cols = np.nonzero(m.any(axis=1))[0], np.nonzero(m.any(axis=0))[0]
        assert (
            a <= max(0, rows[0] - 4)
            and b >= min(size, rows[-1] + 1 + 4)
            and c <= max(0, cols[0] - 4)
            and d >= min(size, cols[-1] + 1 + 4)
        )
        assert 0.03 <= t <= 0.3
        cut = _clear_span(cols[0], cols[-1], size, 4.0, rng)
        if cut is not None:
            side, k = cut
            assert (k <= cols[0] - 4) if side == "low" else (k >= cols[-1] + 4)


def test_a_collimator_leaves_the_target_untouched():
    rng = np.random.default_rng(4)
    p, t = 2.0 + disc(), disc()
    P = RandomizeParams(**{**OFF, "p_collimation": 1.0})
    for _ in range(20):
        x = randomize_line_integral(p, np.zeros_like(p), False, False, t, rng, P)
        near = np.zeros_like(t, dtype=bool)
        near[18 - 4 : 43 + 4, 20 - 4 : 45 + 4] = True  # the disc's box and the margin
        assert np.allclose(x[near], p[near])
        assert np.all(x >= p - 1e-12)  # elsewhere -ln(transmission) is added


def test_batches_are_inputs_in_the_unit_range_and_seeded():
    p = np.stack([2.0 + disc(), 1.5 + 0.5 * disc()])
    bone = np.stack([disc(), 0.5 * disc()])
    y = np.stack([disc(), disc()])
    a = randomize_batch(p, bone, np.array([True, False]), np.array([True, True]), y, np.random.default_rng(5))
    b = randomize_batch(p, bone, np.array([True, False]), np.array([True, True]), y, np.random.default_rng(5))
    assert a.dtype == np.float32 and a.shape == p.shape and np.array_equal(a, b)
    assert a.min() >= 0.0 and a.max() <= 1.0


def test_unknown_settings_are_refused():
    from probscap.errors import InputError

    with pytest.raises(InputError, match="unknown domain-randomisation setting"):
        RandomizeParams.from_dict({"densty": (0.1, 1.0)})
    assert RandomizeParams.from_dict({"density": [0.3, 1.2]}).density == (0.3, 1.2)
    with pytest.raises(InputError, match=r"must lie in \[0, 1\]: p_plain = 1.5"):
        RandomizeParams.from_dict({"p_plain": 1.5})


def test_plain_images_are_only_normalised_at_the_share_asked():
    from probscap.core.contours import normalize_image

    n = 400
    p = np.stack([2.0 + disc() + 0.01 * k for k in range(n)])
    bone, y = np.stack([disc()] * n), np.stack([disc()] * n)
    has, clean = np.ones(n, bool), np.ones(n, bool)
    out = randomize_batch(p, bone, has, clean, y, np.random.default_rng(3), RandomizeParams(p_plain=0.25))
    plain = np.array([np.allclose(out[i], normalize_image(p[i]), atol=1e-6) for i in range(n)])
    # the plain images are the normalised inputs; a randomised one (density, noise, window, gamma) never is
    # binomial(400, 0.25): SD 8.7; 5 SD either side
    assert abs(plain.sum() - 100) <= 44
    every = randomize_batch(
        p[:8], bone[:8], has[:8], clean[:8], y[:8], np.random.default_rng(4), RandomizeParams(p_plain=1)
    )
    assert all(np.allclose(every[i], normalize_image(p[i]), atol=1e-6) for i in range(8))
    # off (the default): none
    a = randomize_batch(p[:8], bone[:8], has[:8], clean[:8], y[:8], np.random.default_rng(4), RandomizeParams())
    assert not any(np.allclose(a[i], normalize_image(p[i]), atol=1e-6) for i in range(8))
