"""The pencil of epipolar planes of two views, with a level (mm) that labels each plane.

Every epipolar plane of two views contains the baseline: the line through
both sources (perspective), through one source along the other view's beam
(one parallel view), or, for two parallel views, the line at infinity in
the direction of both beams, whose planes are all parallel with normal
``m = d1 x d2``. A point ``X`` lies on the plane of level

- ``m · X`` (mm) for two parallel views;
- ``R · angle(X)`` otherwise: the angle (rad) of ``X`` about the baseline,
  measured from the half-plane through ``center``, times the distance
  ``R`` (mm) of ``center`` from the baseline, so levels are in mm near the
  object in both cases.

A pixel's level is that of any point of its ray (every ray lies in one
epipolar plane). Two pixels, one per view, can image the same point only
if their levels are equal: the epipolar constraint ``x2ᵀ F x1 = 0`` as a
scalar per pixel, which is what finding and pairing epipolar tangencies
needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap.errors import DegenerateGeometryError

if TYPE_CHECKING:
    from probscap.core.geometry.view import View

__all__ = ["EpipolarPencil"]


class EpipolarPencil:
    """Epipolar planes of views ``view1`` and ``view2``, labelled by a level in mm.

    Parameters
    ----------
    view1, view2 : View
    center : ndarray of shape (3,), mm
        A point near the object (sets the zero angle and the mm scale of perspective pencils).
    """

    def __init__(self, view1: View, view2: View, center: npt.ArrayLike) -> None:
        self.views = (view1, view2)
        self.center = np.asarray(center, dtype=float).reshape(3)
        par = [v.kind == "parallel" for v in self.views]
        if all(par):
            m = np.cross(view1.direction, view2.direction)
            norm = np.linalg.norm(m)
            if norm < 1e-6:
                raise DegenerateGeometryError(
                    f"views {view1.name!r} and {view2.name!r} have (nearly) the same beam direction: they share every "
                    f"epipolar plane "
                    "and no point can be matched between them; use views at clearly different angles"
                )
            self.kind = "parallel"
            self.normal = m / norm
            return
        self.kind = "axis"
        if not any(par):
            c1, c2 = view1.source, view2.source
            b = c2 - c1
            if np.linalg.norm(b) < 1e-6:
                raise DegenerateGeometryError(
                    f"views {view1.name!r} and {view2.name!r} share their source: there is no epipolar geometry"
                )
            self.point = c1
        else:
            persp = view1 if not par[0] else view2
            para = view2 if not par[0] else view1
            self.point = persp.source
            b = para.direction
        self.axis = b / np.linalg.norm(b)
        w = self.center - self.point
        w = w - (w @ self.axis) * self.axis
        self.radius = float(np.linalg.norm(w))
        if self.radius < 1e-6:
            raise DegenerateGeometryError(
                "the object centre lies on the baseline of the two views: every epipolar plane passes through it"
            )
        self.e = w / self.radius
        self.f = np.cross(self.axis, self.e)

    def level_of_points(self, points: npt.ArrayLike) -> np.ndarray:
        """Levels (K,) mm of 3D points (K, 3) mm."""
        X = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.kind == "parallel":
            return X @ self.normal
        w = X - self.point
        return self.radius * np.arctan2(w @ self.f, w @ self.e)

    def level_of_pixels(self, which: int, pixels: npt.ArrayLike) -> np.ndarray:
        """Levels (K,) mm of pixels (K, 2) (u, v) of view ``which`` (0 or 1)."""
        origins, dirs = self.views[which].rays(np.asarray(pixels, dtype=float).reshape(-1, 2))
        return self.level_of_points(origins + dirs)

    def gradient(self, points: npt.ArrayLike) -> np.ndarray:
        """Unit directions (K, 3) in which the level grows fastest at 3D points (K, 3): the epipolar planes' normals."""
        X = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.kind == "parallel":
            return np.broadcast_to(self.normal, X.shape).copy()
        w = X - self.point
        w = w - np.outer(w @ self.axis, self.axis)
        g = np.cross(self.axis, w)
        return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)
