"""Camera calibration by the direct linear transformation (DLT).

The dissertation (section 3.4.1, equations 3.4 to 3.12) solves for the 11
parameters L1..L11 of each view from known 3D control points and their
pixels with ``L = pinv(A) B``. Here the same projection is found as the
null vector of the homogeneous 2K x 12 system after Hartley normalisation
of both point sets (which makes the answer independent of units and of
where the origin is), and then scaled to the 11-parameter form. On exact
data both give P to rounding error; with noisy pixels the normalised form
is the better-conditioned one.

A parallel (orthographic) view is the DLT with L9 = L10 = L11 = 0: an
affine camera with 8 parameters, fitted by linear least squares, which is
also the maximum-likelihood fit under Gaussian pixel noise. ``kind`` says
which model to fit:

``"auto"`` (default)
    the general 11-parameter DLT, reduced to the affine camera when its
    source lies at infinity: when its perspective terms vanish (their
    effect on w varies by less than 1e-8 across the control points, as on
    exact parallel projections, where the general DLT is otherwise fine)
    or when its P[:, :3] is singular (condition number > 1e12), which
    symmetric, pixel-rounded projections of a parallel view can give.
    With noisy pixels of a parallel view this keeps a (weak) perspective
    fit, as the dissertation's 11-parameter DLT did.
``"parallel"``
    the affine camera, when the user knows the view is parallel (at least
    4 non-coplanar points).
``"perspective"``
    the general DLT; exactly affine data is an error here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from probscap._util.validation import check_in
from probscap.core.geometry._normalize import apply, hartley_transform, homogeneous
from probscap.core.geometry.checks import check_condition, check_count, check_distinct, check_spread, finite_points
from probscap.core.geometry.view import View
from probscap.errors import DegenerateGeometryError, InputError

__all__ = ["CalibrationResult", "dlt_calibrate", "DLT_WARN_CONDITION", "DLT_FAIL_CONDITION"]

Fit = Literal["auto", "parallel", "perspective"]

#: Condition number of the normalised DLT system above which a warning is given.
DLT_WARN_CONDITION = 1e5
#: Condition number above which the calibration is refused.
DLT_FAIL_CONDITION = 1e11
#: Relative variation of w across the control points below which a fit is affine.
AFFINE_RTOL = 1e-8
#: Condition number of a fitted P[:, :3] above which its source counts as at infinity.
SINGULAR_CONDITION = 1e12

_ADVICE = "spread the control points through the whole imaged volume (e.g. the 8 corners of its bounding box)"


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A calibrated view and how well it fits its control points.

    Attributes
    ----------
    view : View
        The calibrated view (its ``P`` has the sign that puts the control
        points in front of the source).
    points3d : ndarray of shape (K, 3), float64, mm
        The control points.
    points2d : ndarray of shape (K, 2), float64, (u, v) px
        Their measured pixels.
    residuals : ndarray of shape (K, 2), float64, px
        Reprojected minus measured pixels.
    rms : float
        Reprojection RMS, px: ``sqrt(mean(|residual_i|^2))``.
    condition_number : float
        Ratio of the largest to the smallest non-null singular value of the
        normalised design matrix (sigma_1 / sigma_11 for the 11-parameter
        DLT, sigma_1 / sigma_4 for the affine one); infinite means the
        control points do not determine the view.
    """

    view: View
    points3d: np.ndarray
    points2d: np.ndarray
    residuals: np.ndarray
    rms: float
    condition_number: float

    @property
    def P(self) -> np.ndarray:
        """The (3, 4) projection matrix, pixels from homogeneous mm."""
        return self.view.P

    @property
    def kind(self) -> str:
        """The model that was fitted: ``"parallel"`` (affine) or ``"perspective"``."""
        return self.view.kind

    @property
    def dlt_parameters(self) -> np.ndarray:
        """L1..L11, ndarray of shape (11,): P scaled so that P[2, 3] = 1."""
        return self.view.dlt_parameters()

    @property
    def max_error(self) -> float:
        """Largest reprojection error of a control point, px."""
        return float(np.linalg.norm(self.residuals, axis=1).max())

    def to_dict(self) -> dict:
        return {
            "view": self.view.to_dict(),
            "kind": self.kind,
            "rms_px": self.rms,
            "max_error_px": self.max_error,
            "condition_number": self.condition_number,
            "dlt_parameters": self.dlt_parameters.tolist(),
        }


