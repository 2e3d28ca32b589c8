"""Issue 16: units that travel (one case at 1 mm and at 0.18 mm object pixels), the rounds' pyramid, any bone model.

The radiography room of the issue: perspective AP and LAT, source-detector
1,100 mm, source-object 800 mm (magnification 1.375). In-model data: the
scapulae are sampled from the model that reconstructs them.
"""

import functools
import warnings

import numpy as np
import pytest

from probscap.core.mesh import surface_metrics
from probscap.errors import InputError
from probscap.workflows.config import load_config

SDD, SID = 1100.0, 800.0
FIELD_MM = 240.0  # at the object: the scapula with room to spare


def room_config(object_pixel_mm: float, **tables) -> dict:
    detector = object_pixel_mm * SDD / SID
    n = int(np.ceil(FIELD_MM / object_pixel_mm))
    views = [
        {
            "name": name,
            "angle_deg": angle,
            "kind": "perspective",
            "image_shape": [n, n],
            "pixel_spacing": detector,
            "source_to_isocenter": SID,
            "source_to_detector": SDD,
        }
        for name, angle in (("AP", 0.0), ("LAT", 90.0))
    ]
    return {"scene": {"effects": ["binary"], "views": views}, "reconstruct": {"measure_memory": False}, **tables}


@functools.cache
def scapula():
    from probscap.plugins.models import load_model

    return load_model("scapula")


@functools.cache
def rendered(object_pixel_mm: float, seed: int = 1):
    """(truth, images, views) of scapula ``seed`` in the room at ``object_pixel_mm`` (mesh renderer, binary)."""
    from probscap.core.scene import Scene
    from probscap.plugins import registry

    model = scapula()
    truth = model.sample(np.random.default_rng(seed))
    scene = Scene.from_settings(load_config(room_config(object_pixel_mm)).scene, model=model).with_mesh(
        "scapula", truth
    )
    out = scene.render(registry.select("renderers", "mesh"))
    return truth, {n: r.image for n, r in out.items()}, {n: r.view for n, r in out.items()}


