"""Contour detectors (entry-point group ``probscap.contours``): ``canny``, ``sobel`` and ``unet``.

Each finds the outer silhouette of the bone in an X-ray image:
``detector.detect(image, view) -> Contours`` (:class:`probscap.core.contours.Contours`).
See :mod:`probscap.plugins.contours.base`.
"""

from probscap.plugins.contours.base import ContourDetector

__all__ = ["ContourDetector"]
