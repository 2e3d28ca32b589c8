"""Write the images of a simulated sample as DX DICOM files, the way a hospital's system stores radiographs.

    python examples/dicom_from_simulation.py pair/samples/000000 --out dicom

For each view NAME of the sample (NAME.npy, the line-integral image, and views.json) it writes
``OUT/NAME.dcm``: Digital X-Ray For Presentation, MONOCHROME1 (the stored values are dark where bone
is), 14 bits stored, JPEG 2000 lossless, a VOI window over the 1st to 99.9th percentile, and the
geometry tags of the view: DistanceSourceToDetector, DistanceSourceToPatient, ImagerPixelSpacing,
ViewPosition (AP at 0 degrees, RL at 90, else none: give ``--angle`` to probscap), PatientOrientation
(the patient directions of the image's rows and columns) and ImageLaterality R (a right scapula).
Patient name and id are placeholders.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def _letters(direction) -> str:
    names = (("L", "R"), ("P", "A"), ("H", "F"))
    d = np.asarray(direction, dtype=float)
    return "".join(names[i][0 if d[i] > 0 else 1] for i in np.argsort(-np.abs(d)) if abs(d[i]) > 1e-3)


def write(path: Path, image: np.ndarray, view, *, bits: int = 14) -> None:
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import (
        DigitalXRayImageStorageForPresentation,
        ExplicitVRLittleEndian,
        JPEG2000Lossless,
        generate_uid,
    )

    top = (1 << bits) - 1
    lo, hi = np.percentile(image, [0.0, 100.0])
    stored = np.clip(np.rint((image - lo) / (hi - lo) * top), 0, top).astype(np.uint16)
    stored = (top - stored).astype(np.uint16)  # MONOCHROME1: bright bone is stored low
    w_lo, w_hi = np.percentile(stored, [0.1, 99.0])
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = DigitalXRayImageStorageForPresentation
    meta.MediaStorageSOPInstanceUID = generate_uid(entropy_srcs=[str(path.resolve())])
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.Modality, ds.PatientName, ds.PatientID = "DX", "Simulated^Patient", "sim-0001"
    ds.PresentationIntentType, ds.BodyPartExamined, ds.ImageLaterality = "FOR PRESENTATION", "SHOULDER", "R"
    ds.Rows, ds.Columns = stored.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME1"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, bits, bits - 1, 0
    ds.PresentationLUTShape = "INVERSE"
    ds.WindowCenter, ds.WindowWidth = f"{(w_lo + w_hi) / 2:.1f}", f"{w_hi - w_lo:.1f}"
    ds.DistanceSourceToDetector = f"{view.source_to_detector:g}"
    ds.DistanceSourceToPatient = f"{view.source_to_isocenter:g}"
    ds.ImagerPixelSpacing = [f"{view.pixel_spacing:g}"] * 2
    angle = float(view.meta.get("angle_deg", np.nan)) % 360.0
    position = {0.0: "AP", 90.0: "RL", 180.0: "PA", 270.0: "LL"}.get(angle)
    if position:
        ds.ViewPosition = position
    # the world directions of increasing column and row at the isocentre
    h, M = view.P[:, 3], view.P[:, :3]
    J = (M[:2] * h[2] - np.outer(h[:2], M[2])) / h[2] ** 2
    Jinv = np.linalg.pinv(J)
    ds.PatientOrientation = [_letters(Jinv[:, 0]), _letters(Jinv[:, 1])]
    ds.PixelData = stored.tobytes()
    ds.compress(JPEG2000Lossless, stored)
    ds.save_as(path, enforce_file_format=True)


def main() -> None:
    from probscap.core.geometry import load_views

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sample", type=Path, help="a sample folder of probscap simulate (NAME.npy, views.json)")
    parser.add_argument("--out", type=Path, required=True, help="folder for NAME.dcm")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for view in load_views(args.sample / "views.json"):
        write(args.out / f"{view.name}.dcm", np.load(args.sample / f"{view.name}.npy").astype(np.float64), view)
        print(f"wrote {args.out / (view.name + '.dcm')}")


if __name__ == "__main__":
    main()
