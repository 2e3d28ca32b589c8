"""Projection radiographs from DICOM files: pixels as a bone-bright image, and the tags that place the view.

:func:`read_radiograph` reads one DX, CR, RG, RF or XA image through
pydicom (with pylibjpeg-openjpeg, pyjpegls and python-gdcm for JPEG 2000,
JPEG-LS and the JPEG processes, pillow for baseline JPEG, pydicom itself
for RLE and the uncompressed syntaxes) and returns a :class:`Radiograph`:

1. the stored values go through the modality LUT (Rescale Slope and
   Intercept, or a Modality LUT Sequence), then the VOI LUT (a VOI LUT
   Sequence, or Window Center and Width with their VOI LUT Function), as
   PS3.3 C.11.1 and C.11.2 define them (pydicom's own implementation);
2. the result is scaled to [0, 1] by the output range of the last LUT
   applied (not by the image's own minimum and maximum, so two encodings of
   one exposure give one image), and MONOCHROME1 images (minimum = white)
   are inverted, so that 1 is always the most attenuating: bone is bright;
3. the geometry tags are kept as they are written, for
   :mod:`probscap.workflows.inputs.geometry` to build the view from, with
   the pixel spacing taken from the tag that describes the detector:
   ``ImagerPixelSpacing`` (0018,1164), at the front of the detector, when
   present; else ``PixelSpacing`` (0028,0030), which is at the patient when
   ``PixelSpacingCalibrationType`` (0028,0A02) says it was calibrated
   (GEOMETRY or FIDUCIAL) and is taken as at the detector otherwise (what CR
   readers without ImagerPixelSpacing write); the metadata say which.

No patient identifier is copied into the metadata or any report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probscap.errors import InputError, MissingDependencyError

__all__ = ["Radiograph", "read_radiograph", "is_dicom", "tag_name", "ACCEPTED_MODALITIES"]

#: Modalities of projection radiographs probscap reads, with what they are.
ACCEPTED_MODALITIES = {
    "DX": "digital radiography",
    "CR": "computed radiography",
    "RG": "radiographic imaging (conventional film/screen)",
    "RF": "radio fluoroscopy",
    "XA": "X-ray angiography",
}

#: What a missing pixel-data plugin is installed with, by transfer syntax keyword.
_PLUGIN_HINT = {
    "JPEG2000": "pylibjpeg pylibjpeg-openjpeg",
    "HTJ2K": "pylibjpeg pylibjpeg-openjpeg",
    "JPEGLS": "pyjpegls",
    "JPEG": "python-gdcm (or pillow for baseline JPEG)",
}


def tag_name(keyword: str) -> str:
    """``"DistanceSourceToDetector (0018,1110)"``: a DICOM keyword with its tag, for messages."""
    from pydicom.datadict import tag_for_keyword

    tag = tag_for_keyword(keyword)
    if tag is None:
        return keyword
    return f"{keyword} ({tag >> 16:04X},{tag & 0xFFFF:04X})"


def is_dicom(path) -> bool:
    """Whether ``path`` is a DICOM file: a ``.dcm``/``.dicom`` name or the ``DICM`` preamble at byte 128."""
    p = Path(path)
    if p.suffix.lower() in (".dcm", ".dicom"):
        return True
    try:
        with open(p, "rb") as fh:
            head = fh.read(132)
    except OSError:
        return False
    return len(head) == 132 and head[128:] == b"DICM"


@dataclass(frozen=True, eq=False)
class Radiograph:
    """One projection radiograph read from DICOM.

    Attributes
    ----------
    image : ndarray of shape (rows, cols), float64
        The pixels after the modality and VOI LUTs, scaled to [0, 1] by the
        LUT's output range, with 1 the most attenuating (bone bright,
        MONOCHROME1 inverted). A Radiograph can be passed wherever an image
        is expected (``numpy.asarray(radiograph)`` is this array).
    meta : dict
        JSON-able: modality, transfer syntax, photometric interpretation,
        the LUTs applied, the pixel spacing and the tag it came from
        (``pixel_spacing``: ``{"tag", "plane", "row_mm", "col_mm"}``),
        source distances, view position, patient orientation, laterality,
        positioner angles (each None when absent). No patient identifiers.
    path : str or None
    """

    image: np.ndarray
    meta: dict = field(default_factory=dict)
    path: str | None = None

    def __array__(self, dtype=None, copy=None):
        if dtype is None:
            return self.image.copy() if copy else self.image
        return self.image.astype(dtype, copy=True)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` pixels."""
        return tuple(self.image.shape)

    @property
    def name(self) -> str:
        """The file name, for messages."""
        return Path(self.path).name if self.path else "radiograph"