def reconstructed(object_pixel_mm: float, **tables):
    from probscap.workflows.reconstruct import reconstruct

    truth, images, views = rendered(object_pixel_mm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = reconstruct(images, views, room_config(object_pixel_mm, **tables), model=scapula())
    return rec, surface_metrics(rec.mean_mesh, truth).average_surface_distance


@pytest.mark.slow
def test_the_same_case_at_1_mm_and_at_0_18_mm_object_pixels_gives_the_same_result():
    """Every size is in mm at the object, so the default config reconstructs both alike.

    The inputs differ by the contours' error at each pixel size: canny lies 0.17-0.18 px (mean) from the exact
    outline of a binary silhouette (docs/contours.md), about 0.2 mm at 1 mm pixels and 0.03 mm at 0.18 mm. A shape
    fitted to the contours moves no more than they do, so the two average surface distances agree within 0.2 mm.
    The mean silhouette misfits add the verdict raster's own error (a quarter pixel on average, at 0.5 and 0.18 mm:
    0.125 against 0.045 mm) to the contours' difference (0.2 against 0.03 mm): they agree within
    0.17 + 0.08 = 0.25 mm, so within 0.3 mm. With the former px parameters the 0.18 mm case searched only 2.2 mm
    for its contour and judged its silhouette to 0.27 mm (issue 16: 3 of 5 such cases unreliable).
    """
    coarse, asd_coarse = reconstructed(1.0)
    fine, asd_fine = reconstructed(0.18)
    assert coarse.reliable and fine.reliable, (coarse.diagnostics["reasons"], fine.diagnostics["reasons"])
    assert abs(asd_coarse - asd_fine) < 0.2, (asd_coarse, asd_fine)
    assert asd_fine < 1.0 and asd_coarse < 1.0
    for name in ("AP", "LAT"):
        a, b = coarse.diagnostics["silhouette_mm"][name], fine.diagnostics["silhouette_mm"][name]
        assert a["mm_per_px"] == pytest.approx(1.0, rel=1e-9) and b["mm_per_px"] == pytest.approx(0.18, rel=1e-9)
        assert abs(a["mean"] - b["mean"]) < 0.3, (name, a, b)


@pytest.mark.slow
def test_the_rounds_pyramid_bins_the_views_and_ends_at_full_resolution():
    """Rounds on the views binned to ~1 mm, then at 0.18 mm: the same observations in mm, so the same result.

    The two runs see the same contours (binned by whole factors, exactly) and differ only in where the mean's rim
    is rasterised to judge which rim vertices are outer (0.5 mm raster against 0.18 mm); their results agree to a
    fraction of the 0.2 mm by which the 1 mm and 0.18 mm inputs may differ.
    """
    flat, asd_flat = reconstructed(0.18, reconstruct={"measure_memory": False, "pyramid_mm": []})
    pyr, asd_pyr = reconstructed(0.18, reconstruct={"measure_memory": False, "pyramid_mm": [2.0, 1.0]})
    assert flat.reliable and pyr.reliable
    assert "pyramid" not in flat.diagnostics
    levels = pyr.diagnostics["pyramid"]
    # 0.18 mm: binned 11x (2.0 mm) and 5x (0.91 mm), then the full resolution
    assert [lv["binning"] for lv in levels] == [{"AP": 11, "LAT": 11}, {"AP": 5, "LAT": 5}, {"AP": 1, "LAT": 1}]
    assert all(lv["rounds"] >= 1 for lv in levels) and pyr.converged
    assert [h["level"] for h in pyr.diagnostics["history"]] == sorted(h["level"] for h in pyr.diagnostics["history"])
    assert abs(asd_flat - asd_pyr) < 0.1, (asd_flat, asd_pyr)


def test_views_without_a_shape_are_sized_to_the_model():
    from probscap.core.scene import Scene
    from probscap.core.scene.projection import shape_to_fit

    model = scapula()
    scene = Scene.from_settings(load_config(None).scene, model=model)
    assert [v.image_shape for v in scene.views] == [(207, 207), (207, 207)]  # the dissertation's, for the scapula
    big = model.transformed(np.diag([2.5, 2.5, 2.5, 1.0]))
    scene = Scene.from_settings(load_config(None).scene, model=big)
    for v in scene.views:
        assert min(v.image_shape) > 350  # the 2.5x bone's box is 367 to 441 mm
        # the box's corners project inside the detector with the 2 px margin
        assert shape_to_fit(v, scene.box) == v.image_shape
        from probscap.core.scene.projection import box_corners

        uv = v.project(box_corners(scene.box))
        assert uv.min() >= 0.0 and np.all(uv.max(axis=0) <= np.array(v.image_shape)[::-1] - 1.0)
    persp = load_config(
        {
            "scene": {
                "views": [
                    {
                        "name": "AP",
                        "kind": "perspective",
                        "pixel_spacing": 0.5,
                        "source_to_isocenter": SID,
                        "source_to_detector": SDD,
                    }
                ]
            }
        }
    )
    (v,) = Scene.from_settings(persp.scene, model=model).views
    assert v.image_shape == (int(np.ceil(207.0 / (0.5 * SID / SDD))),) * 2  # the 207 mm field at the isocentre


def test_a_bone_the_detector_crops_is_an_error_naming_the_view_and_the_edge(tmp_path):
    from probscap.core.scene.projection import check_not_cropped, cropped_edges
    from probscap.workflows.demo import run_demo

    mask = np.zeros((6, 5), dtype=bool)
    mask[2:4, 1:3] = True
    assert cropped_edges(mask) == []
    mask[5, 2] = mask[3, 0] = True
    assert cropped_edges(mask) == ["bottom (last row)", "left (column 0)"]
    with pytest.raises(
        InputError,
        match=r"the bone is cropped by the detector of view 'LAT' at its bottom \(last "
        r"row\) "
        r"and left \(column 0\) edges",
    ):
        check_not_cropped({"AP": np.zeros((4, 4), bool), "LAT": mask}, what="the bone")
    small = {"scene": {"views": [{"name": "AP", "image_shape": [100, 207]}, {"name": "LAT", "angle_deg": 90.0}]}}
    with pytest.raises(
        InputError,
        match=r"model 'scapula' is cropped by the detector of view 'AP' at its top \(row "
        r"0\) "
        r"and bottom \(last row\) edges.*leave that view's image_shape out",
    ):
        run_demo(tmp_path / "demo", config=small)


@pytest.mark.slow
def test_the_demo_works_for_a_large_bone(tmp_path, capsys):
    """The issue's femur: a 450 mm bone stopped the demo ("no scapula contour", a crop never reported).

    Here the reference scapula scaled 2.5x with a 10-mode PCA, as a statismo file: the views are sized to its box
    and the default pipeline reconstructs it (in-model data).
    """
    from probscap.cli import main
    from probscap.core.shape import write_statismo

    path = tmp_path / "large_bone.h5"
    write_statismo(scapula().truncate(10).transformed(np.diag([2.5, 2.5, 2.5, 1.0])), path)
    out = tmp_path / "demo"
    assert main(["demo", "--model", str(path), "--out", str(out)]) == 0
    import json

    report = json.loads((out / "report.json").read_text())
    assert report["reliable"], report["reasons"]
    assert all(min(v["image_shape"]) > 350 for v in report["views"].values())
    # the model's own SD is 2.5x the scapula's; the fit is as good relative to it
    assert report["errors_mm"]["surface"]["average_surface_distance"] < 0.5 * report["prior_std_mm"]["mean"]
    assert "the sampled bone" in capsys.readouterr().out
