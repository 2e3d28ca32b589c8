"""A global-threshold contour detector: the scapula is what is brighter than ``level``.

Useful for the binary silhouette images of the dissertation; it shows how a
third party writes a probscap plugin with its own parameters.
"""

from dataclasses import dataclass

import numpy as np

from probscap.params import option
from probscap.core.contours import Contours, normalize_image
from probscap.plugins.contours.base import ContourDetector


@dataclass(frozen=True)
class ThresholdParams:
    level: float = option(0.5, help="threshold as a fraction of the image's robust range", check=lambda v: None if 0 < v < 1 else "must lie in (0, 1)")
    min_area: float = option(20.0, help="ignore regions smaller than this, px²", check=lambda v: None if v >= 0 else "must be >= 0")


class ThresholdContours(ContourDetector):
    name = "threshold"
    description = "global threshold of the normalised image, then sub-pixel marching squares"
    Params = ThresholdParams

    def _detect(self, image, view):
        mask = normalize_image(image) > self.params.level
        return Contours.from_mask(mask, min_area=self.params.min_area, method=self.name)
