"""``probscap calibration-report``."""

import json

from probscap.cli import main
from probscap.core.geometry import View, save_views


def _summary(text):
    """Rows of the summary table: (noise, set) -> E."""
    out = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 7 and cells[1].startswith(("control", "test")):
            out[(float(cells[0]), cells[1].split()[0])] = float(cells[5].split()[0])
    return out


def test_default_pair_prints_the_table_and_writes_files(tmp_path, capsys):
    assert main(["calibration-report", "--trials", "5", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    rows = _summary(text)
    assert rows[(0.0, "control")] < 0.01 and rows[(0.0, "test")] < 0.01
    assert (1.0, "test") in rows and rows[(1.0, "test")] > 0.1
    assert "Table 6.1" in text and "Table 6.2" in text
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["trials"] == 5 and data["noise_levels_px"] == [0.0, 0.5, 1.0, 2.0]
    assert (tmp_path / "report.md").read_text().startswith("# DLT calibration report")


def test_perspective_angles_box_and_options(capsys):
    args = ["calibration-report", "--kind", "perspective", "--angles", "0", "75", "--box", "150", "80", "120"]
    assert main(args + ["--noise", "0", "1", "--trials", "3", "--refine", "--brief", "--seed", "2"]) == 0
    text = capsys.readouterr().out
    assert "view75 (perspective, 75.0 deg)" in text and "150 x 80 x 120 mm box" in text
    assert "Table 6.1" not in text
    assert _summary(text)[(0.0, "control")] < 0.01


def test_views_file(tmp_path, capsys):
    path = save_views(tmp_path / "views.json", [View.from_angle(10, name="A"), View.from_angle(100, name="B")])
    assert main(["calibration-report", "--views", str(path), "--noise", "0", "--brief", "--fit", "parallel"]) == 0
    text = capsys.readouterr().out
    assert "A (parallel, 10.0 deg)" in text and "| A | parallel |" in text


def test_errors_print_one_line(tmp_path, capsys):
    assert main(["calibration-report", "--views", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("probscap: error:") and "no such views file" in err and err.count("\n") == 1
    assert main(["calibration-report", "--image-shape", "32", "32", "--noise", "0"]) == 2
    assert "outside the detector" in capsys.readouterr().err


def test_a_pixel_noise_beyond_the_detector_is_refused(capsys):
    assert main(["calibration-report", "--noise", "1e300", "--trials", "2"]) == 2
    assert "lists 1e+300 px, more than the 256 px across view 'AP'" in capsys.readouterr().err
