"""Contour detectors (entry-point group ``probscap.contours``): ``canny``, ``sobel`` and ``unet``.

Each finds the outer silhouette of the scapula in an X-ray image:
``detector.detect(image, view) -> Contours``. See :mod:`probscap.plugins.contours.base`.
"""

from probscap.plugins.contours.base import ContourDetector, Contours, NoContourWarning, check_image

__all__ = ["ContourDetector", "Contours", "NoContourWarning", "check_image"]
