"""calibration_report: the dissertation's Tables 6.1-6.4 for our scenes."""

import json
import sys

import numpy as np
import pytest

from probscap._util.atomic import write_json
from probscap.core.geometry import CalibrationFrame, View
from probscap.errors import DegenerateGeometryError, InputError
from probscap.workflows.studies.calibration_report import (
    calibration_report,
    default_scene,
    default_views,
    reconstruction_errors,
)


def test_reconstruction_errors_follow_equations_3_31_to_3_35():
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    est = np.array([[3.0, -4.0, 0.0], [1.0, 1.0, 2.0]])
    e = reconstruction_errors(truth, est)
    assert e["E_x"] == pytest.approx(1.5) and e["E_y"] == pytest.approx(2.0) and e["E_z"] == pytest.approx(0.5)
    assert e["E"] == pytest.approx((5.0 + 1.0) / 2)  # mean Euclidean error, not the norm of the means
    assert e["sd"] == pytest.approx(2.0)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_exact_projections_give_numerical_precision(kind):
    report = calibration_report(default_views(kind), noise_sd=[0.0], trials=1)
    for which in ("control", "test"):
        row = report.row(0.0, which)
        assert row["E"] < 0.01  # the bound
        assert row["E"] < 1e-9  # what exact geometry actually gives
    assert [c["kind"] for c in report.calibration] == [kind, kind]
    assert len(report.control_points) == 8 and len(report.control_table) == 8


def test_noise_rows_match_their_first_order_prediction():
    report = calibration_report(noise_sd=[0.0, 1.0], trials=150, rng=4)
    for which in ("control", "test"):
        row = report.row(1.0, which)
        assert row["trials"] == 150
        # errors average over points x trials; 10 % covers the Monte-Carlo spread of the mean
        assert row["E"] == pytest.approx(row["predicted_E"], rel=0.1)
        for a in "xyz":
            assert row[f"E_{a}"] == pytest.approx(row[f"predicted_E_{a}"], rel=0.15)
    assert report.row(1.0, "test")["E"] > report.row(1.0, "control")["E"]  # extrapolation from the frame costs


def test_report_is_reproducible_and_serialisable(tmp_path):
    a = calibration_report(noise_sd=[0.5], trials=5, rng=9)
    b = calibration_report(noise_sd=[0.5], trials=5, rng=9)
    assert a.rows == b.rows
    path = write_json(tmp_path / "r.json", a.to_dict())
    data = json.loads(path.read_text())
    assert data["rows"][0]["noise_px"] == 0.5 and data["trials"] == 5
    md = a.to_markdown()
    assert "| noise (px) | points | E_x (mm)" in md and "Table 6.2" in md


def test_three_views_and_a_lattice_frame():
    views = [View.from_angle(a, kind="perspective", pixel_spacing=1.2) for a in (0, 60, 120)]
    frame = CalibrationFrame.lattice([-80, -40, -60], [80, 40, 60])
    test = np.array([[0.0, 0.0, 0.0], [50.0, -20.0, 30.0]])
    report = calibration_report(views, frame=frame, test_points=test, noise_sd=[0.0, 1.0], trials=10, rng=1)
    assert report.row(0.0, "test")["E"] < 1e-9
    assert report.row(1.0, "control")["n_points"] == 27
    assert report.source == "lattice"


def test_fallback_scene_without_the_reference_scapula(monkeypatch):
    monkeypatch.setitem(sys.modules, "probscap.core.shape.reference", None)  # import fails
    frame, test, labels, source = default_scene(0)
    np.testing.assert_allclose(frame.upper - frame.lower, [207.0, 89.0, 135.0])
    assert labels == ["T1", "T2", "T3", "T4", "T5", "T6"] and "207 x 89 x 135" in source
    assert np.all((test >= frame.lower) & (test <= frame.upper))


def test_frame_outside_the_detector_is_an_error():
    small = [View.from_angle(0, image_shape=(64, 64)), View.from_angle(90, image_shape=(64, 64))]
    with pytest.raises(DegenerateGeometryError, match="outside the detector of view 'AP'.*enlarge `image_shape`"):
        calibration_report(small, frame=CalibrationFrame.centred_box(), test_points=np.zeros((1, 3)), noise_sd=[0.0])


def test_bad_arguments():
    with pytest.raises(DegenerateGeometryError, match="at least 2 views"):
        calibration_report([View.from_angle(0)])
    with pytest.raises(InputError, match="trials"):
        calibration_report(trials=0)
    with pytest.raises(InputError, match="noise_sd"):
        calibration_report(noise_sd=[-1.0])
    with pytest.raises(InputError, match="no row"):
        calibration_report(noise_sd=[0.0]).row(3.0)
