"""``probscap.reconstruct``: a config (file, mapping or Config) becomes the model, detector and correspondence of
:func:`~probscap.core.pipeline.fit`."""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from probscap.core.contours import Contours
from probscap.core.pipeline import Reconstruction, fit
from probscap.core.shape import LowRankGP
from probscap.errors import InputError, ProbscapError
from probscap.workflows.config import Config, as_config, model_from_config

__all__ = ["reconstruct"]


def reconstruct(
    images: Mapping[str, np.ndarray],
    views,
    config: Config | str | Mapping | None = None,
    *,
    landmarks2d: Mapping | None = None,
    landmarks3d: Mapping | None = None,
    model: LowRankGP | None = None,
    contours: Mapping[str, Contours] | None = None,
    progress: bool = False,
) -> Reconstruction:
    """Reconstruct a bone from calibrated images: the shape posterior, its mean mesh and uncertainty.

    Parameters
    ----------
    images : dict of str to ndarray of shape (rows, cols)
        One grayscale image per view, by view name (any intensity scale).
    views : dict of str to View, or list of View
        The calibrated views (names as the keys of ``images``).
    config : Config, path, dict or None
        ``[model]``, ``[contours]``, ``[correspondence]`` and
        ``[reconstruct]`` are used (defaults when None).
    landmarks2d : dict of str to dict of str to ndarray of shape (2,), optional
        View name -> landmark id -> (u, v) px.
    landmarks3d : dict of str to ndarray of shape (3,), optional
        Landmark id -> mm, when known in 3D directly.
    model : LowRankGP, optional
        The prior (the config's ``[model]`` when not given).
    contours : dict of str to Contours, optional
        Contours already detected (the ``[contours]`` plugin is not run then).
    progress : bool
        Print one line per round to stderr.

    Returns
    -------
    Reconstruction
        With ``config`` set to the effective configuration (plain tables).
    """
    t0 = time.perf_counter()
    cfg = as_config(config)
    correspondence = cfg.correspondence.create()
    detector, detector_error = None, None
    if contours is None:
        try:
            detector = cfg.contours.create()
        except ProbscapError as exc:  # e.g. missing weights: fatal only when the correspondence needs contours
            if correspondence.needs_contours:
                raise
            detector_error = str(exc)
    t = time.perf_counter()
    if model is None:
        model = model_from_config(cfg)
    elif not isinstance(model, LowRankGP):
        raise InputError(f"parameter `model` must be a LowRankGP (probscap.load_model), got {type(model).__name__}")
    t_model = time.perf_counter() - t
    rec = fit(
        images,
        views,
        model,
        detector,
        correspondence,
        cfg.reconstruct,
        landmarks2d=landmarks2d,
        landmarks3d=landmarks3d,
        contours=contours,
        progress=progress,
    )
    if detector_error is not None:
        rec.diagnostics["contour_method"] = cfg.contours.method
        rec.diagnostics["contour_errors"] = dict.fromkeys(rec.views, detector_error)
    rec.timings["model"] = t_model
    rec.timings["total"] = time.perf_counter() - t0
    rec.config = cfg.to_mapping()
    return rec
