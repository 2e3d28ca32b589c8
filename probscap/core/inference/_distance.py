"""The signed distance (px) of image points from detected contours, as an interpolated field.

Negative inside the contours (pixel centres the closed polylines enclose,
even-odd), positive outside; its magnitude is the Euclidean distance to the
nearest polyline, computed on a grid of ``supersample`` points per pixel
covering the polylines' bounding box grown by ``pad`` px (within the image
grown by ``pad`` px: a large radiograph's grid covers the bone, not the
detector), and interpolated bilinearly. Grid
points within 4 px of a polyline take the distance to the polylines
resampled every 0.05 px (a KD-tree; it exceeds the distance to the polyline
by at most ``0.05² / (8 d)`` and 0.025 px); farther ones, the bulk of the
grid and the slowest to query, the distance to a 0.5 px resample and the
vertices, which exceeds it by at most ``0.5² / (8 d) < 0.008`` px there
(the nearest point of a polyline is a vertex, or on a straight segment
within 0.25 px of a resampled point). A signed field is
smooth across the contour, so interpolation is accurate there (an unsigned
one has a kink at zero): the bilinear error is about ``h² |∇²d| / 8`` with
``h = 1 / supersample`` px, below 0.01 px for contours whose radius of
curvature exceeds 3 px at the default ``supersample = 2``. Points beyond
the grid take the value at its border (at least ``pad`` px from every
contour).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from probscap.errors import InputError

__all__ = ["SignedDistanceField"]


class SignedDistanceField:
    """Signed distance (px) to closed polylines in (u, v) pixels, evaluated anywhere by bilinear interpolation.

    Parameters
    ----------
    polylines : sequence of ndarray of shape (M_i, 2), (u, v) px
        Closed polylines (the detected contours).
    image_shape : (rows, cols)
    pad : int
        Margin around the polylines' bounding box covered by the grid, px
        (never more than ``pad`` beyond the image).
    supersample : int
        Grid points per pixel along each axis.
    """

    #: Grid points nearer than this to a polyline (px) get the fine (0.05 px) resample's distance.
    NEAR_PX = 4.0

    def __init__(
        self, polylines: Sequence[np.ndarray], image_shape: tuple[int, int], *, pad: int = 24, supersample: int = 2
    ) -> None:
        from scipy.spatial import cKDTree

        from probscap.core.geometry import polyline as _polyline

        polys = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polylines if len(p) >= 3]
        if not polys:
            raise InputError(
                "the silhouette term needs a detected contour, got none; check the contour detection of this view"
            )
        rows, cols = (int(s) for s in image_shape)
        self.pad, self.s = int(pad), int(supersample)
        allp = np.vstack(polys)
        # the grid's first node (u0, v0) and last (u1, v1): whole pixels, so the nodes are those of a grid over the
        # whole padded image that lie in the box
        u0, v0 = (max(-self.pad, int(np.floor(allp[:, k].min())) - self.pad) for k in (0, 1))
        u1 = min(cols - 1 + self.pad, int(np.ceil(allp[:, 0].max())) + self.pad)
        v1 = min(rows - 1 + self.pad, int(np.ceil(allp[:, 1].max())) + self.pad)
        u1, v1 = max(u1, u0 + 1), max(v1, v0 + 1)
        self.origin = (float(u0), float(v0))
        # grid node (i, j) sits at (u, v) = (u0 + j / s, v0 + i / s)
        self.shape = ((v1 - v0) * self.s + 1, (u1 - u0) * self.s + 1)
        ii, jj = np.mgrid[0 : self.shape[0], 0 : self.shape[1]]
        grid = np.stack([jj.ravel() / self.s + u0, ii.ravel() / self.s + v0], axis=1)
        # every resampled point lies on a polyline, so a resample's distance is >= the polyline's, and <= it plus half
        # the spacing: a coarse distance below NEAR_PX + 0.25 px holds every grid point within NEAR_PX of a polyline.
        # The coarse set keeps the vertices too: a corner pointing at a grid point is then no first-order error
        coarse = np.vstack([*polys, *(_polyline.resample_closed(p, 0.5) for p in polys)])
        dist = cKDTree(coarse).query(grid)[0]
        near = np.flatnonzero(dist < self.NEAR_PX + 0.25)
        dense = np.vstack([_polyline.resample_closed(p, 0.05) for p in polys])
        dist[near] = cKDTree(dense).query(grid[near])[0]
        dist = dist.reshape(self.shape)
        inside = _polyline.fill_polygons([(p - self.origin) * self.s for p in polys], self.shape)
        self.values_grid = np.where(inside, -dist, dist)
        gi, gj = np.gradient(self.values_grid, 1.0 / self.s)
        self._grids = (self.values_grid.ravel(), gj.ravel(), gi.ravel())

    def _weights(self, uv: npt.ArrayLike) -> tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]:
        p = np.asarray(uv, dtype=np.float64)
        flat = p.reshape(-1, 2)
        x = np.clip((flat[:, 0] - self.origin[0]) * self.s, 0.0, self.shape[1] - 1.0)
        y = np.clip((flat[:, 1] - self.origin[1]) * self.s, 0.0, self.shape[0] - 1.0)
        x[np.isnan(x)] = 0.0  # non-finite input: any cell (the caller's result is -inf anyway)
        y[np.isnan(y)] = 0.0
        j0 = np.minimum(x.astype(np.intp), self.shape[1] - 2)
        i0 = np.minimum(y.astype(np.intp), self.shape[0] - 2)
        return p.shape[:-1], i0 * self.shape[1] + j0, x - j0, y - i0

    def _interpolate(self, grid: np.ndarray, idx: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
        n = self.shape[1]
        top = grid[idx] * (1.0 - fx) + grid[idx + 1] * fx
        bottom = grid[idx + n] * (1.0 - fx) + grid[idx + n + 1] * fx
        return top * (1.0 - fy) + bottom * fy

    def __call__(self, uv: npt.ArrayLike) -> np.ndarray:
        """Signed distance (...) px at points ``uv`` (..., 2) in (u, v) pixels."""
        shape, idx, fx, fy = self._weights(uv)
        return self._interpolate(self._grids[0], idx, fx, fy).reshape(shape)

    def gradient(self, uv: npt.ArrayLike) -> np.ndarray:
        """Gradient (..., 2) of the signed distance at ``uv`` (..., 2): the contour's outward normal near it."""
        shape, idx, fx, fy = self._weights(uv)
        return np.stack([self._interpolate(g, idx, fx, fy).reshape(shape) for g in self._grids[1:]], axis=-1)
