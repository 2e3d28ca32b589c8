"""Resolution pyramids: binning factors for a pixel size at the object, binned images, masks and contours."""

import numpy as np
import pytest

from probscap.core.contours import Contours
from probscap.core.geometry.pyramid import bin_image, binning_factor, pyramid_factors
from probscap.errors import InputError


def test_the_binning_factor_keeps_the_level_at_or_below_its_pixel_size():
    assert binning_factor(1.0, 1.0) == 1  # the default scene's 1 mm pixels are not binned for a 1 mm level
    assert binning_factor(0.25 * 800 / 1100, 1.0) == 5  # 0.18 mm -> 0.91 mm
    assert binning_factor(0.15 * 800 / 1100, 0.5) == 4  # 0.109 mm -> 0.436 mm
    assert binning_factor(0.2, 1.0) == 5 and binning_factor(0.3, 0.0) == 1 and binning_factor(2.0, 1.0) == 1
    assert pyramid_factors(0.109, [1.0, 2.0, 0.05]) == [18, 9]  # coarsest first; finer than the image: dropped
    assert pyramid_factors(1.0, [1.0, 0.5]) == []
    with pytest.raises(InputError, match="mm_per_px"):
        binning_factor(0.0, 1.0)


@pytest.mark.parametrize("shape", [(12, 9), (13, 10), (1, 5)])
def test_a_binned_image_is_the_mean_of_each_block_with_the_last_row_and_column_repeated(shape):
    rng = np.random.default_rng(0)
    img = rng.normal(size=shape)
    f = 3
    out = bin_image(img, f)
    padded = np.pad(img, ((0, -shape[0] % f), (0, -shape[1] % f)), mode="edge")
    expected = np.array(
        [
            [padded[r * f : (r + 1) * f, c * f : (c + 1) * f].mean() for c in range(out.shape[1])]
            for r in range(out.shape[0])
        ]
    )
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-14)
    mask = img > 0
    np.testing.assert_array_equal(
        bin_image(mask, f),
        np.array(
            [
                [
                    np.pad(mask, ((0, -shape[0] % f), (0, -shape[1] % f)), mode="edge")[
                        r * f : (r + 1) * f, c * f : (c + 1) * f
                    ].mean()
                    for c in range(out.shape[1])
                ]
                for r in range(out.shape[0])
            ]
        ),
    )
    np.testing.assert_array_equal(bin_image(img, 1), img)


def test_binned_contours_are_the_same_outline_in_coarse_pixels():
    theta = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    poly = np.column_stack([60.0 + 30 * np.cos(theta), 50.0 + 20 * np.sin(theta)])
    c = Contours.from_polylines([poly], (100, 120)).with_error_model(0.4, 6.0)
    b = c.binned(4)
    np.testing.assert_allclose(b.outer, (c.outer - 1.5) / 4, atol=1e-12)
    np.testing.assert_array_equal(b.normals[0], c.normals[0])
    assert b.image_shape == (25, 30) and (b.error_sd_px, b.error_correlation_px) == (0.1, 1.5)
    # the binned mask is each block's majority: its area is the outline's, in coarse pixels
    assert abs(b.mask.sum() - np.pi * 30 * 20 / 16) < 0.05 * np.pi * 30 * 20 / 16
    assert c.binned(1) is c
