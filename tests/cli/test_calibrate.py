"""``probscap calibrate``: DICOM images of a bead phantom -> views.json with residuals, pictures and the report."""

import json

import _phantom_cases
import numpy as np
from _dicom_cases import geometry_tags, quantize, write_dicom

from probscap.cli import main
from probscap.core.geometry import load_views


def test_calibrate_from_dicom_images_of_the_cylinder(tmp_path, capsys):
    cyl, world, views, images, _ = _phantom_cases.rendered()
    for name, position, kw in (("AP", "AP", {"photometric": "MONOCHROME1"}), ("LAT", "RL", {"syntax": "jpeg2000"})):
        q = quantize(images[name], bits=16)
        tags = geometry_tags(views[name], position=position)
        tags["DistanceSourceToPatient"] = "950"  # the header's distance is the table's, not the phantom's
        write_dicom(
            tmp_path / f"{name}.dcm", 65535 - q if kw.get("photometric") else q, bits_stored=16, tags=tags, **kw
        )
    argv = [
        "calibrate",
        "--image",
        f"AP={tmp_path / 'AP.dcm'}",
        "--image",
        f"LAT={tmp_path / 'LAT.dcm'}",
        "--phantom",
        "cylinder",
        "--out",
        str(tmp_path / "cal" / "views.json"),
        "--trials",
        "10",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "AP: " in out and "of 60 beads matched" in out and "wrote" in out
    calibrated = {v.name: v for v in load_views(tmp_path / "cal" / "views.json")}
    for name, view in views.items():
        err = np.linalg.norm(calibrated[name].project(cyl.points) - view.project(world.points), axis=1)
        assert np.sqrt(np.mean(err**2)) < 0.05
    for f in ("views_markers_AP.png", "views_markers_LAT.png", "views_report.md", "views_report.json"):
        assert (tmp_path / "cal" / f).is_file()
    report = json.loads((tmp_path / "cal" / "views_report.json").read_text())
    assert report["report"]["rows"] and report["views"]["AP"]["n_matched"] >= 50


def test_plain_images_need_a_guess(tmp_path, capsys):
    np.save(tmp_path / "ap.npy", np.ones((64, 64)))
    argv = ["calibrate", "--image", f"AP={tmp_path / 'ap.npy'}", "--phantom", "box", "--out", str(tmp_path / "v.json")]
    assert main(argv) == 2
    assert "is not DICOM, so its rough geometry is unknown: give --guess FILE" in capsys.readouterr().err
    assert main([*argv, "--angle", "LAT=90"]) == 2
    assert "there is no --image LAT=FILE" in capsys.readouterr().err