def _float(ds, keyword: str, where: str, *, count: int = 1):
    """A DS/IS/FD value (or ``count`` values) of ``keyword``, None when absent; InputError naming the tag when
    unreadable."""
    if keyword not in ds or ds[keyword].value in (None, ""):
        return None
    value = ds[keyword].value
    try:
        values = [float(v) for v in (value if ds[keyword].VM > 1 else [value])]
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: {tag_name(keyword)} holds {value!r}, not a number") from exc
    if len(values) != count or not all(np.isfinite(values)):
        raise InputError(f"{where}: {tag_name(keyword)} must hold {count} finite number(s), got {value!r}")
    return values[0] if count == 1 else values


def _text(ds, keyword: str):
    value = ds.get(keyword)
    if value is None or value == "":
        return None
    if isinstance(value, (list, tuple)) or type(value).__name__ == "MultiValue":
        return [str(v).strip() for v in value]
    return str(value).strip()


def _output_range(ds, voi: str | None) -> tuple[float, float]:
    """The range of values the last LUT applied can produce (PS3.3 C.11.1.1, C.11.2.1.2)."""
    if voi == "lut":
        depth = int(ds.VOILUTSequence[0].LUTDescriptor[2])
        return 0.0, float(2**depth - 1)
    if ds.get("ModalityLUTSequence"):
        depth = int(ds.ModalityLUTSequence[0].LUTDescriptor[2])
        return 0.0, float(2**depth - 1)
    bits = int(ds.BitsStored)
    if int(ds.get("PixelRepresentation", 0)) == 1:
        lo, hi = -(2.0 ** (bits - 1)), 2.0 ** (bits - 1) - 1
    else:
        lo, hi = 0.0, 2.0**bits - 1
    if "RescaleSlope" in ds and "RescaleIntercept" in ds:
        s, b = float(ds.RescaleSlope), float(ds.RescaleIntercept)
        lo, hi = sorted((lo * s + b, hi * s + b))
    return lo, hi


def _pixel_spacing(ds, where: str) -> dict | None:
    """The detector pixel spacing and the tag it came from, or None when neither spacing tag is present."""
    imager = _float(ds, "ImagerPixelSpacing", where, count=2)
    plain = _float(ds, "PixelSpacing", where, count=2)
    calibration = _text(ds, "PixelSpacingCalibrationType")
    for name, value in (("ImagerPixelSpacing", imager), ("PixelSpacing", plain)):
        if value is not None and min(value) <= 0:
            raise InputError(f"{where}: {tag_name(name)} must be positive (row, column) mm, got {value}")
    if imager is not None:
        return {
            "tag": tag_name("ImagerPixelSpacing"),
            "plane": "detector",
            "row_mm": imager[0],
            "col_mm": imager[1],
            "note": "at the front of the detector",
        }
    if plain is None:
        return None
    if calibration in ("GEOMETRY", "FIDUCIAL"):
        return {
            "tag": tag_name("PixelSpacing"),
            "plane": "patient",
            "row_mm": plain[0],
            "col_mm": plain[1],
            "note": f"calibrated at the patient ({tag_name('PixelSpacingCalibrationType')} {calibration})",
        }
    return {
        "tag": tag_name("PixelSpacing"),
        "plane": "detector",
        "row_mm": plain[0],
        "col_mm": plain[1],
        "note": f"taken as at the detector: no {tag_name('ImagerPixelSpacing')} and no "
        f"{tag_name('PixelSpacingCalibrationType')}",
    }


