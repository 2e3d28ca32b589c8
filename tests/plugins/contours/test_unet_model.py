"""U-Net architecture, weights files and the unet plugin's compatibility checks."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import _contour_synthetic as synth  # noqa: E402

from probscap.core.geometry.view import View  # noqa: E402
from probscap.errors import InputError  # noqa: E402
from probscap.plugins import registry  # noqa: E402
from probscap.plugins.contours.unet.data import from_network, network_input, to_network  # noqa: E402
from probscap.plugins.contours.unet.model import (  # noqa: E402
    UNetSpec,
    build_unet,
    count_parameters,
    load_weights,
    predict_probability,
    save_weights,
)


def expected_parameters(depth, w):
    """Parameters of the U-Net from its definition (3x3 convs with bias, 2x2 transposed convs, 1x1 head)."""
    conv = lambda cin, cout, k: cin * cout * k * k + cout  # noqa: E731
    widths = [w * 2**i for i in range(depth + 1)]
    n, cin = 0, 1
    for c in widths[:-1]:
        n += conv(cin, c, 3) + conv(c, c, 3)
        cin = c
    n += conv(widths[-2], widths[-1], 3) + conv(widths[-1], widths[-1], 3)
    for i in reversed(range(depth)):
        n += conv(widths[i + 1], widths[i], 2) + conv(2 * widths[i], widths[i], 3) + conv(widths[i], widths[i], 3)
    return n + conv(widths[0], 1, 1)


@pytest.mark.parametrize("depth, width, size", [(1, 2, 16), (2, 4, 32), (3, 4, 64), (4, 2, 64), (4, 8, 128)])
def test_forward_shapes_and_parameter_count(depth, width, size):
    torch.manual_seed(0)
    model = build_unet(UNetSpec(depth=depth, base_width=width, input_size=size))
    out = model(torch.zeros(2, 1, size, size))
    assert out.shape == (2, 1, size, size)
    assert count_parameters(model) == expected_parameters(depth, width)
    prob = predict_probability(model, np.zeros((3, size, size), np.float32))
    assert prob.shape == (3, size, size) and prob.dtype == np.float32 and np.all((prob > 0) & (prob < 1))


def test_the_dissertation_network_size():
    # depth 4, 64 channels at the top: the classic 31 million parameter U-Net (counted, not built)
    assert expected_parameters(4, 64) == 31_030_593


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"input_size": 100}, "multiple of 2\\*\\*depth"),
        ({"depth": 0}, "positive integer"),
        ({"depth": 7, "input_size": 128}, "between 1 and 6"),
        ({"base_width": 2.5}, "positive integer"),
        ({"task": "classify"}, "task"),
    ],
)
def test_invalid_specs(kwargs, match):
    with pytest.raises(InputError, match=match):
        UNetSpec(**kwargs)


def test_to_and_from_network_round_trip_on_a_non_square_image():
    img = synth.render([synth.blob(0, center=(30, 20), radius=12)], (40, 64))
    x = to_network(img, 32)
    assert x.shape == (32, 32) and x.dtype == np.float32
    back = from_network(to_network(img, 64), img.shape)
    assert back.shape == img.shape and np.allclose(back, img, atol=1e-6)
    assert network_input(img * 1000 + 5, 32, cross_view=False).max() <= 1.0
    assert set(np.unique(network_input((img > 0.5) * 255.0, 64, cross_view=True))) <= {0.0, 1.0}


@pytest.fixture
def tiny_weights(tmp_path):
    torch.manual_seed(0)
    spec = UNetSpec(depth=2, base_width=4, input_size=32)
    model = build_unet(spec)
    path = tmp_path / "model.pt"
    save_weights(path, model, spec, metrics={"val_dice": 0.5})
    return path, spec, model


def test_weights_round_trip_and_half_precision(tiny_weights, tmp_path):
    path, spec, model = tiny_weights
    spec2, model2, meta = load_weights(path)
    assert spec2 == spec and meta["metrics"]["val_dice"] == 0.5
    x = torch.rand(1, 1, 32, 32)
    assert torch.equal(model(x), model2(x))
    half = tmp_path / "half.pt"
    save_weights(half, model, spec, half=True)
    _, model3, _ = load_weights(half)
    assert half.stat().st_size < 0.7 * path.stat().st_size
    assert torch.allclose(model(x), model3(x), atol=1e-2)


def test_bad_weights_files_raise_input_error(tiny_weights, tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_weights(tmp_path / "none.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="not a probscap U-Net weights file"):
        load_weights(junk)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(InputError, match="format tag"):
        load_weights(other)
    # parameters of one architecture declared as another
    path, spec, model = tiny_weights
    payload = torch.load(path, weights_only=True)
    payload["spec"]["base_width"] = 8
    lying = tmp_path / "lying.pt"
    torch.save(payload, lying)
    with pytest.raises(InputError, match="do not fit the U-Net it declares"):
        load_weights(lying)


def test_plugin_checks_the_expected_architecture_and_task(tiny_weights):
    path = str(tiny_weights[0])
    image = synth.render([synth.blob(0, center=(16, 16), radius=8)], (32, 32))
    for key, value in [("input_size", 256), ("depth", 4), ("base_width", 64)]:
        det = registry.select("contours", "unet", {"weights": path, key: value})
        with pytest.raises(InputError, match=f"{key} = {value} was asked for"):
            det.detect(image)
    with pytest.raises(InputError, match="trained for task 'segment'"):
        registry.select("contours", "unet", {"weights": path, "task": "cross_view"}).detect(image)
    ok = registry.select("contours", "unet", {"weights": path, "input_size": 32, "task": "segment"})
    prob = ok.probability(image)
    assert prob.shape == (32, 32) and prob.dtype == np.float32


def test_cross_view_plugin_outputs_the_target_view_shape(tmp_path):
    torch.manual_seed(0)
    spec = UNetSpec(depth=2, base_width=4, input_size=32, task="ap2lat")
    path = tmp_path / "ap2lat.pt"
    save_weights(path, build_unet(spec), spec)
    det = registry.select("contours", "unet", {"weights": str(path), "task": "cross_view"})
    ap_mask = synth.render([synth.blob(0, center=(24, 20), radius=10)], (40, 48)) > 0.5
    lat = View.from_angle(90.0, image_shape=(36, 30))
    assert det.probability(ap_mask, lat).shape == (36, 30)
    with pytest.raises(InputError, match="predict the LAT mask from the AP mask"):
        det.probability(ap_mask, View.from_angle(0.0, image_shape=(40, 48)))


def test_missing_cuda_is_a_clear_error(tiny_weights):
    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    det = registry.select("contours", "unet", {"weights": str(tiny_weights[0]), "device": "cuda"})
    with pytest.raises(InputError, match="no CUDA GPU"):
        det.detect(np.random.default_rng(0).random((32, 32)))


def test_local_contrast_channel_weights_detect_end_to_end(tmp_path):
    from probscap.plugins.contours.unet.data import local_contrast, with_channels
    from probscap.plugins.contours.unet.plugin import UNetContours

    spec = UNetSpec(depth=2, base_width=4, input_size=32, local_contrast=True)
    assert spec.channels == 2 and UNetSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(InputError, match="local_contrast"):
        UNetSpec(task="ap2lat", local_contrast=True)
    torch.manual_seed(0)
    model = build_unet(spec)
    save_weights(tmp_path / "lc.pt", model, spec)
    x = np.random.default_rng(0).random((3, 32, 32)).astype(np.float32)
    stacked = with_channels(x, spec)
    assert stacked.shape == (3, 2, 32, 32) and np.array_equal(stacked[:, 0], x)
    assert np.array_equal(with_channels(x, UNetSpec(depth=2, base_width=4, input_size=32)), x)
    assert predict_probability(model, stacked).shape == (3, 32, 32)
    c = UNetContours(weights=str(tmp_path / "lc.pt")).probability(np.random.default_rng(1).random((40, 40)))
    assert c.shape == (40, 40)
    # the local contrast of a step of 2 % of the range is at least 3/4 of that of a full step: 2 s + 0.005 against d,
    # with s about half the step at the edge
    step = np.zeros((64, 64), np.float32)
    step[:, 32:] = 1.0
    faint, strong = local_contrast(0.02 * step + 0.5)[:, 31:33] - 0.5, local_contrast(step)[:, 31:33] - 0.5
    assert np.all(np.abs(faint) >= 0.75 * np.abs(strong)) and np.all(np.sign(faint) == np.sign(strong))
    assert local_contrast(np.full((16, 16), 0.3)).max() == pytest.approx(0.5)


def test_flip_average_is_the_mean_of_the_image_and_its_mirror(tmp_path):
    from probscap.plugins.contours.unet.plugin import UNetContours

    torch.manual_seed(1)
    spec = UNetSpec(depth=2, base_width=4, input_size=32, local_contrast=True)
    save_weights(tmp_path / "w.pt", build_unet(spec), spec)
    img = np.random.default_rng(2).random((40, 48))
    plain = UNetContours(weights=str(tmp_path / "w.pt"), flip_average=False)
    both = UNetContours(weights=str(tmp_path / "w.pt"), flip_average=True)
    mirrored = plain.probability(img[:, ::-1])[:, ::-1]
    # the network input of the mirror image is the mirror of the input (padding, resizing, local contrast all symmetric)
    assert np.allclose(both.probability(img), 0.5 * (plain.probability(img) + mirrored), atol=1e-5)


def test_smooth_shading_is_a_quadratic_trend_within_one_percent_of_the_range():
    """A plane or a quadratic has no residual; a disc of 5 % of the range over 2 % of the pixels leaves 5 %."""
    from probscap.plugins.contours.unet.plugin import SMOOTH_SHADING_SHARE, smooth_shading

    v, u = np.mgrid[0:128, 0:160].astype(float)
    trend = 0.3 + 0.002 * u - 0.001 * v + 3e-5 * (u - 70) ** 2 + 1e-5 * u * v
    disc = ((u - 90) ** 2 + (v - 50) ** 2 <= 12**2).astype(float)  # 452 px of 20,480: 2.2 %
    span = np.ptp(trend)
    assert smooth_shading(0.3 + 0.002 * u + 0.001 * v) and smooth_shading(trend)
    assert SMOOTH_SHADING_SHARE == 0.01
    assert not smooth_shading(trend + 0.05 * span * disc)  # the disc's residual: about 0.05 of the range
    assert smooth_shading(trend + 0.002 * span * disc)  # an object fainter than 1 % counts as shading
    big = np.kron(trend + 0.05 * span * disc, np.ones((4, 4)))  # 512 x 640: subsampled, the same verdict
    assert not smooth_shading(big) and smooth_shading(np.kron(trend, np.ones((4, 4))))


def test_a_stored_error_model_is_what_the_contours_carry(tiny_weights, tmp_path):
    """store_error_model writes (SD, correlation) into the file; the detector's contours carry exactly those."""
    import warnings

    from probscap.plugins.contours.unet.model import store_error_model

    path, spec, model = tiny_weights
    before = path.read_bytes()
    em = store_error_model(path, 2.5, 10.0, measured_on="a test")
    assert em == {"sd_px": 2.5, "correlation_px": 10.0, "measured_on": "a test"}
    assert load_weights(path)[2]["error_model"] == em
    _, again, _ = load_weights(path)
    x = torch.rand(1, 1, 32, 32)
    assert torch.equal(model(x), again(x)) and path.read_bytes() != before  # parameters untouched, file rewritten
    det = registry.select("contours", "unet", {"weights": str(path)})
    image = synth.render([synth.blob(0, center=(16, 16), radius=8)], (32, 32))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c = det.detect(image)
    assert (c.error_sd_px, c.error_correlation_px) == (2.5, 10.0)
    assert not [w for w in caught if "stores no measured contour error" in str(w.message)]
    # save_weights takes one too, checked the same way
    other = tmp_path / "other.pt"
    save_weights(other, model, spec, error_model={"sd_px": 1.5, "correlation_px": 4})
    assert load_weights(other)[2]["error_model"]["sd_px"] == 1.5


