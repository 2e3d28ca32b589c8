"""``sobel``: thresholded Sobel gradient magnitude, filled and refined to sub-pixel silhouette contours."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from probscap.plugins.contours import _edges

__all__ = ["SobelContours", "SobelParams"]


@dataclass(frozen=True)
class SobelParams(_edges.EdgeParams):
    """Parameters of the ``sobel`` detector (pixels above the high threshold seed edges that grow through pixels
    above the low one)."""


class SobelContours(_edges.EdgeDetector):
    """Sobel gradient magnitude (OpenCV) with a two-level threshold -> filled regions -> sub-pixel outer contours.

    Unlike ``canny`` there is no non-maximum suppression: the band of pixels
    above threshold, a few pixels wide, is thinned morphologically to its
    centre line, and the sub-pixel step finds the ridge of the magnitude
    near it. Thresholds are automatic by default as for ``canny``, at a
    quarter (not a tenth) of the contrast step's peak gradient, since without
    non-maximum suppression a low threshold lets noise into the band.
    """

    name = "sobel"
    description = "Sobel gradient magnitude (OpenCV) thresholded, filled and refined to sub-pixel silhouette contours"
    url = "https://docs.opencv.org/4.x/d4/d86/group__imgproc__filter.html"
    Params = SobelParams
    auto_fraction = 0.25

    def _edges(self, du, dv, magnitude, low, high):
        from scipy import ndimage
        from skimage.morphology import thin

        labels, n = ndimage.label(magnitude >= low, structure=np.ones((3, 3), dtype=bool))
        strong = np.zeros(n + 1, dtype=bool)
        strong[np.unique(labels[magnitude >= high])] = True
        strong[0] = False
        return thin(strong[labels])
