"""Landmarks in images: validated (u, v) pixel positions per view."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from probscap.core.geometry.view import View
from probscap.errors import InputError

__all__ = ["landmark_pixels"]


def landmark_pixels(
    landmarks2d: Mapping | None, views: Mapping[str, View], ids: Iterable[str]
) -> dict[str, dict[str, np.ndarray]]:
    """Validated 2D landmarks: view -> id -> (u, v), only of ``ids``; raises for unknown views or points off the
    image."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for vname, lms in dict(landmarks2d or {}).items():
        if vname not in views:
            raise InputError(
                f"2D landmarks were given for view {vname!r}, which is not among the views "
                f"({', '.join(views)}); name them after a view"
            )
        view = views[vname]
        got = {}
        for lid, uv in dict(lms).items():
            if lid not in ids:
                continue
            try:
                p = np.asarray(uv, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                p = np.full(0, np.nan)
            if p.shape != (2,) or not np.all(np.isfinite(p)):
                raise InputError(
                    f"landmark {lid!r} in view {vname!r} must be two finite pixel coordinates (u, v), got {uv!r}"
                )
            if not view.contains(p[None])[0]:
                rows, cols = view.image_shape
                raise InputError(
                    f"landmark {lid!r} in view {vname!r} lies outside the image at (u, v) = ({p[0]:.1f}, {p[1]:.1f}); "
                    f"the image spans u in [-0.5, {cols - 0.5}] and v in [-0.5, {rows - 0.5}]: check the landmark "
                    f"file of that view"
                )
            got[str(lid)] = p
        out[vname] = got
    return out
