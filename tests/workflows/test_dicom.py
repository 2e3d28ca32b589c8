"""Reading DICOM radiographs: LUTs, polarity, compressed syntaxes, spacing tags, and the errors that name the tag."""

import numpy as np
import pytest
from _dicom_cases import quantize, write_dicom
from _renderers import renderer
from _scene_helpers import box_mesh, sphere_mesh

from probscap.core.geometry import View
from probscap.core.scene import Scene
from probscap.core.scene.materials import material
from probscap.core.scene.scene import SceneObject
from probscap.errors import InputError
from probscap.workflows.inputs import is_dicom, read_image, read_radiograph


@pytest.fixture(scope="module")
def drr():
    """A perspective DRR (line integrals) of a bone sphere in a water box: the exposure every encoding stores."""
    view = View.from_angle(0, kind="perspective", image_shape=(48, 64), pixel_spacing=1.2, name="AP")
    objects = [
        SceneObject("body", box_mesh((-30, -20, -25), (30, 20, 25)), material("water")),
        SceneObject("bone", sphere_mesh((5, 0, -3), 12.0, subdivisions=3), material("bone")),
    ]
    return Scene(objects, [view], effects=[]).render(renderer("mesh"))["AP"].image


def _read(tmp_path, stored, **kw):
    return read_radiograph(write_dicom(tmp_path / "x.dcm", stored, **kw))


def test_monochrome2_without_luts_is_the_stored_values_over_their_range(drr, tmp_path):
    q = quantize(drr)
    r = _read(tmp_path, q)
    assert r.image.dtype == np.float64 and r.shape == drr.shape
    np.testing.assert_array_equal(r.image, q / 4095.0)
    assert r.meta["inverted"] is False and r.meta["voi"] is None
    assert "PatientName" not in str(r.meta) and "Test^Phantom" not in str(r.meta)  # no identifiers copied


def test_monochrome1_is_inverted_so_bone_is_bright(drr, tmp_path):
    q = quantize(drr)
    r = _read(tmp_path, 4095 - q, photometric="MONOCHROME1")
    np.testing.assert_allclose(r.image, q / 4095.0, atol=1e-15)
    assert r.meta["inverted"] is True
    assert r.image[24, 37] > r.image[2, 2]  # the bone sphere is brighter than the air around the body


def test_rescale_slope_and_intercept_keep_the_image(drr, tmp_path):
    q = quantize(drr)
    r = _read(tmp_path, q, slope=0.25, intercept=-512.0)
    np.testing.assert_allclose(r.image, q / 4095.0, atol=1e-14)
    assert r.meta["rescale"]["slope"] == 0.25 and r.meta["output_range"] == [-512.0, 4095 * 0.25 - 512.0]
    neg = _read(tmp_path, q, slope=-1.0, intercept=4095.0)  # a negative slope reverses the values
    np.testing.assert_allclose(neg.image, 1.0 - q / 4095.0, atol=1e-14)


def _linear_window(x, center, width, lo, hi):
    """PS3.3 C.11.2.1.2.1 (LINEAR), written out independently of pydicom."""
    c, w = center - 0.5, width - 1.0
    y = ((x - c) / w + 0.5) * (hi - lo) + lo
    return np.where(x <= c - w / 2, lo, np.where(x > c + w / 2, hi, y))


def test_voi_window_follows_the_standards_formula(drr, tmp_path):
    q = quantize(drr)
    center, width = 2000.0, 1001.0
    r = _read(tmp_path, q, slope=0.5, intercept=1000.0, window=(center, width))
    x = q * 0.5 + 1000.0
    lo, hi = 1000.0, 4095 * 0.5 + 1000.0
    expected = (_linear_window(x, center, width, lo, hi) - lo) / (hi - lo)
    np.testing.assert_allclose(r.image, expected, atol=1e-12)
    assert r.meta["voi"] == "window" and r.meta["window"]["function"] == "LINEAR"
    assert (r.image == 0).any() and (r.image == 1).any()  # this window clips at both ends
    exact = _read(tmp_path, q, window=(center, width), voi_function="LINEAR_EXACT")
    y = (q - center) / width + 0.5  # C.11.2.1.3.2, output range 0..4095, normalised
    np.testing.assert_allclose(exact.image, np.where(q <= center - width / 2, 0.0, np.clip(y, 0.0, 1.0)), atol=1e-12)


@pytest.mark.parametrize("syntax", ["jpeg2000", "jpegls", "rle", "implicit"])
def test_compressed_and_implicit_syntaxes_decode_to_the_same_image(drr, tmp_path, syntax):
    q = quantize(drr, bits=16)
    plain = _read(tmp_path, q, bits_stored=16)
    r = read_radiograph(write_dicom(tmp_path / f"{syntax}.dcm", q, bits_stored=16, syntax=syntax))
    np.testing.assert_array_equal(r.image, plain.image)
    assert r.meta["transfer_syntax"] != plain.meta["transfer_syntax"] or syntax == "implicit"