def _decode(ds, frame, where: str) -> np.ndarray:
    from pydicom.pixels import get_decoder, pixel_array

    ts = ds.file_meta.get("TransferSyntaxUID") if hasattr(ds, "file_meta") else None
    if ts is not None and ts.is_compressed:
        try:
            available = get_decoder(ts).is_available
        except NotImplementedError as exc:
            raise InputError(f"{where}: pydicom decodes no pixel data of transfer syntax {ts.name} ({ts})") from exc
        if not available:
            hint = next((pkg for prefix, pkg in _PLUGIN_HINT.items() if ts.keyword.startswith(prefix)), "python-gdcm")
            raise MissingDependencyError(
                f"{where}: its pixel data are compressed as {ts.name}, which no installed pydicom plugin decodes; "
                f"install {hint}"
            )
    try:
        arr = pixel_array(ds, index=frame)
    except (RuntimeError, NotImplementedError, ValueError, AttributeError, KeyError) as exc:
        raise InputError(f"{where}: the pixel data ({getattr(ts, 'name', ts)}) cannot be decoded: {exc}") from exc
    return np.asarray(arr)


def read_radiograph(path, *, frame: int | None = None, voi_index: int = 0) -> Radiograph:
    """Read a projection radiograph (DX, CR, RG, RF or XA) from a DICOM file.

    Parameters
    ----------
    path : str or path
    frame : int, optional
        The frame of a multi-frame image (0-based); required when the file
        holds several frames.
    voi_index : int, default 0
        Which of several VOI windows or VOI LUTs to apply.

    Returns
    -------
    Radiograph

    Raises
    ------
    InputError
        Not a DICOM file; a modality that is not a projection radiograph
        (``Modality`` (0008,0060) not in :data:`ACCEPTED_MODALITIES`); no
        ``PixelData`` (7FE0,0010); a colour image (``PhotometricInterpretation``
        (0028,0004) other than MONOCHROME1/2); several frames and no
        ``frame``; an unreadable tag (each message names the tag).
    MissingDependencyError
        The transfer syntax needs a pixel-data plugin that is not installed.
    """
    import pydicom
    from pydicom.errors import InvalidDicomError
    from pydicom.pixels import apply_modality_lut, apply_voi_lut

    p = Path(path)
    where = str(p)
    if not p.is_file():
        raise InputError(f"{p}: no such DICOM file")
    try:
        ds = pydicom.dcmread(p)
    except (InvalidDicomError, OSError, EOFError, ValueError) as exc:
        raise InputError(f"{p}: not a readable DICOM file: {exc}") from exc
    modality = _text(ds, "Modality")
    if modality is None:
        raise InputError(
            f"{where}: {tag_name('Modality')} is missing, so it cannot be told to be a projection "
            f"radiograph; "
            f"probscap reads {', '.join(ACCEPTED_MODALITIES)}"
        )
    if modality not in ACCEPTED_MODALITIES:
        accepted = ", ".join(f"{k} ({v})" for k, v in ACCEPTED_MODALITIES.items())
        raise InputError(
            f"{where}: {tag_name('Modality')} is {modality!r}, not a projection radiograph; probscap reads {accepted}"
        )
    if "PixelData" not in ds:
        raise InputError(f"{where}: has no {tag_name('PixelData')}: there is no image in it")
    photometric = _text(ds, "PhotometricInterpretation")
    samples = int(ds.get("SamplesPerPixel", 1))
    if photometric not in ("MONOCHROME1", "MONOCHROME2") or samples != 1:
        raise InputError(
            f"{where}: {tag_name('PhotometricInterpretation')} is {photometric!r} with {samples} "
            f"sample(s) per pixel; "
            "a radiograph must be grayscale (MONOCHROME1 or MONOCHROME2)"
        )
    for keyword in ("Rows", "Columns", "BitsStored"):
        if keyword not in ds:
            raise InputError(f"{where}: {tag_name(keyword)} is missing")
    frames = int(ds.get("NumberOfFrames", 1) or 1)
    if frames > 1 and frame is None:
        raise InputError(
            f"{where}: {tag_name('NumberOfFrames')} is {frames}; choose one (read_radiograph(path, frame=K), 0-based)"
        )
    if frame is not None and not 0 <= int(frame) < frames:
        raise InputError(f"{where}: frame {frame} does not exist ({tag_name('NumberOfFrames')} is {frames})")
    stored = _decode(ds, None if frames == 1 else int(frame), where)
    if stored.ndim != 2:
        raise InputError(f"{where}: decoded pixel data of shape {stored.shape}, expected one (rows, cols) frame")
    values = apply_modality_lut(stored, ds)
    voi = None
    if ds.get("VOILUTSequence"):
        voi = "lut"
    elif "WindowCenter" in ds and "WindowWidth" in ds:
        voi = "window"
    if voi is not None:
        try:
            values = apply_voi_lut(values, ds, index=int(voi_index), prefer_lut=True)
        except (ValueError, IndexError, TypeError) as exc:
            raise InputError(
                f"{where}: the VOI LUT cannot be applied ({tag_name('WindowCenter')}, "
                f"{tag_name('WindowWidth')}, "
                f"{tag_name('VOILUTFunction')}, {tag_name('VOILUTSequence')}): {exc}"
            ) from exc
    lo, hi = _output_range(ds, voi)
    if not hi > lo:
        raise InputError(
            f"{where}: the output range of its LUTs is empty ({lo} to {hi}); check "
            f"{tag_name('BitsStored')} and the rescale tags"
        )
    image = np.clip((np.asarray(values, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)
    if photometric == "MONOCHROME1":
        image = 1.0 - image
    image.setflags(write=False)
    ts = ds.file_meta.get("TransferSyntaxUID") if hasattr(ds, "file_meta") else None
    window = None
    if voi == "window":
        window = {
            "center": _text(ds, "WindowCenter"),
            "width": _text(ds, "WindowWidth"),
            "function": _text(ds, "VOILUTFunction") or "LINEAR",
            "index": int(voi_index),
        }
    meta = {
        "file": p.name,
        "modality": modality,
        "sop_class": getattr(ds.get("SOPClassUID"), "name", None) if ds.get("SOPClassUID") else None,
        "transfer_syntax": getattr(ts, "name", None) if ts else None,
        "photometric_interpretation": photometric,
        "inverted": photometric == "MONOCHROME1",
        "bits_stored": int(ds.BitsStored),
        "rows": int(ds.Rows),
        "cols": int(ds.Columns),
        "frame": None if frames == 1 else int(frame),
        "number_of_frames": frames,
        "rescale": (
            {"slope": float(ds.RescaleSlope), "intercept": float(ds.RescaleIntercept), "type": _text(ds, "RescaleType")}
            if "RescaleSlope" in ds and "RescaleIntercept" in ds
            else None
        ),
        "modality_lut_sequence": bool(ds.get("ModalityLUTSequence")),
        "voi": voi,
        "window": window,
        "output_range": [lo, hi],
        "presentation_lut_shape": _text(ds, "PresentationLUTShape"),
        "presentation_intent": _text(ds, "PresentationIntentType"),
        "pixel_spacing": _pixel_spacing(ds, where),
        "imager_pixel_spacing_mm": _float(ds, "ImagerPixelSpacing", where, count=2),
        "pixel_spacing_mm": _float(ds, "PixelSpacing", where, count=2),
        "pixel_spacing_calibration_type": _text(ds, "PixelSpacingCalibrationType"),
        "source_to_detector_mm": _float(ds, "DistanceSourceToDetector", where),
        "source_to_patient_mm": _float(ds, "DistanceSourceToPatient", where),
        "magnification": _float(ds, "EstimatedRadiographicMagnificationFactor", where),
        "view_position": _text(ds, "ViewPosition"),
        "patient_orientation": _text(ds, "PatientOrientation"),
        "patient_position": _text(ds, "PatientPosition"),
        "image_laterality": _text(ds, "ImageLaterality"),
        "laterality": _text(ds, "Laterality"),
        "body_part": _text(ds, "BodyPartExamined"),
        "positioner_type": _text(ds, "PositionerType"),
        "positioner_primary_angle_deg": _float(ds, "PositionerPrimaryAngle", where),
        "positioner_secondary_angle_deg": _float(ds, "PositionerSecondaryAngle", where),
    }
    return Radiograph(image, meta, str(p))