@pytest.mark.parametrize("sd, corr", [(0.0, 10.0), (float("nan"), 10.0), (1.0, -1.0), (1.0, float("inf"))])
def test_an_error_model_that_is_not_a_positive_number_is_refused(tiny_weights, sd, corr):
    from probscap.plugins.contours.unet.model import store_error_model

    path = tiny_weights[0]
    before = path.read_bytes()
    with pytest.raises(InputError, match="must be finite and > 0 px"):
        store_error_model(path, sd, corr)
    assert path.read_bytes() == before


def test_own_weights_without_an_error_model_warn_once_and_get_the_shipped_numbers(tiny_weights):
    from probscap.errors import ProbscapWarning
    from probscap.plugins.contours.unet.plugin import UNetContours

    path = str(tiny_weights[0])
    det = registry.select("contours", "unet", {"weights": path})
    image = synth.render([synth.blob(0, center=(16, 16), radius=8)], (32, 32))
    with pytest.warns(ProbscapWarning, match="stores no measured contour error") as record:
        c = det.detect(image)
        det.detect(image)
    assert sum("stores no measured contour error" in str(w.message) for w in record) == 1
    assert (c.error_sd_px, c.error_correlation_px) == (UNetContours.error_sd_px, UNetContours.error_correlation_px)