def test_jpeg2000_monochrome1_with_window_reads_like_its_uncompressed_twin(drr, tmp_path):
    q = quantize(drr)
    kw = dict(photometric="MONOCHROME1", slope=1.0, intercept=-1024.0, window=(900.0, 3000.0))
    a = read_radiograph(write_dicom(tmp_path / "a.dcm", 4095 - q, **kw))
    b = read_radiograph(write_dicom(tmp_path / "b.dcm", 4095 - q, syntax="jpeg2000", **kw))
    np.testing.assert_array_equal(a.image, b.image)
    assert "JPEG 2000" in b.meta["transfer_syntax"]


def test_pixel_spacing_comes_from_the_detector_tag_and_says_which(tmp_path):
    q = np.arange(64 * 64, dtype=np.uint16).reshape(64, 64) % 4096
    both = _read(
        tmp_path,
        q,
        tags={
            "ImagerPixelSpacing": ["0.15", "0.15"],
            "PixelSpacing": ["0.125", "0.125"],
            "PixelSpacingCalibrationType": "GEOMETRY",
        },
    )
    assert both.meta["pixel_spacing"]["tag"] == "ImagerPixelSpacing (0018,1164)"
    assert both.meta["pixel_spacing"]["plane"] == "detector" and both.meta["pixel_spacing"]["row_mm"] == 0.15
    calibrated = _read(
        tmp_path, q, tags={"PixelSpacing": ["0.125", "0.125"], "PixelSpacingCalibrationType": "GEOMETRY"}
    )
    assert calibrated.meta["pixel_spacing"]["tag"] == "PixelSpacing (0028,0030)"
    assert calibrated.meta["pixel_spacing"]["plane"] == "patient"
    plain = _read(tmp_path, q, tags={"PixelSpacing": ["0.2", "0.1"]})
    assert plain.meta["pixel_spacing"]["plane"] == "detector" and "taken as" in plain.meta["pixel_spacing"]["note"]
    assert (plain.meta["pixel_spacing"]["row_mm"], plain.meta["pixel_spacing"]["col_mm"]) == (0.2, 0.1)
    assert _read(tmp_path, q).meta["pixel_spacing"] is None


def test_orientation_and_laterality_are_kept(tmp_path):
    q = np.ones((64, 64), dtype=np.uint16)
    q[10, 10] = 7
    r = _read(
        tmp_path,
        q,
        tags={
            "PatientOrientation": ["L", "F"],
            "ImageLaterality": "R",
            "ViewPosition": "AP",
            "BodyPartExamined": "SHOULDER",
        },
    )
    assert r.meta["patient_orientation"] == ["L", "F"] and r.meta["image_laterality"] == "R"
    assert r.meta["view_position"] == "AP" and r.meta["body_part"] == "SHOULDER"


def test_a_radiograph_is_an_image_for_numpy_and_read_image(drr, tmp_path):
    q = quantize(drr)
    path = write_dicom(tmp_path / "noext", q)  # no suffix: recognised by the DICM preamble
    assert is_dicom(path) and not is_dicom(tmp_path / "missing.dcm.txt")
    r = read_radiograph(path)
    np.testing.assert_array_equal(np.asarray(r), r.image)
    np.testing.assert_array_equal(read_image(path), r.image)


def test_multi_frame_needs_a_frame(tmp_path):
    stack = np.stack([np.full((64, 64), k, dtype=np.uint16) for k in (1, 2, 3)])
    stack[:, 0, 0] = 0
    path = write_dicom(tmp_path / "cine.dcm", stack, modality="XA")
    with pytest.raises(InputError, match=r"NumberOfFrames \(0028,0008\) is 3"):
        read_radiograph(path)
    assert read_radiograph(path, frame=2).image[5, 5] == pytest.approx(3 / 4095)
    with pytest.raises(InputError, match="frame 3 does not exist"):
        read_radiograph(path, frame=3)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"modality": "CT"}, r"Modality \(0008,0060\) is 'CT', not a projection radiograph; probscap reads DX"),
        ({"tags": {"Modality": None}}, r"Modality \(0008,0060\) is missing"),
        ({"photometric": "RGB"}, r"PhotometricInterpretation \(0028,0004\) is 'RGB'"),
    ],
)
def test_what_is_not_a_radiograph_is_refused_naming_the_tag(tmp_path, kw, message):
    with pytest.raises(InputError, match=message):
        _read(tmp_path, np.ones((64, 64), dtype=np.uint16), **kw)


def test_no_pixel_data_and_not_dicom(tmp_path):
    import pydicom

    path = write_dicom(tmp_path / "x.dcm", np.ones((64, 64), dtype=np.uint16))
    ds = pydicom.dcmread(path)
    del ds.PixelData
    ds.save_as(tmp_path / "empty.dcm")
    with pytest.raises(InputError, match=r"PixelData \(7FE0,0010\)"):
        read_radiograph(tmp_path / "empty.dcm")
    (tmp_path / "junk.dcm").write_bytes(b"not a dicom file at all")
    with pytest.raises(InputError, match="not a readable DICOM file"):
        read_radiograph(tmp_path / "junk.dcm")
    with pytest.raises(InputError, match="no such DICOM file"):
        read_radiograph(tmp_path / "nothing.dcm")
