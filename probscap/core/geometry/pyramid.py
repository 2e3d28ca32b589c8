"""Resolution pyramids: images binned by whole factors, and the factor that brings a pixel to a size at the object.

A level of factor ``f`` averages ``f`` x ``f`` blocks of pixels; its pixel
``(u', v')`` is centred at full-resolution ``(f u' + (f - 1) / 2, f v' + (f - 1) / 2)``,
which :meth:`~probscap.core.geometry.view.View.binned` builds into the
level's projection, so points project onto a level exactly as onto the
image it was binned from.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from probscap.errors import InputError

__all__ = ["binning_factor", "bin_image", "pyramid_factors"]


def binning_factor(mm_per_px: float, target_mm: float) -> int:
    """The largest whole factor ``f`` with ``f * mm_per_px <= target_mm`` (at least 1; 1 when ``target_mm`` is 0).

    Parameters
    ----------
    mm_per_px : float
        Pixel size at the object, mm.
    target_mm : float
        Wanted pixel size of the level, mm (0: full resolution).
    """
    if not (np.isfinite(mm_per_px) and mm_per_px > 0):
        raise InputError(f"parameter `mm_per_px` must be a finite number > 0, got {mm_per_px!r}")
    if target_mm <= 0:
        return 1
    return max(1, int(math.floor(target_mm / mm_per_px * (1.0 + 1e-9))))


def pyramid_factors(mm_per_px: float, levels_mm: Iterable[float]) -> list[int]:
    """Binning factors (coarsest first, each > 1, strictly decreasing) for the pixel sizes ``levels_mm`` (mm).

    Levels at or finer than the image's own pixels, and levels that repeat a
    factor, are dropped: the full resolution (factor 1) is not among them.
    """
    out: list[int] = []
    for mm in sorted((float(x) for x in levels_mm), reverse=True):
        f = binning_factor(mm_per_px, mm)
        if f > 1 and (not out or f < out[-1]):
            out.append(f)
    return out


def bin_image(image: np.ndarray, factor: int) -> np.ndarray:
    """The image averaged over ``factor`` x ``factor`` blocks (edge rows and columns replicated to fill the last block).

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float or bool
    factor : int >= 1

    Returns
    -------
    ndarray of shape (ceil(rows / factor), ceil(cols / factor)), float64
        (the image itself, as float64, for factor 1).
    """
    f = int(factor)
    if f < 1 or f != factor:
        raise InputError(f"parameter `factor` must be a positive integer, got {factor!r}")
    a = np.asarray(image)
    if a.ndim != 2:
        raise InputError(f"parameter `image` must be 2-dimensional, got shape {a.shape}")
    if f == 1:
        return a.astype(np.float64, copy=False)
    rows, cols = a.shape
    R, C = -(-rows // f), -(-cols // f)
    if (R * f, C * f) != (rows, cols):
        a = np.pad(a, ((0, R * f - rows), (0, C * f - cols)), mode="edge")
    if a.dtype == bool:  # a mask: count in integers (a fraction of each block)
        return a.reshape(R, f, C, f).sum(axis=(1, 3), dtype=np.int64) / float(f * f)
    return a.astype(np.float64, copy=False).reshape(R, f, C, f).mean(axis=(1, 3))
