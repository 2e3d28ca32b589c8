"""``canny``: OpenCV's Canny edge detector, filled and refined to sub-pixel silhouette contours."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from probscap.plugins.contours import _edges

__all__ = ["CannyContours", "CannyParams"]


@dataclass(frozen=True)
class CannyParams(_edges.EdgeParams):
    """Parameters of the ``canny`` detector (thresholds apply to Canny's hysteresis)."""


class CannyContours(_edges.EdgeDetector):
    """Canny edges (OpenCV, L2 gradient, hysteresis) -> filled regions -> sub-pixel outer contours.

    Thresholds are automatic by default (see
    :func:`probscap.plugins.contours._edges.auto_thresholds`): a tenth of
    the peak gradient of the image's Otsu contrast step, above its noise floor.
    """

    name = "canny"
    description = "Canny edges (OpenCV) filled and refined to sub-pixel silhouette contours; automatic thresholds"
    url = "https://docs.opencv.org/4.x/dd/d1a/group__imgproc__feature.html"
    Params = CannyParams
    auto_fraction = 0.1

    def _edges(self, du, dv, magnitude, low, high):
        import cv2

        # Canny on our own derivatives (16-bit, scaled to use the range), so thresholds are per-px gradients
        scale = 30000.0 / max(float(np.abs(du).max()), float(np.abs(dv).max()), 1e-12)
        dx = np.round(du * scale).astype(np.int16)
        dy = np.round(dv * scale).astype(np.int16)
        return cv2.Canny(dx, dy, float(low * scale), float(high * scale), L2gradient=True) > 0