def dlt_calibrate(
    points3d: npt.ArrayLike,
    points2d: npt.ArrayLike,
    *,
    kind: Fit = "auto",
    refine: bool = False,
    image_shape: tuple[int, int] = (256, 256),
    name: str = "view",
    pixel_spacing: float = 1.0,
) -> CalibrationResult:
    """Calibrate one view from control points by the normalised DLT.

    Parameters
    ----------
    points3d : array_like of shape (K, 3), mm
        Control points, not all on one plane; K >= 6 (K >= 4 for
        ``kind="parallel"``).
    points2d : array_like of shape (K, 2), (u, v) px
        Their pixels in this view (u = column, v = row).
    kind : {"auto", "parallel", "perspective"}
        The camera model (see the module notes).
    refine : bool, default False
        Polish a perspective fit by minimising the reprojection error
        (Levenberg-Marquardt over the 11 parameters). The affine fit is
        already the least-squares one.
    image_shape, name, pixel_spacing
        Stored in the returned view (see :class:`View`).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    DegenerateGeometryError
        Too few, repeated, non-finite, collinear or coplanar control points,
        a rank-deficient system, control points on both sides of the fitted
        source, or exactly affine data with ``kind="perspective"``.
    """
    check_in(kind, "kind", ("auto", "parallel", "perspective"))
    X = finite_points(points3d, "points3d", 3)
    uv = finite_points(points2d, "points2d", 2)
    if len(X) != len(uv):
        raise InputError(
            f"parameters `points3d` and `points2d` must have the same number of points, got {len(X)} and {len(uv)}"
        )
    affine = kind == "parallel"
    check_count(X, 4 if affine else 6, "points3d", "the affine (parallel) DLT" if affine else "the 11-parameter DLT")
    check_spread(X, "points3d", need=3, what="calibration")
    check_distinct(X, "points3d")
    T3, T2 = hartley_transform(X), hartley_transform(uv)
    Xn, uvn = homogeneous(apply(T3, X)), apply(T2, uv)
    what = f"the DLT system of view {name!r}"
    if not affine:
        Pn, cond = _projective(Xn, uvn)
        check_condition(cond, what, _ADVICE, warn_above=DLT_WARN_CONDITION, fail_above=DLT_FAIL_CONDITION)
        w = Xn @ Pn[2]
        if np.ptp(w) <= AFFINE_RTOL * np.abs(w).max():
            if kind == "perspective":
                raise DegenerateGeometryError(
                    f"view {name!r}: the control points fit a parallel projection exactly (L9 = L10 = L11 = 0), "
                    "which is not a perspective camera; calibrate with kind='parallel' or kind='auto'"
                )
            affine = True
        else:
            if np.all(w < 0):
                Pn, w = -Pn, -w
            if np.any(w <= 0):
                raise DegenerateGeometryError(
                    f"view {name!r}: the fitted source lies among the control points ({int(np.count_nonzero(w <= 0))} "
                    f"of "
                    f"{len(w)} behind it): the pixels do not belong to these 3D points; check that both lists are in "
                    f"the same order"
                )
            if refine:
                Pn = _refine(Pn, Xn, uvn)
    if affine:
        Pn, cond = _affine(Xn, uvn)
        check_condition(cond, what, _ADVICE, warn_above=DLT_WARN_CONDITION, fail_above=DLT_FAIL_CONDITION)
    P = np.linalg.solve(T2, Pn) @ T3
    P = P / np.abs(P).max()
    if not affine and not np.linalg.cond(P[:, :3]) < SINGULAR_CONDITION:
        # a camera at infinity that is not affine (w varies, but not with depth): no source to stand in front of
        if kind == "perspective":
            raise DegenerateGeometryError(
                f"view {name!r}: the fitted camera has its source at infinity (P[:, :3] is singular), "
                "so it is no perspective camera; calibrate with kind='parallel' or kind='auto'"
            )
        affine = True
        Pn, cond = _affine(Xn, uvn)
        check_condition(cond, what, _ADVICE, warn_above=DLT_WARN_CONDITION, fail_above=DLT_FAIL_CONDITION)
        P = np.linalg.solve(T2, Pn) @ T3
    view = View(P, "parallel" if affine else "perspective", image_shape, name, pixel_spacing)
    residuals = view.project(X) - uv
    rms = float(np.sqrt(np.mean(np.sum(residuals**2, axis=1))))
    return CalibrationResult(view, X, uv, residuals, rms, float(cond))


def _projective(Xn: np.ndarray, uvn: np.ndarray) -> tuple[np.ndarray, float]:
    """Null vector of the homogeneous DLT system: P (3, 4) in normalised coordinates, and its condition number."""
    K = len(Xn)
    A = np.zeros((2 * K, 12))
    A[0::2, 0:4] = Xn
    A[0::2, 8:12] = -uvn[:, :1] * Xn
    A[1::2, 4:8] = Xn
    A[1::2, 8:12] = -uvn[:, 1:] * Xn
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    cond = s[0] / s[10] if s[10] > 0 else np.inf
    return Vt[-1].reshape(3, 4), cond


def _affine(Xn: np.ndarray, uvn: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares affine camera (3, 4) in normalised coordinates, and the design matrix's condition number."""
    U, s, Vt = np.linalg.svd(Xn, full_matrices=False)
    cond = s[0] / s[3] if s[3] > 0 else np.inf
    if not np.isfinite(cond):
        return np.vstack([np.zeros((2, 4)), [0, 0, 0, 1.0]]), cond
    rows = Vt.T @ ((U.T @ uvn) / s[:, None])
    return np.vstack([rows.T, [0.0, 0.0, 0.0, 1.0]]), cond


def _refine(Pn: np.ndarray, Xn: np.ndarray, uvn: np.ndarray) -> np.ndarray:
    """Minimise the reprojection error over the 11 parameters of P / P[2, 3] (normalised coordinates).

    In normalised coordinates the origin is the centroid of the control
    points, which lies in front of the source, so P[2, 3] > 0 there.
    """
    from scipy.optimize import least_squares

    def residuals(L: np.ndarray) -> np.ndarray:
        P = np.append(L, 1.0).reshape(3, 4)
        h = Xn @ P.T
        return (h[:, :2] / h[:, 2:3] - uvn).ravel()

    L0 = (Pn / Pn[2, 3]).ravel()[:11]
    fit = least_squares(residuals, L0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    P = np.append(fit.x, 1.0).reshape(3, 4)
    if np.any(Xn @ P[2] <= 0):  # the polish may not move the source through the control points
        return Pn
    return P
