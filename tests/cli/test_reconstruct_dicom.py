"""``probscap reconstruct`` from DICOM radiographs: views from their tags (nominal, reported), or a views file that
wins."""

import json

import _reconstruction_cases as rc
import numpy as np
import pytest
from _dicom_cases import geometry_tags, quantize, write_dicom

from probscap.cli import main
from probscap.core.geometry import save_views


@pytest.fixture(scope="module")
def dicoms(tmp_path_factory):
    d = tmp_path_factory.mktemp("dicom")
    model, truth, vs, images, _, _ = rc.case(2, "perspective")
    model.save(d / "model.h5")
    (d / "config.toml").write_text(
        f'[model]\nname = "{d / "model.h5"}"\n\n[reconstruct]\nmeasure_memory = '
        f'false\ninitial_pose = "silhouettes"  # the test model is symmetric: the pose search would call it '
        f'ambiguous\n'
    )
    # AP: MONOCHROME1, JPEG 2000, bone dark as stored; LAT: MONOCHROME2 with rescale and a calibrated PixelSpacing
    q = quantize(images["AP"] * 0.8 + 0.1)
    write_dicom(
        d / "ap.dcm",
        4095 - q,
        photometric="MONOCHROME1",
        syntax="jpeg2000",
        tags={**geometry_tags(vs["AP"], position="AP"), "ImageLaterality": "R"},
    )
    write_dicom(
        d / "lat.dcm",
        quantize(images["LAT"] * 0.8 + 0.1),
        slope=0.5,
        intercept=-100.0,
        tags=geometry_tags(vs["LAT"], position="RL", spacing="calibrated"),
    )
    save_views(d / "views.json", list(vs.values()))
    return d, vs


def _args(d, out, *extra):
    return [
        "reconstruct",
        "--config",
        str(d / "config.toml"),
        "--image",
        f"AP={d / 'ap.dcm'}",
        "--image",
        f"LAT={d / 'lat.dcm'}",
        "--out",
        str(out),
        "--quiet",
        *extra,
    ]


def test_views_from_the_tags_are_the_rendering_views_and_the_report_says_nominal(dicoms, tmp_path, capsys):
    d, vs = dicoms
    out = tmp_path / "out"
    assert main(_args(d, out)) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["reliable"]
    geo = report["inputs"]["geometry"]
    assert geo["source"].startswith("nominal")
    for name, view in vs.items():
        P = np.array(report["views"][name]["P"])
        np.testing.assert_allclose(P / np.linalg.norm(P), view.P / np.linalg.norm(view.P), atol=1e-9)
    assert geo["views"]["LAT"]["pixel_spacing_from"].startswith("PixelSpacing (0028,0030), calibrated at the patient")
    assert report["inputs"]["radiographs"]["AP"]["image_laterality"] == "R"
    assert report["inputs"]["radiographs"]["AP"]["inverted"] is True
    rows = {r["varied"]: r for r in geo["uncertainty"]["rows"]}
    assert rows["all"]["E"] > rows["source_to_detector_mm"]["E"] > 0
    md = (out / "report.md").read_text()
    assert (
        "## Geometry: nominal, from the DICOM tags" in md
        and "What the nominal geometry's uncertainty costs in 3D" in md
    )


def test_a_views_file_wins_over_the_tags(dicoms, tmp_path):
    d, vs = dicoms
    out = tmp_path / "out"
    assert main(_args(d, out, "--views", str(d / "views.json"))) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["inputs"]["views"] == str(d / "views.json")
    assert "Geometry: nominal" not in (out / "report.md").read_text()


def test_angle_with_views_and_plain_images_without_views_are_refused(dicoms, tmp_path, capsys):
    d, _ = dicoms
    assert main(_args(d, tmp_path / "a", "--views", str(d / "views.json"), "--angle", "LAT=75")) == 2
    assert "--angle sets the angle of a view built from DICOM tags" in capsys.readouterr().err
    np.save(tmp_path / "ap.npy", np.ones((128, 128)))
    argv = _args(d, tmp_path / "b")
    argv[argv.index(f"AP={d / 'ap.dcm'}")] = f"AP={tmp_path / 'ap.npy'}"
    assert main(argv) == 2
    assert "is not a DICOM file, so its view cannot come from DICOM tags" in capsys.readouterr().err
    assert main(_args(d, tmp_path / "c", "--angle", "LAT")) == 2
    assert "VIEW=DEGREES" in capsys.readouterr().err


def test_python_api_takes_radiographs(dicoms):
    import probscap

    d, vs = dicoms
    rads = {"AP": probscap.read_radiograph(d / "ap.dcm"), "LAT": probscap.read_radiograph(d / "lat.dcm")}
    views = probscap.nominal_views(rads)
    rec = probscap.reconstruct(rads, views, d / "config.toml")
    assert rec.reliable
    np.testing.assert_allclose(
        rec.views["AP"].P / np.linalg.norm(rec.views["AP"].P), vs["AP"].P / np.linalg.norm(vs["AP"].P), atol=1e-9
    )
