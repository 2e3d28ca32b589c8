"""Correspondence methods (entry-point group ``probscap.correspondence``): ``landmarks`` and ``epipolar``.

Each turns what was found in the views (contours, 2D landmarks) into
observations of model vertices for the GP posterior:
``plugin.observe(contours, views, model, landmarks2d=...) -> Observations``.
See :mod:`probscap.plugins.correspondence.base`.
"""

from probscap.plugins.correspondence.base import Correspondence

__all__ = ["Correspondence"]
