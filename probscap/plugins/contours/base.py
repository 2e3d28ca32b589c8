"""The contour-detector interface: ``detect(image, view) -> Contours``.

A detector finds the outer silhouette of the bone in one X-ray image and
returns it as closed sub-pixel polylines in (u, v) pixels (u = column,
v = row, pixel centres at integer indices) with outward unit normals, plus
the binary mask of the pixels it judged to be bone. Every detector is a
:class:`ContourDetector` plugin in the ``probscap.contours`` entry-point
group, chosen by name in the ``[contours]`` table of the config.

Bad images (wrong shape or dtype, empty, constant, not finite) raise
:class:`~probscap.errors.InputError` from :func:`check_image` before any
OpenCV or torch code runs. An image in which nothing is found gives
:meth:`Contours.empty` and a :class:`NoContourWarning`; so does a mask that
fails the checks of :mod:`probscap.core.contour_checks` (fragmented,
cut by the image border, or far from the expected area or shape), with its
numbers, and the contours are returned with those numbers in
``Contours.checks``.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from probscap.core.contours import (
    DEFAULT_ERROR_CORRELATION_PX,
    DEFAULT_ERROR_SD_PX,
    Contours,
    check_image,
    check_view_shape,
)
from probscap.errors import NoContourWarning, SuspectContourWarning
from probscap.plugins.base import Plugin

__all__ = ["ContourDetector", "object_pixel_mm"]


def object_pixel_mm(view) -> float:
    """The pixel size (mm) at the object of ``view`` (at its isocentre), by which detectors convert their sizes in mm.

    1 without a view: the image's pixels are then read as 1 mm at the object.
    """
    return 1.0 if view is None else view.mm_per_pixel()


class ContourDetector(Plugin):
    """Base of contour-detector plugins (group ``probscap.contours``).

    Subclasses implement :meth:`_detect` on a validated float64 image; the
    public :meth:`detect` validates, calls it and warns when nothing is found.
    """

    #: Whether ``detect`` requires the image to have ``view.image_shape``.
    same_view: bool = True
    #: The detector's contour error about the true silhouette, written onto every Contours it returns
    #: (``[inference]`` uses it when its ``silhouette_sd_mm`` / ``silhouette_correlation_mm`` are not
    #: given): the RMS signed offset (px) and the correlation length along the contour (px), measured on
    #: held-out simulated images by ``benchmarks/contour_error.py`` (docs/inference.md). Generous
    #: defaults; subclasses set their own.
    error_sd_px: float = DEFAULT_ERROR_SD_PX
    error_correlation_px: float = DEFAULT_ERROR_CORRELATION_PX

    def error_model(self) -> tuple[float, float]:
        """The error model written onto every contour this detector returns: (SD, correlation length), px.

        The class's ``error_sd_px`` and ``error_correlation_px``; a detector whose
        error depends on its settings (the ``unet``'s weights file) says so here.
        """
        return float(self.error_sd_px), float(self.error_correlation_px)

    def detect(self, image, view=None, *, expected=None, checks=None) -> Contours:
        """Find the outer silhouette of the bone.

        Parameters
        ----------
        image : array_like of shape (rows, cols), bool, integer or floating
            One grayscale X-ray image (any intensity scale).
        view : View, optional
            The view the image was taken in; when given, its ``image_shape``
            must match the image (for same-view detectors), and its pixel
            size at the isocentre converts the detector's sizes in mm to
            pixels (without one, a pixel is taken as 1 mm at the object).
        expected : ExpectedSilhouette or ndarray of shape (rows, cols), bool, optional
            The projection the bone should roughly have in this view (e.g. the
            shape model's mean, :meth:`ExpectedSilhouette.from_mesh`); enables
            the area and shape checks.
        checks : CheckParams, optional
            Thresholds of the checks (:mod:`probscap.core.contour_checks`).

        Returns
        -------
        Contours
            Carrying this detector's error model (:meth:`error_model`) and
            what the checks found (``checks``);
            empty, with a :class:`NoContourWarning`, when no bone is found; with
            a :class:`SuspectContourWarning` that gives the numbers when the
            mask fails a check.
        """
        img = check_image(image)
        if self.same_view:
            check_view_shape(img, view)
        contours = self._detect(img, view).with_error_model(*self.error_model())
        where = f" in view {view.name!r}" if view is not None else ""
        if contours.is_empty:
            warnings.warn(
                f"{self.name}: no bone contour found{where}; returning empty Contours", NoContourWarning, stacklevel=2
            )
            return contours
        from probscap.core.contour_checks import ExpectedSilhouette, check_silhouette

        if expected is not None and not isinstance(expected, ExpectedSilhouette):
            expected = ExpectedSilhouette(np.asarray(expected, dtype=bool))
        result = check_silhouette(contours.mask, expected=expected, params=checks)
        if result.problems:
            warnings.warn(
                f"{self.name}: the contour found{where} is suspect: " + "; ".join(result.problems),
                SuspectContourWarning,
                stacklevel=2,
            )
        return dataclasses.replace(contours, checks=result.to_dict())

    def _detect(self, image: np.ndarray, view) -> Contours:  # pragma: no cover - abstract
        raise NotImplementedError
