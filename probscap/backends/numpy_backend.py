"""The ``numpy`` renderer: vectorised ray walking through a voxel volume with trilinear sampling.

Every ray is sampled where it crosses the slices of the view's dominant
volume axis (once per slice by default, Joseph's method, or often enough
that samples lie at most ``step`` mm apart) and the trilinear interpolant's
samples are summed times the ray length between them
(:mod:`probscap.backends._walk`, shared with the ``opencl`` renderer;
``scipy.ndimage.map_coordinates`` with ``order=1`` and zero padding does
the sampling in C). The error falls as the square of the sample distance.

Where the geometry allows, the integral is computed exactly and faster:
for a parallel view whose beam runs along a volume axis, the integral of
the trilinear interpolant along every ray is ``spacing`` times the sum of
the voxel column, bilinearly interpolated between columns (the hat
functions of linear interpolation each integrate to one voxel), so the
image is a sum along that axis followed by one bilinear resampling. The
walk gives the same numbers; ``exact_axis_aligned = false`` forces it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from probscap.params import Params, option
from probscap.backends._walk import aligned_axis, dominant_axis, walk_ranges
from probscap.backends.base import Renderer, ray_grid

__all__ = ["NumpyRenderer", "NumpyParams"]


def _positive_or_none(v):
    return None if v is None or v > 0 else "must be > 0 (mm), or absent for one sample per slice"


@dataclass(frozen=True)
class NumpyParams(Params):
    step: float | None = option(None, help="largest distance between samples along a ray, mm (default: one sample per slice of the dominant axis, Joseph's method)", check=_positive_or_none)
    exact_axis_aligned: bool = option(True, help="integrate parallel views along a volume axis exactly by a sum along the axis (the walk gives the same numbers, slower)")
    chunk_samples: int = option(1_000_000, help="samples evaluated at once (bounds the memory: about 100 bytes per sample)", check=lambda v: None if v >= 1000 else "must be >= 1000")


class NumpyRenderer(Renderer):
    name = "numpy"
    description = "vectorised trilinear ray walk through voxel volumes (Joseph; exact for axis-aligned parallel views)"
    url = "docs/scenes.md#renderers"
    accepts = ("volume",)
    Params = NumpyParams

    def _render_volume(self, volume, view):
        rows, cols = view.image_shape
        grid = ray_grid(view, volume)
        if self.params.exact_axis_aligned and grid.parallel:
            axis = aligned_axis(grid.e0)
            if axis is not None:
                return _axis_sum_image(volume, grid, axis, rows, cols)
        axis = dominant_axis(grid, rows, cols)
        step = None if self.params.step is None else float(self.params.step)
        data = volume.data
        out = np.zeros(rows * cols)
        vv, uu = np.divmod(np.arange(rows * cols), cols)
        # pixels per chunk, sized from the longest possible ray
        per_ray = int(np.ceil(np.linalg.norm(volume.shape) * (1 if step is None else max(1.0, float(volume.spacing.max()) / step) * np.sqrt(3)))) + 2
        chunk = max(1, int(self.params.chunk_samples) // per_ray)
        from scipy.ndimage import map_coordinates

        for start in range(0, rows * cols, chunk):
            u = uu[start : start + chunk].astype(float)
            v = vv[start : start + chunk].astype(float)
            o, e = grid.rays(u, v)
            j0, j1, m, length = walk_ranges(o, e, volume.shape, axis, step, forward_only=not grid.parallel)
            count = np.maximum(j1 - j0 + 1, 0)
            idx = np.nonzero(count)[0]
            if len(idx) == 0:
                continue
            o, e, j0, m, length, count = o[idx], np.asarray(e)[idx], j0[idx], m[idx], length[idx], count[idx]
            # ragged samples, flattened: ray r has count[r] samples on the planes s = j / m
            ray_of = np.repeat(np.arange(len(idx)), count)
            first = np.cumsum(count) - count
            j = j0[ray_of] + (np.arange(len(ray_of)) - first[ray_of])
            s_plane = j / m[ray_of]
            t = (s_plane - o[ray_of, axis]) / e[ray_of, axis]
            pts = o[ray_of] + t[:, None] * e[ray_of]
            pts[:, axis] = s_plane  # exactly on the plane
            vals = map_coordinates(data, pts.T, order=1, mode="grid-constant", cval=0.0, prefilter=False)
            sums = np.bincount(ray_of, weights=vals.astype(np.float64), minlength=len(idx))
            out[start + idx] = sums * length
        return out.reshape(rows, cols)


def _axis_sum_image(volume, grid, axis: int, rows: int, cols: int) -> np.ndarray:
    from scipy.ndimage import map_coordinates

    # world mm per index unit along the axis is 1 / |e[axis]| (e is per world mm)
    column = volume.data.sum(axis=axis, dtype=np.float64) / abs(grid.e0[axis])
    vv, uu = np.mgrid[0:rows, 0:cols]
    o, _ = grid.rays(uu.ravel().astype(float), vv.ravel().astype(float))
    keep = [a for a in range(3) if a != axis]
    vals = map_coordinates(column, o[:, keep].T, order=1, mode="grid-constant", cval=0.0, prefilter=False)
    return vals.reshape(rows, cols)
