"""DICOM radiographs the tests write themselves with pydicom: pixels in any encoding, geometry tags of a View.

Independent of probscap's reader: the tags are set as PS3.3 defines them
(DX Detector and Positioning modules), so the reader is tested against the
standard, not against a writer of its own.
"""

import numpy as np

from probscap.core.geometry import View


def write_dicom(
    path,
    stored,
    *,
    modality="DX",
    photometric="MONOCHROME2",
    bits_stored=12,
    signed=False,
    slope=None,
    intercept=None,
    window=None,
    voi_function=None,
    syntax="explicit",
    tags=None,
    frames=None,
):
    """Write ``stored`` (rows, cols) integer pixels (or (frames, rows, cols)) as a DICOM file.

    ``window``: (center, width); ``syntax``: "explicit", "implicit", "jpeg2000", "jpegls" or "rle";
    ``tags``: keyword -> value (None removes the keyword).
    """
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import (
        DigitalXRayImageStorageForPresentation,
        ExplicitVRLittleEndian,
        ImplicitVRLittleEndian,
        JPEG2000Lossless,
        JPEGLSLossless,
        RLELossless,
        generate_uid,
    )

    arr = np.asarray(stored)
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = DigitalXRayImageStorageForPresentation
    meta.MediaStorageSOPInstanceUID = generate_uid(entropy_srcs=[str(path)])
    meta.TransferSyntaxUID = ImplicitVRLittleEndian if syntax == "implicit" else ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = modality
    ds.PatientName = "Test^Phantom"
    ds.PatientID = "probscap-test"
    ds.Rows, ds.Columns = int(arr.shape[-2]), int(arr.shape[-1])
    if arr.ndim == 3:
        ds.NumberOfFrames = int(arr.shape[0])
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = photometric
    ds.BitsAllocated = 16
    ds.BitsStored = int(bits_stored)
    ds.HighBit = int(bits_stored) - 1
    ds.PixelRepresentation = 1 if signed else 0
    if slope is not None:
        ds.RescaleSlope = f"{slope:g}"
        ds.RescaleIntercept = f"{intercept:g}"
        ds.RescaleType = "US"
    if window is not None:
        ds.WindowCenter = f"{window[0]:g}"
        ds.WindowWidth = f"{window[1]:g}"
        if voi_function:
            ds.VOILUTFunction = voi_function
    for key, value in (tags or {}).items():
        if value is None:
            if key in ds:
                delattr(ds, key)
        else:
            setattr(ds, key, value)
    ds.PixelData = arr.astype(np.int16 if signed else np.uint16).tobytes()
    if syntax in ("jpeg2000", "jpegls", "rle"):
        uid = {"jpeg2000": JPEG2000Lossless, "jpegls": JPEGLSLossless, "rle": RLELossless}[syntax]
        ds.compress(uid, arr.astype(np.int16 if signed else np.uint16))
    ds.save_as(path, enforce_file_format=True)
    return path


def orientation_letters(direction) -> str:
    """PatientOrientation letters of a direction (LPS), dominant axis first, small components left out."""
    names = (("L", "R"), ("P", "A"), ("H", "F"))
    d = np.asarray(direction, dtype=float)
    order = np.argsort(-np.abs(d))
    return "".join(names[i][0 if d[i] > 0 else 1] for i in order if abs(d[i]) > 1e-6)


def geometry_tags(view: View, *, position: str, orientation=None, spacing: str = "imager") -> dict:
    """DX tags of a perspective view made by ``View.from_angle``/``from_pose`` (isocentre at the origin).

    ``orientation``: (row letters, column letters), default from the view's own u and v axes.
    ``spacing``: "imager" (ImagerPixelSpacing at the detector), "calibrated" (PixelSpacing at the
    isocentre with PixelSpacingCalibrationType GEOMETRY) or "plain" (PixelSpacing, no calibration type).
    """
    s = view.pixel_spacing
    tags = {
        "DistanceSourceToDetector": f"{view.source_to_detector:g}",
        "DistanceSourceToPatient": f"{view.source_to_isocenter:g}",
        "ViewPosition": position,
    }
    if spacing == "imager":
        tags["ImagerPixelSpacing"] = [f"{s:g}", f"{s:g}"]
    elif spacing == "calibrated":
        at_iso = s * view.source_to_isocenter / view.source_to_detector
        tags["PixelSpacing"] = [f"{at_iso:.12g}", f"{at_iso:.12g}"]
        tags["PixelSpacingCalibrationType"] = "GEOMETRY"
    else:
        tags["PixelSpacing"] = [f"{s:g}", f"{s:g}"]
    if orientation is None:
        # world directions of increasing u and v at the isocentre (the origin, on the central ray)
        Jinv = np.linalg.pinv(_jacobian(view))
        u, v = Jinv[:, 0], Jinv[:, 1]
        orientation = (orientation_letters(u / np.linalg.norm(u)), orientation_letters(v / np.linalg.norm(v)))
    tags["PatientOrientation"] = list(orientation)
    return tags


def _jacobian(view: View) -> np.ndarray:
    """d(u, v) / d(x, y, z) at the origin (2, 3), px/mm."""
    h = view.P[:, 3]
    M = view.P[:, :3]
    return (M[:2] * h[2] - np.outer(h[:2], M[2])) / h[2] ** 2


def quantize(image, bits: int = 12) -> np.ndarray:
    """``image`` scaled to 0..2^bits - 1 by its maximum, rounded and clipped at 0 (uint16)."""
    img = np.asarray(image, dtype=float)
    return np.clip(np.rint(img / img.max() * (2**bits - 1)), 0, 2**bits - 1).astype(np.uint16)
