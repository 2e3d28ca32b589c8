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

Rays are clipped to the support of the interpolant: the box one voxel
around the non-zero voxels (:func:`support_box`), not the whole volume.
The samples this drops are zero, so the sums are the same; a bone in a
large box, or a sphere in the benchmark's box, then costs only the rays
and slices that can meet it.
"""

from __future__ import annotations

import numpy as np

from probscap.backends.base import RayGrid, slab_interval

__all__ = ["aligned_axis", "dominant_axis", "support_box", "walk_ranges"]


def aligned_axis(e: np.ndarray) -> int | None:
    """The volume axis a parallel beam runs along (index-space direction ``e`` (3,)), or None when it runs along
    none."""
    a = int(np.argmax(np.abs(e)))
    others = np.delete(np.abs(e), a)
    if np.all(others <= 1e-12 * abs(e[a])):
        return a
    return None


def dominant_axis(grid: RayGrid, rows: int, cols: int) -> int:
    """The volume axis most parallel to the central ray of the view."""
    _, e = grid.rays(np.array([(cols - 1) / 2.0]), np.array([(rows - 1) / 2.0]))
    return int(np.argmax(np.abs(e[0])))


def support_box(data: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Index-space box ``[lo, hi]`` outside which the trilinear interpolant of ``data`` is zero.

    None where every voxel is zero.

    Parameters
    ----------
    data : ndarray of shape (I, J, K)

    Returns
    -------
    lo, hi : ndarray of shape (3,), float64, voxel index units
        One voxel beyond the first and last non-zero voxel along each axis
        (the whole volume gives ``-1`` and ``shape``).
    """
    nonzero = data != 0
    across_i = nonzero.any(axis=0)  # (J, K)
    lo, hi = np.empty(3), np.empty(3)
    for a, hits in enumerate((nonzero.any(axis=(1, 2)), across_i.any(axis=1), across_i.any(axis=0))):
        hit = np.flatnonzero(hits)
        if len(hit) == 0:
            return None
        lo[a], hi[a] = hit[0] - 1.0, hit[-1] + 1.0
    return lo, hi


def walk_ranges(
    o: np.ndarray,
    e: np.ndarray,
    shape: tuple[int, int, int],
    axis: int,
    step: float | None,
    *,
    forward_only: bool,
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per ray: the first and last plane index ``j`` (inclusive), the planes per slice ``m`` and the length per sample
    (mm).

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
    box : tuple of two ndarray of shape (3,), optional
        Clip to this index-space box (:func:`support_box`) instead of the
        whole volume's ``[-1, shape]``.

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
    lo, hi = (-np.ones(3), n) if box is None else box
    t0, t1 = slab_interval(o, e, np.asarray(lo, dtype=float), np.asarray(hi, dtype=float), forward_only=forward_only)
    s0 = o[:, axis] + t0 * ea
    s1 = o[:, axis] + t1 * ea
    lo, hi = np.minimum(s0, s1), np.maximum(s0, s1)
    ok = (t1 > t0) & np.isfinite(w)
    j0 = np.where(ok, np.ceil(lo * m), 0).astype(np.int64)
    j1 = np.where(ok, np.floor(hi * m), -1).astype(np.int64)
    return j0, j1, m, np.where(ok, w / m, 0.0)
