"""Nominal views from DICOM geometry tags: recovered to 1e-6 of the views that made the images, and the errors that
name the tag."""

import numpy as np
import pytest
from _dicom_cases import geometry_tags, quantize, write_dicom

from probscap.core.geometry import View
from probscap.errors import InputError
from probscap.workflows.inputs import nominal_geometry_cost, nominal_view, nominal_views, read_radiograph

SHAPE = (60, 80)
POINTS = np.random.default_rng(3).uniform(-80, 80, (50, 3))


def _image():
    img = np.random.default_rng(0).uniform(0.1, 1.0, SHAPE)
    return quantize(img)


def _radiograph(tmp_path, name, tags, **kw):
    return read_radiograph(write_dicom(tmp_path / f"{name}.dcm", _image(), tags=tags, **kw))


def _mirrored(view: View) -> np.ndarray:
    """P of ``view`` with its columns reversed (a detector read out mirrored)."""
    cols = view.image_shape[1]
    return np.array([[-1.0, 0.0, cols - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ view.P


def assert_same_projection(P_got, P_want):
    """Equal up to scale (the sign kept: points in front stay in front), and the same pixels to 1e-6."""
    a, b = P_got / np.linalg.norm(P_got), P_want / np.linalg.norm(P_want)
    np.testing.assert_allclose(a, b, atol=1e-9)
    h1 = POINTS @ P_got[:, :3].T + P_got[:, 3]
    h2 = POINTS @ P_want[:, :3].T + P_want[:, 3]
    np.testing.assert_allclose(h1[:, :2] / h1[:, 2:], h2[:, :2] / h2[:, 2:], atol=1e-6)


def _view(angle, **kw):
    kw = {
        "kind": "perspective",
        "image_shape": SHAPE,
        "pixel_spacing": 0.5,
        "source_to_isocenter": 1100.0,
        "source_to_detector": 1500.0,
        **kw,
    }
    return View.from_angle(angle, **kw)


@pytest.mark.parametrize("spacing", ["imager", "calibrated", "plain"])
def test_ap_and_rl_lateral_are_the_rendering_views(tmp_path, spacing):
    truth = {"AP": _view(0, name="AP"), "LAT": _view(90, name="LAT")}
    rads = {
        name: _radiograph(tmp_path, name, geometry_tags(v, position={"AP": "AP", "LAT": "RL"}[name], spacing=spacing))
        for name, v in truth.items()
    }
    views = nominal_views(rads)
    for name, v in truth.items():
        assert_same_projection(views[name].P, v.P)
        assert views[name].kind == "perspective" and views[name].image_shape == SHAPE
        n = views[name].meta["nominal"]
        assert n["nominal"] is True and n["source_to_isocenter_from"] == "DistanceSourceToPatient (0018,1111)"
        assert ("ImagerPixelSpacing" if spacing == "imager" else "PixelSpacing") in n["pixel_spacing_from"]
    assert views["LAT"].meta["nominal"]["orientation_from"].startswith("PatientOrientation (0020,0020) P\\F")


def test_magnification_factor_stands_in_for_the_source_to_patient_distance(tmp_path):
    truth = _view(0, name="AP")
    tags = geometry_tags(truth, position="AP")
    tags.update({"DistanceSourceToPatient": None, "EstimatedRadiographicMagnificationFactor": f"{1500 / 1100:.15g}"})
    v = nominal_view(_radiograph(tmp_path, "AP", tags), "AP")
    assert_same_projection(v.P, truth.P)
    assert "EstimatedRadiographicMagnificationFactor (0018,1114)" in v.meta["nominal"]["source_to_isocenter_from"]


def test_pa_and_left_lateral_in_display_orientation_are_mirrored_views(tmp_path):
    # PA shown as if facing the patient (L\F), a left lateral shown from the left (P\F): both mirror the beam's-eye view
    pa = _view(180, name="PA")
    ll = _view(270, name="LL")
    for name, view, position in (("PA", pa, "PA"), ("LL", ll, "LL")):
        for orientation in ((("L", "F") if name == "PA" else ("P", "F")), None):
            tags = geometry_tags(view, position=position, orientation=orientation or ("X", "X"))
            if orientation is None:
                tags["PatientOrientation"] = None  # absent: the display convention is assumed
            v = nominal_view(_radiograph(tmp_path, name, tags), name)
            assert_same_projection(v.P, _mirrored(view))
            assert v.meta["nominal"]["mirrored"] is True
            assert ("assumed" in v.meta["nominal"]["orientation_from"]) == (orientation is None)


def test_an_angle_option_overrides_view_position_as_for_the_cadaver_pair(tmp_path):
    truth = _view(75, name="LAT")
    tags = geometry_tags(truth, position="RL")
    v = nominal_view(_radiograph(tmp_path, "LAT", tags), "LAT", angle_deg=75.0)
    assert_same_projection(v.P, truth.P)
    assert v.meta["nominal"]["angle_from"] == "--angle (given)"
    # oblique rows: the letters are approximate, the beam makes them exact
    assert tags["PatientOrientation"] == ["PL", "F"]


def test_c_arm_positioner_angles_give_the_beam(tmp_path):
    # PositionerPrimaryAngle: the detector's direction about the patient, LAO positive; -90 is RAO 90 = probscap's 90
    # deg
    truth = _view(90, name="LAT")
    tags = geometry_tags(truth, position="LATERAL")
    tags.update({"PositionerPrimaryAngle": "-90", "PositionerSecondaryAngle": "0"})
    v = nominal_view(_radiograph(tmp_path, "LAT", tags, modality="XA"), "LAT")
    assert_same_projection(v.P, truth.P)
    assert "PositionerPrimaryAngle (0018,1510)" in v.meta["nominal"]["angle_from"]
    # a cranial tilt turns the beam towards the head: CRA 10 at primary angle 180 (an AP beam)
    tags = geometry_tags(_view(0, name="AP"), position="AP")
    tags.update({"PositionerPrimaryAngle": "180", "PositionerSecondaryAngle": "10", "PatientOrientation": None})
    tilted = nominal_view(_radiograph(tmp_path, "AP", tags, modality="XA"), "AP")
    t = np.radians(10.0)
    np.testing.assert_allclose(tilted.direction, [0.0, np.cos(t), np.sin(t)], atol=1e-12)


def test_anisotropic_pixels(tmp_path):
    truth = _view(0, name="AP")
    tags = geometry_tags(truth, position="AP")
    tags["ImagerPixelSpacing"] = ["0.6", "0.5"]  # rows 0.6 mm apart, columns 0.5 mm
    v = nominal_view(_radiograph(tmp_path, "AP", tags), "AP")
    K = np.diag([1500 / 0.5, 1500 / 0.6, 1.0])
    K[0, 2], K[1, 2] = (SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2
    # u = x, v = -z, beam = +y, source at y = -1100
    Rt = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 1100.0]])
    assert_same_projection(v.P, K @ Rt)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"DistanceSourceToDetector": None}, r"DistanceSourceToDetector \(0018,1110\) is missing"),
        (
            {"DistanceSourceToPatient": None},
            r"DistanceSourceToPatient \(0018,1111\) and "
            r"EstimatedRadiographicMagnificationFactor \(0018,1114\)",
        ),
        ({"ImagerPixelSpacing": None}, r"neither ImagerPixelSpacing \(0018,1164\) nor PixelSpacing \(0028,0030\)"),
        ({"ViewPosition": "LAO"}, r"ViewPosition \(0018,5101\) is 'LAO'.*--angle AP=DEG"),
        (
            {"PatientOrientation": ["A", "F"]},
            r"PatientOrientation \(0020,0020\) \['A', 'F'\] puts the image rows "
            r"along the beam",
        ),
        ({"DistanceSourceToPatient": "1600"}, r"must lie between 0 and DistanceSourceToDetector"),
    ],
)
def test_missing_or_contradictory_tags_are_named(tmp_path, change, message):
    tags = geometry_tags(_view(0, name="AP"), position="AP")
    tags.update(change)
    with pytest.raises(InputError, match=message):
        nominal_view(_radiograph(tmp_path, "AP", tags), "AP")


