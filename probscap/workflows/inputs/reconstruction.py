"""The inputs of a reconstruction: images (PNG, TIFF, JPEG, .npy or DICOM) and their views (a views file, or the
DICOM tags)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probscap.errors import InputError
from probscap.workflows.inputs.dicom import is_dicom, read_radiograph

__all__ = ["read_image", "ReconstructionInputs", "read_inputs", "write_geometry_report"]


def read_image(path) -> np.ndarray:
    """A grayscale image (rows, cols) from a PNG/TIFF/JPEG (any bit depth), a .npy or a DICOM radiograph.

    A DICOM file is read by :func:`~probscap.workflows.inputs.dicom.read_radiograph`
    (LUTs applied, bone bright, [0, 1]).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such image file")
    if is_dicom(p):
        return read_radiograph(p).image
    if p.suffix.lower() == ".npy":
        try:
            img = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(f"{p}: not a numpy .npy image: {exc}") from exc
    else:
        import cv2

        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{p}: OpenCV cannot read this image; give a PNG, TIFF, JPEG, DICOM or .npy file")
    if img.ndim == 3 and p.suffix.lower() == ".npy":
        raise InputError(
            f"{p}: a 3-dimensional array of shape {img.shape}; give the grayscale X-ray as a "
            "2-dimensional (rows, cols) array (for a colour or multi-channel image, convert it to one "
            "channel first)"
        )
    if img.ndim == 3:
        raise InputError(f"{p}: a colour image ({img.shape[2]} channels); give the grayscale X-ray (convert it first)")
    if img.ndim != 2:
        raise InputError(f"{p}: expected a 2-dimensional grayscale image, got shape {img.shape}")
    return img


@dataclass
class ReconstructionInputs:
    """Images and views paired by view name, with where the views came from.

    Attributes
    ----------
    images : dict of str to ndarray of shape (rows, cols)
    views : dict of str to View
    radiographs : dict of str to Radiograph
        The DICOM inputs (a subset of the views).
    nominal : bool
        The views were built from the DICOM tags (no views file).
    report : dict
        JSON-able: files, each radiograph's metadata and, for nominal views,
        their provenance and what their uncertainty costs in 3D.
    """

    images: dict
    views: dict
    radiographs: dict = field(default_factory=dict)
    nominal: bool = False
    report: dict = field(default_factory=dict)


def read_inputs(
    image_files: dict, *, views_file=None, angles: dict | None = None, cost: bool = True, cost_trials: int = 200, rng=0
) -> ReconstructionInputs:
    """Read the images and their views.

    Parameters
    ----------
    image_files : dict of str to path
        View name -> image file (PNG, TIFF, JPEG, .npy or DICOM).
    views_file : path, optional
        A views JSON file; it wins over the DICOM tags. Without it every
        image must be a DICOM radiograph whose tags place its view
        (:func:`~probscap.workflows.inputs.geometry.nominal_views`).
    angles : dict of str to float, optional
        View name -> degrees about the superior axis, for nominal views.
    cost : bool
        For nominal views, also compute what their uncertainty costs in 3D
        (:func:`~probscap.workflows.inputs.geometry.nominal_geometry_cost`).
    cost_trials : int
    rng : int or Generator
        Seed of that computation.
    """
    from probscap.core.geometry.view import load_views
    from probscap.core.pipeline import check_view_names
    from probscap.workflows.inputs.geometry import nominal_geometry_cost, nominal_views

    image_files = {str(k): str(v) for k, v in image_files.items()}

    def read_all():
        rads = {
            name: read_radiograph(path) for name, path in image_files.items() if Path(path).is_file() and is_dicom(path)
        }
        imgs = {name: (rads[name].image if name in rads else read_image(path)) for name, path in image_files.items()}
        return rads, imgs, {"images": image_files, "radiographs": {name: r.meta for name, r in rads.items()}}

    if views_file is not None:
        if angles:
            raise InputError(
                "--angle sets the angle of a view built from DICOM tags; with --views the views file "
                "gives every angle: drop one of them"
            )
        try:  # images pair up with the views by name, checked before any image is read
            views = check_view_names(image_files, load_views(views_file))
        except InputError as exc:
            raise InputError(f"{views_file}: {exc}") from exc
        radiographs, images, report = read_all()
        report["views"] = str(views_file)
        report["geometry"] = {"source": f"views file {views_file}"}
        return ReconstructionInputs(images, views, radiographs, False, report)
    radiographs, images, report = read_all()
    plain = [name for name in image_files if name not in radiographs]
    if plain:
        raise InputError(
            f"--image {plain[0]}={image_files[plain[0]]} is not a DICOM file, so its view cannot come from DICOM tags: "
            "give the views' calibration with --views FILE (probscap calibrate writes one)"
        )
    views = nominal_views(radiographs, angles)
    report["views"] = "nominal, from the DICOM tags"
    report["geometry"] = {
        "source": "nominal: built from the DICOM geometry tags, not calibrated",
        "views": {name: v.meta["nominal"] for name, v in views.items()},
        "uncertainty": nominal_geometry_cost(list(views.values()), trials=cost_trials, rng=rng) if cost else None,
    }
    return ReconstructionInputs(images, views, radiographs, True, report)


def write_geometry_report(inputs: ReconstructionInputs, out) -> Path | None:
    """For nominal views, append the geometry section to ``out/report.md`` (atomically); returns its path, or None."""
    from probscap._util.atomic import write_text
    from probscap.workflows.inputs.geometry import geometry_markdown

    if not inputs.nominal:
        return None
    path = Path(out) / "report.md"
    head = path.read_text(encoding="utf-8") if path.is_file() else ""
    text = geometry_markdown(list(inputs.views.values()), inputs.report["geometry"].get("uncertainty"))
    return write_text(path, head.rstrip("\n") + "\n\n" + text)
