"""Calibration frames: known 3D points whose pixels calibrate each view.

The dissertation (sections 4.3.6 and 6.1.1) calibrated its AP and LAT views
from a virtual frame, the 8 corners of the bounding box of its largest
scapula, landmarked in Scalismo and rendered like the scapulae. Here a
:class:`CalibrationFrame` holds such points (box corners, or a denser
lattice through the box) and gives their exact projections in any set of
views, optionally with pixel noise or rounding, so the views can be
calibrated the way a user with a physical calibration object would.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, as_rng, check_positive
from probscap.core.geometry.calibration import CalibrationResult, dlt_calibrate
from probscap.core.geometry.view import View
from probscap.errors import DegenerateGeometryError, InputError

__all__ = ["CalibrationFrame", "box_corners", "DEFAULT_BOX_SIZE"]

#: Size (x, y, z) in mm of the dissertation's volumes and calibration box (section 4.3.4).
DEFAULT_BOX_SIZE = (207.0, 89.0, 135.0)


def _box(lower: npt.ArrayLike, upper: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    lo = as_array(lower, "lower", shape=(3,))
    hi = as_array(upper, "upper", shape=(3,))
    thin = [axis for axis, d in zip("xyz", hi - lo) if not d > 0]
    if thin:
        raise DegenerateGeometryError(
            f"the box from {lo.tolist()} to {hi.tolist()} mm has no positive extent along {', '.join(thin)}: "
            "its corners would be coplanar; give `upper` > `lower` on every axis"
        )
    return lo, hi


def box_corners(lower: npt.ArrayLike, upper: npt.ArrayLike) -> np.ndarray:
    """The 8 corners of an axis-aligned box.

    Parameters
    ----------
    lower, upper : array_like of shape (3,), mm
        Opposite corners, ``upper > lower`` on every axis.

    Returns
    -------
    ndarray of shape (8, 3), float64, mm
        Corner ``4 bx + 2 by + bz`` takes ``upper`` on the axes whose bit is
        set (x slowest): (lo, lo, lo), (lo, lo, hi), (lo, hi, lo), ...
    """
    lo, hi = _box(lower, upper)
    return np.array(
        [[(lo, hi)[b][axis] for axis, b in enumerate(bits)] for bits in itertools.product((0, 1), repeat=3)]
    )


@dataclass(frozen=True, eq=False)
class CalibrationFrame:
    """Known 3D control points for calibrating views.

    Parameters
    ----------
    points : ndarray of shape (K, 3), float64, mm
    name : str
    """

    points: np.ndarray
    name: str = "frame"

    def __post_init__(self) -> None:
        pts = as_array(self.points, "points", shape=(None, 3), copy=True)
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)

    # ------------------------------------------------------------------ construction
    @classmethod
    def box(cls, lower: npt.ArrayLike, upper: npt.ArrayLike, *, name: str = "box corners") -> CalibrationFrame:
        """The 8 corners of the box from ``lower`` to ``upper`` (mm), as in the dissertation."""
        return cls(box_corners(lower, upper), name)

    @classmethod
    def centred_box(
        cls,
        size: npt.ArrayLike = DEFAULT_BOX_SIZE,
        center: npt.ArrayLike = (0.0, 0.0, 0.0),
        *,
        name: str = "box corners",
    ) -> CalibrationFrame:
        """The 8 corners of a box of ``size`` (x, y, z) mm centred on ``center`` (default: 207 x 89 x 135 mm at the
        origin)."""
        half = as_array(size, "size", shape=(3,)) / 2.0
        c = as_array(center, "center", shape=(3,))
        return cls.box(c - half, c + half, name=name)

    @classmethod
    def around(
        cls, points: npt.ArrayLike, *, margin: float = 0.0, name: str = "bounding box corners"
    ) -> CalibrationFrame:
        """The corners of the axis-aligned bounding box of ``points`` (K, 3) mm, grown by ``margin`` mm on every
        side."""
        pts = as_array(points, "points", shape=(None, 3))
        if len(pts) == 0:
            raise InputError("parameter `points` is empty: a bounding box needs at least one point")
        m = check_positive(margin, "margin", strict=False)
        return cls.box(pts.min(axis=0) - m, pts.max(axis=0) + m, name=name)

    @classmethod
    def lattice(
        cls,
        lower: npt.ArrayLike,
        upper: npt.ArrayLike,
        shape: tuple[int, int, int] = (3, 3, 3),
        *,
        name: str = "lattice",
    ) -> CalibrationFrame:
        """A regular lattice of ``shape`` (nx, ny, nz) points through the box, corners included.

        Each count must be at least 2; ``(2, 2, 2)`` gives the 8 corners.
        """
        lo, hi = _box(lower, upper)
        counts = tuple(int(n) for n in shape)
        if len(counts) != 3 or min(counts) < 2:
            raise InputError(f"parameter `shape` must be three counts >= 2 (points per axis), got {shape!r}")
        axes = [np.linspace(lo[i], hi[i], counts[i]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return cls(grid, name)

    # ------------------------------------------------------------------ use
    @property
    def lower(self) -> np.ndarray:
        """Smallest coordinates (3,) mm of the frame's points."""
        return self.points.min(axis=0)

    @property
    def upper(self) -> np.ndarray:
        """Largest coordinates (3,) mm of the frame's points."""
        return self.points.max(axis=0)

    def project(self, views: Sequence[View]) -> list[np.ndarray]:
        """Exact pixels of the frame in each view: a list of arrays (K, 2), (u, v) px."""
        return [view.project(self.points) for view in views]

    def observe(
        self,
        views: Sequence[View],
        *,
        noise_sd: float = 0.0,
        round_to_pixel: bool = False,
        rng: np.random.Generator | int | None = None,
    ) -> list[np.ndarray]:
        """Pixels of the frame as a measurement would give them.

        Parameters
        ----------
        views : sequence of View
        noise_sd : float, default 0
            Standard deviation (px) of independent Gaussian noise on u and v.
        round_to_pixel : bool, default False
            Round to the nearest pixel centre (after the noise), as picking
            points in a rendered image does.
        rng : numpy.random.Generator, int or None
            Used only when ``noise_sd > 0``.

        Returns
        -------
        list of ndarray of shape (K, 2), float64, (u, v) px
        """
        sd = check_positive(noise_sd, "noise_sd", strict=False)
        out = self.project(views)
        if sd > 0:
            gen = as_rng(rng)
            out = [uv + gen.normal(0.0, sd, uv.shape) for uv in out]
        if round_to_pixel:
            out = [np.round(uv) for uv in out]
        return out

    def calibrate(
        self,
        views: Sequence[View],
        *,
        noise_sd: float = 0.0,
        round_to_pixel: bool = False,
        rng: np.random.Generator | int | None = None,
        kind: str = "auto",
        refine: bool = False,
        pixels: Sequence[npt.ArrayLike] | None = None,
    ) -> list[CalibrationResult]:
        """Calibrate each view from the frame's pixels in it.

        Parameters
        ----------
        views : sequence of View
            The true views; only their projections, image shapes, names and
            pixel spacings are used.
        noise_sd, round_to_pixel, rng
            How the pixels are measured (see :meth:`observe`).
        kind, refine
            Passed to :func:`~probscap.core.geometry.calibration.dlt_calibrate`.
        pixels : sequence of ndarray of shape (K, 2), optional
            Measured pixels per view, used instead of :meth:`observe`.

        Returns
        -------
        list of CalibrationResult, one per view
        """
        views = list(views)
        if pixels is None:
            pixels = self.observe(views, noise_sd=noise_sd, round_to_pixel=round_to_pixel, rng=rng)
        elif len(pixels) != len(views):
            raise InputError(
                f"parameter `pixels` must hold one (K, 2) array per view ({len(views)}), got {len(pixels)}"
            )
        return [
            dlt_calibrate(
                self.points,
                uv,
                kind=kind,
                refine=refine,
                image_shape=view.image_shape,
                name=view.name,
                pixel_spacing=view.pixel_spacing,
            )
            for view, uv in zip(views, pixels)
        ]

    def to_dict(self) -> dict:
        return {"name": self.name, "points": self.points.tolist()}
