"""The contract every installed contour detector keeps (parametrised over the registry's names)."""

import warnings

import _contour_synthetic as synth
import numpy as np
import pytest

from probscap.core.contours import Contours
from probscap.core.geometry import polyline as _polyline
from probscap.core.geometry.view import View
from probscap.errors import ConfigError, InputError, NoContourWarning
from probscap.plugins import registry
from probscap.plugins.contours.base import ContourDetector
from probscap.workflows import config

NAMES = registry.names("contours")


@pytest.fixture(scope="module", params=NAMES)
def detector(request):
    return registry.select("contours", request.param)


def test_the_built_ins_are_installed():
    assert {"canny", "sobel", "unet"} <= set(NAMES)


def test_detect_returns_well_formed_contours(detector):
    poly = synth.blob(3, center=(64, 60), radius=36, amplitude=0.3)
    image = synth.render([poly], (128, 128))
    view = View.from_angle(0.0, image_shape=(128, 128))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoContourWarning)
        c = detector.detect(image, view)
    assert isinstance(detector, ContourDetector) and isinstance(c, Contours)
    assert c.mask.shape == (128, 128) and c.mask.dtype == bool
    assert c.method == detector.name
    assert (c.error_sd_px, c.error_correlation_px) == (detector.error_sd_px, detector.error_correlation_px)
    areas = c.areas
    assert np.all(areas > 0) and np.all(np.diff(areas) <= 0)  # positive orientation, largest first
    for p, n in zip(c.polylines, c.normals):
        assert p.dtype == np.float64 and p.shape[1] == 2 and len(p) >= 3
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
        assert np.all(p >= -0.5) and np.all(p <= 127.5)
        assert _polyline.signed_area(p) > 0


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((32, 32, 3)), "grayscale"),
        (np.zeros(32), "2-dimensional"),
        (np.zeros((32, 32), dtype=complex), "dtype"),
        (np.zeros((0, 0)), "at least"),
        (np.full((32, 32), 7.0), "constant"),
        (np.where(np.eye(32) > 0, np.inf, 0.0), "finite"),
    ],
)
def test_bad_images_raise_input_error(detector, image, match):
    with pytest.raises(InputError, match=match):
        detector.detect(image)


def test_image_must_fit_the_view(detector):
    if not detector.same_view:
        pytest.skip("cross-view detectors take the other view's mask")
    image = synth.render([synth.blob(0, center=(20, 20), radius=10)], (40, 40))
    with pytest.raises(InputError, match="image_shape"):
        detector.detect(image, View.from_angle(0.0, image_shape=(40, 48)))


def test_an_image_without_a_scapula_gives_empty_contours_and_a_warning(detector):
    v, u = np.mgrid[0:64, 0:64]
    ramp = 0.3 + 0.002 * u + 0.001 * v  # smooth shading, no object
    with pytest.warns(NoContourWarning, match="no bone contour found"):
        c = detector.detect(ramp)
    assert c.is_empty and c.mask.shape == (64, 64) and not c.mask.any()


def test_chosen_and_configured_by_name(detector):
    cfg = config.load_config({"contours": {"method": detector.name}})
    made = cfg.contours.create()
    assert type(made) is type(detector)
    with pytest.raises(ConfigError, match="no_such_key"):
        config.load_config({"contours": {"method": detector.name, "no_such_key": 1}})


def test_default_config_method_is_canny():
    assert config.load_config().contours.method == "canny"
