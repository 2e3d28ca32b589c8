"""The shipped U-Net ``segment`` weights on fresh scapulae of their scene family.

Two shapes drawn from the default model (seeds unseen in training: the data
sets used seeds 0 and 1 of ``probscap simulate``, whose shapes come from
``SeedSequence([seed, i])``; here the shapes come from ``default_rng(2026)``)
in the cluttered scene of ``examples/scene_segment_training.toml``
(anatomy, soft tissue, noise), in all six of its views: AP, LAT and the
turned AP (-12, +12 degrees) and LAT (75, 105 degrees). On the 60 test
samples of seed 8 (probscap/data/README.md) the per-image Dice was never
below 0.969 in the AP views and 0.909 in the lateral ones (means 0.985-0.989
and 0.967, SD at most 0.012); a per-image floor of 0.95 (AP views) and 0.90
(lateral) and a mean of 0.95 leave room for two new draws, and fail if the
weights, their loading or the pre- and post-processing are broken (a wrong
normalisation or flipped axes give Dice well under 0.9), or if a view is not
known (the weights shipped before, trained without the 75 and +12 degree
views, reached 0.45 at 75 degrees).
"""

from pathlib import Path

import numpy as np
import pytest

from probscap.workflows.config import scene_from_config

pytest.importorskip("torch")
pytest.importorskip("open3d")

from _renderers import renderer

from probscap.plugins import registry
from probscap.plugins.contours.unet.plugin import shipped_weights

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "scene_segment_training.toml"


def dice(a, b):
    return 2.0 * np.count_nonzero(a & b) / (np.count_nonzero(a) + np.count_nonzero(b))


def test_unet_without_weights_uses_the_shipped_file():
    assert shipped_weights().is_file(), "probscap/data/unet_segment.pt is missing from the installation"
    det = registry.select("contours", "unet")
    assert det.weights_path == shipped_weights()
    spec = det.spec
    assert (spec.task, spec.input_size) == ("segment", 192)  # fine-tuned at 192 px (probscap/data/README.md)
    # the file stores the error model measured for it, the same numbers the class falls back to
    from probscap.plugins.contours.unet.plugin import UNetContours

    assert det.metrics["error_model"]["sd_px"] == UNetContours.error_sd_px
    assert det.error_model() == (UNetContours.error_sd_px, UNetContours.error_correlation_px)


def test_shipped_weights_find_the_scapula_among_the_anatomy():
    import tomllib

    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config, scene_from_config

    table = tomllib.loads(EXAMPLE.read_text())
    assert {v["name"] for v in table["scene"]["views"]} == {"AP", "LAT", "APm12", "APp12", "LAT75", "LAT105"}
    cfg = load_config(table)
    model = load_model("scapula")
    scene = scene_from_config(cfg, model=model)
    det = registry.select("contours", "unet")
    rng = np.random.default_rng(2026)
    scores = []
    for _ in range(2):
        shape = model.instance(rng.standard_normal(model.rank))
        rendered = scene.with_mesh("scapula", shape).render(renderer("mesh"), rng=rng)
        for name, r in rendered.items():
            c = det.detect(r.image, r.view)
            scores.append(dice(c.mask, r.masks["scapula"]))
            assert scores[-1] >= (0.95 if name.startswith("AP") else 0.90), (name, scores)
    assert np.mean(scores) >= 0.95, scores


def test_shipped_weights_find_a_binary_silhouette_without_a_warning():
    """The weights also learned the dissertation's binary silhouettes (examples/scene_binary.toml).

    The reference scapula, AP and LAT, 207 x 207 px at 1 mm, pixel = 1 where the
    mesh's chord is positive. On 150 held-out binary pairs the per-image Dice
    was never below 0.991 (probscap/data/README.md); the weights of issue 6,
    which had not seen binary images, reached 0.08-0.50.
    """
    import warnings

    from probscap.core.geometry.view import View
    from probscap.core.shape.reference import reference_scapula

    mesh = reference_scapula()
    det = registry.select("contours", "unet")
    for angle in (0.0, 90.0):
        view = View.from_angle(angle, image_shape=(207, 207), isocenter=mesh.vertices.mean(axis=0))
        mask = registry.select("renderers", "mesh").render(mesh, view) > 0.0
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            c = det.detect(mask.astype(float), view)
        assert not [w for w in caught if "binary" in str(w.message)], [str(w.message) for w in caught]
        assert dice(c.mask, mask) >= 0.98, (view.name, dice(c.mask, mask))


def test_the_shipped_weights_of_each_task_are_found_by_name():
    from probscap.errors import InputError
    from probscap.plugins.contours.unet.plugin import SHIPPED

    for task, name in SHIPPED.items():
        assert shipped_weights(task).name == name
        assert registry.select("contours", "unet", {"task": task}).weights_path == shipped_weights(task)
    with pytest.raises(InputError, match="shipped tasks: segment, ap2lat, lat2ap"):
        shipped_weights("cross_view")


@pytest.mark.parametrize("task, source, target", [("ap2lat", "AP", "LAT"), ("lat2ap", "LAT", "AP")])
def test_shipped_cross_view_weights_predict_the_other_view(task, source, target):
    """The shipped ap2lat / lat2ap weights on two fresh binary pairs (examples/scene_binary.toml).

    On the 150 held-out binary pairs of probscap/data/README.md the per-image
    Dice was never below 0.924 (AP -> LAT) and 0.944 (LAT -> AP); a floor of
    0.90 leaves room for two new draws and fails if the source and target are
    swapped or the weights are broken (predicting the source mask itself
    gives Dice 0.59-0.67 there).
    """
    import tomllib

    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config

    cfg = load_config(tomllib.loads((EXAMPLE.parent / "scene_binary.toml").read_text()))
    model = load_model("scapula")
    scene = scene_from_config(cfg, model=model)
    det = registry.select("contours", "unet", {"task": task})
    assert det.weights_path == shipped_weights(task) and det.spec.task == task
    rng = np.random.default_rng(2027)
    for _ in range(2):
        shape = model.instance(rng.standard_normal(model.rank))
        rendered = scene.with_mesh("scapula", shape).render(renderer("mesh"), rng=rng)
        c = det.detect(rendered[source].masks["scapula"].astype(float), rendered[target].view)
        assert dice(c.mask, rendered[target].masks["scapula"]) >= 0.90
