"""The correspondence interface: contours and landmarks in calibrated views -> observations for the GP posterior.

A correspondence plugin (group ``probscap.correspondence``) looks at what
was found in the images (the contours of every view, 2D landmarks when
there are some), the views' calibration and the current shape model (the
posterior so far, already in the world frame) and says which model
vertices lie where, with what noise: an
:class:`~probscap.core.observations.Observations`. The pipeline
(:func:`probscap.core.pipeline.fit`) conditions the prior on them.

Plugins whose observations depend on the current model (``iterative =
True``: matching the model's silhouette to the contours) are asked again
after every update of the posterior and the pose; the others once.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from probscap.core.observations import Observations
from probscap.errors import InputError
from probscap.plugins.base import Plugin

if TYPE_CHECKING:
    from probscap.core.shape.gp import LowRankGP

__all__ = ["Correspondence", "check_contours"]


class Correspondence(Plugin):
    """Base of correspondence plugins.

    Subclasses implement :meth:`observe` and say, for their current
    parameters, whether the observations depend on the current model
    (``iterative``), whether they look at the contours (``needs_contours``)
    and whether they need landmarks from the caller (``needs_landmarks``).
    """

    @property
    def iterative(self) -> bool:
        """Whether the observations depend on the current model (the pipeline asks again after each update)."""
        return False

    @property
    def needs_contours(self) -> bool:
        """Whether :meth:`observe` uses the contours (so an empty one is an error)."""
        return True

    @property
    def needs_landmarks(self) -> bool:
        """Whether :meth:`observe` needs 2D (or 3D) landmarks from the caller."""
        return False

    def observe(
        self,
        contours: Mapping,
        views: Mapping,
        model: LowRankGP,
        *,
        landmarks2d: Mapping | None = None,
        landmarks3d: Mapping | None = None,
        pose: np.ndarray | None = None,
        state: dict | None = None,
    ) -> Observations:
        """Observations of the model's vertices.

        Parameters
        ----------
        contours : dict of str to Contours
            The detected silhouette of every view, by view name.
        views : dict of str to View
            The calibrated views, by name.
        model : LowRankGP
            The current model (prior or posterior) in the world frame; its
            mean is the current estimate of the shape.
        landmarks2d : dict of str to dict of str to ndarray of shape (2,), optional
            View name -> landmark id -> (u, v) px.
        landmarks3d : dict of str to ndarray of shape (3,), optional
            Landmark id -> mm, when landmarks are known in 3D directly.
        pose : ndarray of shape (4, 4), optional
            The current model-to-world transform (for the record).
        state : dict, optional
            Scratch space that persists over the rounds of one
            reconstruction (the pipeline passes the same dict every round),
            for choices that should stay put, such as which vertices
            represent the contour.

        Returns
        -------
        Observations
        """
        raise NotImplementedError  # pragma: no cover - abstract


def check_contours(contours: Mapping, views: Mapping, *, plugin: str) -> None:
    """Raise :class:`InputError` unless every view has non-empty contours."""
    for name in views:
        c = contours.get(name)
        if c is None:
            raise InputError(
                f"{plugin}: no contours were given for view {name!r}; detect them first (a [contours] "
                f"plugin) or drop the view"
            )
        if c.is_empty:
            raise InputError(
                f"{plugin}: no contour of the bone was found in view {name!r}; check the image of that view, "
                "or choose another [contours] method or its thresholds"
            )
