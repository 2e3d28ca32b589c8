"""The ray walk shared by the ``numpy`` and ``opencl`` renderers.

Both renderers integrate the trilinear interpolant of a volume (zero
outside) along each pixel ray by the same rule, so they differ only by
float32 rounding:

- the view's *dominant axis* ``a`` is the volume axis most parallel to the
  central ray;
- a ray is sampled where it crosses the planes ``i_a = j / m`` (integer
  ``j``), i.e. on every slice of that axis (``m = 1``, Joseph's method:
  P. M. Joseph, "An improved algorithm for reprojecting rays through pixel
  images", IEEE TMI 1(3), 192-196, 1982; the trilinear sample on a slice is
  a bilinear one) or ``m`` times per slice so that samples lie at most
  ``step`` mm apart;
- the samples inside the support of the interpolant are summed and
  multiplied by the ray length between two planes, ``spacing_a / (m
  |cos|)``.

This is the trapezoid rule on a grid fixed to the volume, exact (to
rounding) for a parallel beam along a volume axis, where it is the sum
along that axis; otherwise its error falls with the square of the sample
distance.
"""

from __future__ import annotations

import numpy as np

from probscap.backends.base import RayGrid, slab_interval

__all__ = ["aligned_axis", "dominant_axis", "walk_ranges"]


def aligned_axis(e: np.ndarray) -> int | None:
    """The volume axis a parallel beam runs along (index-space direction ``e`` (3,)), or None when it runs along none."""
    a = int(np.argmax(np.abs(e)))
    others = np.delete(np.abs(e), a)
    if np.all(others <= 1e-12 * abs(e[a])):
        return a
    return None


def dominant_axis(grid: RayGrid, rows: int, cols: int) -> int:
    """The volume axis most parallel to the central ray of the view."""
    _, e = grid.rays(np.array([(cols - 1) / 2.0]), np.array([(rows - 1) / 2.0]))
    return int(np.argmax(np.abs(e[0])))


def walk_ranges(o: np.ndarray, e: np.ndarray, shape, axis: int, step: float | None, *, forward_only: bool):
    """Per ray: the first and last plane index ``j`` (inclusive), the planes per slice ``m`` and the length per sample (mm).

    Parameters
    ----------
    o, e : ndarray of shape (K, 3)
        Ray start points and index-space steps per world mm (see RayGrid).
    shape : tuple of 3 int
        Volume shape.
    axis : int
        The walk's axis.
    step : float or None
        Largest distance between samples, mm; None for one sample per slice.
    forward_only : bool
        Perspective rays: only ``t >= 0``.

    Returns
    -------
    j0, j1 : ndarray of shape (K,), int64
        Plane range (empty where ``j1 < j0``).
    m : ndarray of shape (K,), int64
    length : ndarray of shape (K,), float64, mm
    """
    n = np.asarray(shape, dtype=float)
    ea = e[:, axis]
    with np.errstate(divide="ignore"):
        w = 1.0 / np.abs(ea)  # world mm between two slices along this ray
    if step is None:
        m = np.ones(len(o), dtype=np.int64)
    else:
        m = np.maximum(1, np.ceil(w / float(step) - 1e-6)).astype(np.int64)
    t0, t1 = slab_interval(o, e, -np.ones(3), n, forward_only=forward_only)
    s0 = o[:, axis] + t0 * ea
    s1 = o[:, axis] + t1 * ea
    lo, hi = np.minimum(s0, s1), np.maximum(s0, s1)
    ok = (t1 > t0) & np.isfinite(w)
    j0 = np.where(ok, np.ceil(lo * m), 0).astype(np.int64)
    j1 = np.where(ok, np.floor(hi * m), -1).astype(np.int64)
    return j0, j1, m, np.where(ok, w / m, 0.0)