def test_two_views_along_one_line_are_refused(tmp_path):
    tags = {**geometry_tags(_view(0), position="AP"), "PatientOrientation": None}
    rads = {n: _radiograph(tmp_path, n, tags) for n in ("AP", "LAT")}
    with pytest.raises(InputError, match="look along the same line.*--angle LAT=90"):
        nominal_views(rads)
    assert nominal_views(rads, {"LAT": 90.0})["LAT"].meta["angle_deg"] == 90.0
    with pytest.raises(InputError, match="no image of view 'OBL'"):
        nominal_views(rads, {"OBL": 45.0})


def test_the_cost_of_nominal_geometry(tmp_path):
    views = [
        nominal_view(_radiograph(tmp_path, n, geometry_tags(_view(a, name=n), position=p)), n)
        for n, a, p in (("AP", 0, "AP"), ("LAT", 90, "RL"))
    ]
    test = np.random.default_rng(5).uniform(-40, 40, (6, 3))
    keys = ("angle_deg", "tilt_deg", "source_to_isocenter_mm", "source_to_detector_mm", "isocenter_mm")
    zero = dict.fromkeys(keys, 0.0)
    exact = nominal_geometry_cost(views, sd=zero, test_points=test, trials=3, rng=0)
    assert all(r["E"] < 1e-9 for r in exact["rows"])  # no error in the geometry: the points come back exactly
    # an offset of the isocentre alone: AP then measures x and z of the point shifted by its offset d1, LAT y and z
    # shifted by d2, so (near the isocentre, to first order) the error is (d1x, d2y, (d1z + d2z) / 2): per-axis SDs
    # s (1, 1, 1/sqrt 2), mean absolute s sqrt(2/pi) on x, and E the mean norm of that Gaussian
    s = 2.0
    one = nominal_geometry_cost(views, sd={**zero, "isocenter_mm": s}, test_points=test, trials=200, rng=1)
    row = next(r for r in one["rows"] if r["varied"] == "isocenter_mm")
    z = np.random.default_rng(0).standard_normal((1_000_000, 3)) * s * np.array([1.0, 1.0, 1.0 / np.sqrt(2.0)])
    assert row["E"] == pytest.approx(np.linalg.norm(z, axis=1).mean(), rel=0.05)  # 200 draws: ~2.5 % spread
    assert row["E_x"] == pytest.approx(s * np.sqrt(2.0 / np.pi), rel=0.08)
    # the same shift for every point leaves the shape alone, but for the magnification an offset along a beam changes:
    # a relative d / SID, i.e. |x| / SID ~ 40 / 1100 ~ 4 % of E at the test points
    assert row["E_shape"] < 0.1 * row["E"]
    angle = next(
        r
        for r in nominal_geometry_cost(views, sd={**zero, "angle_deg": 2.0}, test_points=test, trials=50, rng=2)["rows"]
        if r["varied"] == "angle_deg"
    )
    assert angle["E_shape"] > 0.2 * angle["E"]  # a wrong angle between the views distorts the shape itself
    # errors grow linearly for small perturbations: half the SDs, half the error
    half = nominal_geometry_cost(views, sd={**zero, "isocenter_mm": 1.0}, test_points=test, trials=200, rng=1)
    row_half = next(r for r in half["rows"] if r["varied"] == "isocenter_mm")
    assert row_half["E"] / row["E"] == pytest.approx(0.5, rel=1e-3)
    assert one["rows"][0]["varied"] == "all" and "marker_calibration" in one
