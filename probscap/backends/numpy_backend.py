"""The ``numpy`` renderer: vectorised ray walking through a voxel volume with trilinear sampling.

Every ray is sampled where it crosses the slices of the view's dominant
volume axis (once per slice by default, Joseph's method, or often enough
that samples lie at most ``step`` mm apart) and the trilinear interpolant's
samples are summed times the ray length between them
(:mod:`probscap.backends._walk`, shared with the ``opencl`` renderer).
All rays of a chunk advance together, one sample each per step: four
gathers from a zero-padded copy of the volume's support and a bilinear
blend on the slice (eight and a linear blend between two slices with a
``step``), so the Python loop runs once per sample along the longest ray,
not once per ray or per sample. The error falls as the square of the
sample distance.

Where the geometry allows, the integral is computed exactly and faster:
for a parallel view whose beam runs along a volume axis, the integral of
the trilinear interpolant along every ray is ``spacing`` times the sum of
the voxel column, bilinearly interpolated between columns (the hat
functions of linear interpolation each integrate to one voxel), so the
image is a sum along that axis followed by one bilinear resampling. The
walk gives the same numbers; ``exact_axis_aligned = false`` forces it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from probscap.backends._walk import aligned_axis, dominant_axis, support_box, walk_ranges
from probscap.backends.base import RayGrid, Renderer, ray_grid
from probscap.params import Params, option

if TYPE_CHECKING:
    from probscap.core.geometry.view import View
    from probscap.core.scene.volume import Volume

__all__ = ["NumpyRenderer", "NumpyParams"]


def _positive_or_none(v: float | None) -> str | None:
    return None if v is None or v > 0 else "must be > 0 (mm), or absent for one sample per slice"


@dataclass(frozen=True)
class NumpyParams(Params):
    step: float | None = option(
        None,
        help="largest distance between samples along a ray, mm (default: one sample per "
        "slice of the dominant axis, Joseph's method)",
        check=_positive_or_none,
    )
    exact_axis_aligned: bool = option(
        True,
        help="integrate parallel views along a volume axis exactly by a sum along "
        "the axis (the walk gives the same numbers, slower)",
    )
    chunk_samples: int = option(
        262_144,
        help="rays walked at once, each with one sample in flight (bounds the memory: about 300 bytes per ray, "
        "plus a copy of the volume around its non-zero voxels)",
        check=lambda v: None if v >= 1000 else "must be >= 1000",
    )


class NumpyRenderer(Renderer):
    name = "numpy"
    description = "vectorised trilinear ray walk through voxel volumes (Joseph; exact for axis-aligned parallel views)"
    url = "docs/scenes.md#renderers"
    accepts = ("volume",)
    Params = NumpyParams

    def _render_volume(self, volume: Volume, view: View) -> np.ndarray:
        rows, cols = view.image_shape
        grid = ray_grid(view, volume)
        if self.params.exact_axis_aligned and grid.parallel:
            axis = aligned_axis(grid.e0)
            if axis is not None:
                return _axis_sum_image(volume, grid, axis, rows, cols)
        axis = dominant_axis(grid, rows, cols)
        step = None if self.params.step is None else float(self.params.step)
        return _walk_image(volume.data, grid, axis, rows, cols, step, int(self.params.chunk_samples))


def _walk_image(
    data: np.ndarray, grid: RayGrid, axis: int, rows: int, cols: int, step: float | None, chunk: int
) -> np.ndarray:
    """The walk of :mod:`probscap.backends._walk`, all rays of a chunk advancing one sample per iteration.

    Rays are sorted by their number of samples (longest first, pixel order
    within equal counts), so the rays still walking are always a prefix of
    the arrays. A sample is the bilinear interpolant of one slice (one sample
    per slice) or the linear interpolation between two slices' (``step``),
    from four (eight) gathers in a zero-padded copy of the volume's support.

    Parameters
    ----------
    data : ndarray of shape (I, J, K), float32 or float64
    grid : RayGrid
        The view's rays in ``data``'s index space.
    axis : int
        The walk axis.
    rows, cols : int
    step : float or None
        Largest distance between samples, mm (None: one per slice).
    chunk : int
        Rays walked at once.

    Returns
    -------
    ndarray of shape (rows, cols), float64
    """
    out = np.zeros(rows * cols)
    box = support_box(data)
    if box is None:
        return out.reshape(rows, cols)
    lo, hi = box
    # the support, zero-padded by one voxel below and two above: index coordinate x sits at padded x - lo
    first, last = (lo + 1).astype(np.int64), (hi - 1).astype(np.int64)
    core = data[first[0] : last[0] + 1, first[1] : last[1] + 1, first[2] : last[2] + 1]
    padded = np.zeros(tuple(n + 3 for n in core.shape), dtype=data.dtype)
    padded[1:-2, 1:-2, 1:-2] = core
    flat = padded.ravel()
    strides = (padded.shape[1] * padded.shape[2], padded.shape[2], 1)
    ax_c, ax_b = [k for k in range(3) if k != axis]
    sa, sc, sb = strides[axis], strides[ax_c], strides[ax_b]
    # the four corners of a bilinear sample as shifted views: corner (dc, db) of index i is view[i]
    lower = (flat, flat[sb:], flat[sc:], flat[sc + sb :])
    upper = (flat[sa:], flat[sa + sb :], flat[sa + sc :], flat[sa + sc + sb :])
    for start in range(0, rows * cols, chunk):
        pix = np.arange(start, min(start + chunk, rows * cols))
        v, u = np.divmod(pix, cols)
        o, e = grid.rays(u.astype(float), v.astype(float))
        j0, j1, m, length = walk_ranges(o, e, data.shape, axis, step, forward_only=not grid.parallel, box=box)
        count = j1 - j0 + 1
        hit = np.flatnonzero(count > 0)
        if len(hit) == 0:
            continue
        order = hit[np.argsort(-count[hit], kind="stable")]
        o, e, j0, m, count = o[order], np.asarray(e)[order], j0[order], m[order], count[order]
        ea = e[:, axis]
        rc, rb = e[:, ax_c] / ea, e[:, ax_b] / ea  # in-slice index units per index unit along the axis
        c0 = o[:, ax_c] - o[:, axis] * rc - lo[ax_c]  # padded in-slice coordinates at index 0 of the axis
        b0 = o[:, ax_b] - o[:, axis] * rb - lo[ax_b]
        walking = -count  # ascending: rays with count > q are the first searchsorted(walking, -q) ones
        acc = np.zeros(len(order))
        for q in range(int(count[0])):
            n = int(np.searchsorted(walking, -q, side="left"))
            j = j0[:n] + q
            if step is None:  # on the slice j
                s = j.astype(np.float64)
                base = (j - int(lo[axis])) * sa
                frac_a = None
            else:  # between the slices below and above j / m
                s = j / m[:n]
                pos = s - lo[axis]
                slab = pos.astype(np.int64)  # >= 0 up to rounding, where truncation is floor
                frac_a = pos - slab
                base = slab * sa
            c = c0[:n] + s * rc[:n]
            b = b0[:n] + s * rb[:n]
            ic, ib = c.astype(np.int64), b.astype(np.int64)
            idx = base + ic * sc + ib * sb
            fc, fb = c - ic, b - ib
            val = _bilinear(lower, idx, fc, fb)
            if frac_a is not None:
                val += frac_a * (_bilinear(upper, idx, fc, fb) - val)
            acc[:n] += val
        out[pix[order]] = acc * length[order]
    return out.reshape(rows, cols)


def _bilinear(corners: Sequence[np.ndarray], idx: np.ndarray, fc: np.ndarray, fb: np.ndarray) -> np.ndarray:
    """Bilinear samples (K,) float64 from the four corner views at flat indices ``idx`` (K,).

    ``fc``, ``fb`` (K,) are the fractions along the slower and the faster in-slice axis.
    """
    v00, v01, v10, v11 = (np.take(f, idx).astype(np.float64, copy=False) for f in corners)
    v0 = v00 + fb * (v01 - v00)
    v1 = v10 + fb * (v11 - v10)
    return v0 + fc * (v1 - v0)


def _axis_sum_image(volume: Volume, grid: RayGrid, axis: int, rows: int, cols: int) -> np.ndarray:
    from scipy.ndimage import map_coordinates

    # world mm per index unit along the axis is 1 / |e[axis]| (e is per world mm)
    column = volume.data.sum(axis=axis, dtype=np.float64) / abs(grid.e0[axis])
    vv, uu = np.mgrid[0:rows, 0:cols]
    o, _ = grid.rays(uu.ravel().astype(float), vv.ravel().astype(float))
    keep = [a for a in range(3) if a != axis]
    vals = map_coordinates(column, o[:, keep].T, order=1, mode="grid-constant", cval=0.0, prefilter=False)
    return vals.reshape(rows, cols)
