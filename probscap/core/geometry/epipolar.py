"""Epipolar geometry of two views: fundamental matrices, epipolar lines, epipoles.

Convention (Hartley and Zisserman, OpenCV): ``x2^T F x1 = 0`` for
corresponding homogeneous pixels ``x1 = (u1, v1, 1)`` in image 1 and ``x2``
in image 2. The dissertation's equation (3.16) writes ``x F x' = 0``, the
transpose of this F. ``F @ x1`` is the epipolar line of ``x1`` in image 2,
``F.T @ x2`` that of ``x2`` in image 1. Lines ``(a, b, c)`` mean
``a u + b v + c = 0`` and are scaled to ``a^2 + b^2 = 1`` (as
``cv2.computeCorrespondEpilines``), so ``a u + b v + c`` is a signed
distance in pixels.

Two parallel (orthographic) views have the affine fundamental matrix
``[[0, 0, a], [0, 0, b], [c, d, e]]``: all epipolar lines in an image are
parallel and the epipoles lie at infinity (third coordinate 0). For AP and
LAT views about the superior axis the lines are the image rows.

Fundamental matrices are returned with unit Frobenius norm and a fixed
sign: the first entry (row-major) of largest magnitude is positive.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, check_in
from probscap.core.geometry._normalize import apply, hartley_transform, homogeneous
from probscap.core.geometry.checks import check_condition, check_count, check_distinct, check_spread, finite_points
from probscap.core.geometry.view import View, as_view
from probscap.errors import DegenerateGeometryError, InputError

__all__ = [
    "fundamental_from_views",
    "fundamental_8point",
    "fundamental_affine",
    "is_affine_fundamental",
    "epipolar_lines",
    "point_line_distance",
    "epipolar_distances",
    "epipoles",
    "EIGHT_POINT_WARN_CONDITION",
    "EIGHT_POINT_FAIL_CONDITION",
]

#: Condition number (sigma_1 / sigma_8) of the normalised 8-point system above which a warning is given.
EIGHT_POINT_WARN_CONDITION = 1e5
#: Above this the correspondences do not determine F.
EIGHT_POINT_FAIL_CONDITION = 1e11


def _canonical(F: np.ndarray) -> np.ndarray:
    """F with unit Frobenius norm and its first (row-major) entry of near-largest magnitude positive."""
    F = F / np.linalg.norm(F)
    flat = np.abs(F.ravel())
    first = int(np.flatnonzero(flat >= (1 - 1e-6) * flat.max())[0])
    return F if F.flat[first] > 0 else -F


def fundamental_from_views(view1: View | npt.ArrayLike, view2: View | npt.ArrayLike) -> np.ndarray:
    """The exact fundamental matrix of two calibrated views.

    ``F[j, i] = (-1)^(i + j) det([P1 without row i; P2 without row j])``
    (Hartley and Zisserman, eq. 17.3), which holds for perspective and
    parallel views alike; two parallel views give the affine form.

    Parameters
    ----------
    view1, view2 : View or ndarray of shape (3, 4)

    Returns
    -------
    ndarray of shape (3, 3), float64
        ``x2^T F x1 = 0``; unit Frobenius norm.

    Raises
    ------
    DegenerateGeometryError
        When the views share their source (perspective) or their beam
        direction (parallel): then there is no epipolar constraint.
    """
    v1, v2 = as_view(view1, "view1"), as_view(view2, "view2")
    A = v1.P / np.linalg.norm(v1.P)
    B = v2.P / np.linalg.norm(v2.P)
    F = np.empty((3, 3))
    with np.errstate(divide="ignore", invalid="ignore"):  # exact zeros of parallel views
        for i in range(3):
            a = np.delete(A, i, axis=0)
            for j in range(3):
                F[j, i] = (-1) ** (i + j) * np.linalg.det(np.vstack([a, np.delete(B, j, axis=0)]))
    if np.linalg.norm(F) <= 1e-12:
        raise DegenerateGeometryError(
            f"views {v1.name!r} and {v2.name!r} share their source (or, parallel, their beam direction): "
            "every ray of one is a ray of the other, so there is no epipolar geometry; use views from different "
            "positions"
        )
    return _canonical(F)


def _pairs(uv1: npt.ArrayLike, uv2: npt.ArrayLike, minimum: int, needs: str) -> tuple[np.ndarray, np.ndarray]:
    a = finite_points(uv1, "uv1", 2)
    b = finite_points(uv2, "uv2", 2)
    if len(a) != len(b):
        raise InputError(f"parameters `uv1` and `uv2` must hold the same number of points, got {len(a)} and {len(b)}")
    check_count(a, minimum, "uv1", needs)
    check_distinct(np.hstack([a, b]), "uv1/uv2 (correspondences)")
    check_spread(a, "uv1", need=2, what=needs)
    check_spread(b, "uv2", need=2, what=needs)
    return a, b


def fundamental_8point(uv1: npt.ArrayLike, uv2: npt.ArrayLike) -> np.ndarray:
    """The fundamental matrix from K >= 8 correspondences by the normalised 8-point algorithm.

    Both point sets are Hartley-normalised, F is the least-squares null
    vector of the K x 9 system (dissertation eq. 3.17), the rank-2
    constraint ``det F = 0`` is enforced by zeroing its smallest singular
    value, and F is denormalised: the algorithm of
    ``cv2.findFundamentalMat(..., cv2.FM_8POINT)``.

    Parameters
    ----------
    uv1, uv2 : array_like of shape (K, 2), (u, v) px
        Corresponding pixels in image 1 and image 2.

    Returns
    -------
    ndarray of shape (3, 3), float64
        ``x2^T F x1 = 0``, rank 2, unit Frobenius norm.

    Raises
    ------
    DegenerateGeometryError
        Fewer than 8, repeated, non-finite or collinear points, or a
        configuration that does not determine F (scene points on one plane).
    """
    a, b = _pairs(uv1, uv2, 8, "the 8-point algorithm")
    T1, T2 = hartley_transform(a), hartley_transform(b)
    x1, x2 = homogeneous(apply(T1, a)), homogeneous(apply(T2, b))
    W = (x2[:, :, None] * x1[:, None, :]).reshape(len(a), 9)
    _, s, Vt = np.linalg.svd(W, full_matrices=len(W) < 9)  # Vt is 9 x 9 either way
    sigma8 = s[7] if len(s) > 7 else 0.0
    cond = s[0] / sigma8 if sigma8 > 0 else np.inf
    check_condition(
        cond,
        "the 8-point system",
        "the correspondences do not pin down F (are the scene points on one plane, or the views related by a pure "
        "rotation?); "
        "add correspondences of points at different depths",
        warn_above=EIGHT_POINT_WARN_CONDITION,
        fail_above=EIGHT_POINT_FAIL_CONDITION,
    )
    Fn = Vt[-1].reshape(3, 3)
    U, S, Vt2 = np.linalg.svd(Fn)
    Fn = U @ np.diag([S[0], S[1], 0.0]) @ Vt2
    return _canonical(T2.T @ Fn @ T1)


def fundamental_affine(uv1: npt.ArrayLike, uv2: npt.ArrayLike) -> np.ndarray:
    """The affine fundamental matrix of two parallel views from K >= 4 correspondences.

    ``a u2 + b v2 + c u1 + d v1 + e = 0``: (a, b, c, d) is the direction of
    least variance of the centred 4-vectors (u2, v2, u1, v1) and e puts the
    plane through their mean, the maximum-likelihood estimate under
    isotropic Gaussian pixel noise (Hartley and Zisserman, algorithm 14.1).

    Parameters
    ----------
    uv1, uv2 : array_like of shape (K, 2), (u, v) px

    Returns
    -------
    ndarray of shape (3, 3), float64
        ``[[0, 0, a], [0, 0, b], [c, d, e]]``, unit Frobenius norm.

    Raises
    ------
    DegenerateGeometryError
        Fewer than 4, repeated, non-finite or collinear points, or
        correspondences related by one affine map (scene points on a plane).
    """
    a, b = _pairs(uv1, uv2, 4, "the affine fundamental matrix")
    Z = np.hstack([b, a])
    mean = Z.mean(axis=0)
    _, s, Vt = np.linalg.svd(Z - mean, full_matrices=False)
    cond = s[0] / s[2] if s[2] > 0 else np.inf
    check_condition(
        cond,
        "the affine 4-point system",
        "the correspondences are related by one affine map (scene points on one plane); add points at different depths",
        warn_above=EIGHT_POINT_WARN_CONDITION,
        fail_above=EIGHT_POINT_FAIL_CONDITION,
    )
    n = Vt[-1]
    F = np.zeros((3, 3))
    F[0, 2], F[1, 2], F[2, 0], F[2, 1] = n
    F[2, 2] = -n @ mean
    return _canonical(F)


def is_affine_fundamental(F: npt.ArrayLike, *, rtol: float = 1e-9) -> bool:
    """Whether F (3, 3) has the affine form (its upper-left 2x2 block is zero to ``rtol`` of its norm)."""
    F = _as_F(F)
    return bool(np.abs(F[:2, :2]).max() <= rtol * np.linalg.norm(F))


def _as_F(F: npt.ArrayLike) -> np.ndarray:
    F = as_array(F, "F", shape=(3, 3))
    if not np.linalg.norm(F) > 0:
        raise InputError("parameter `F` is zero: not a fundamental matrix")
    return F


def epipolar_lines(F: npt.ArrayLike, uv: npt.ArrayLike, *, image: int = 1) -> np.ndarray:
    """Epipolar lines of points in the other image.

    Parameters
    ----------
    F : array_like of shape (3, 3)
        ``x2^T F x1 = 0``.
    uv : array_like of shape (K, 2), (u, v) px
        Points in image ``image``.
    image : {1, 2}
        1: ``uv`` lie in image 1 and the lines ``F x1`` in image 2; 2: the
        lines ``F^T x2`` in image 1 (``whichImage`` of
        ``cv2.computeCorrespondEpilines``).

    Returns
    -------
    ndarray of shape (K, 3), float64
        ``(a, b, c)`` with ``a^2 + b^2 = 1``.

    Raises
    ------
    DegenerateGeometryError
        For a point at the epipole, which has no epipolar line.
    """
    F = _as_F(F)
    check_in(image, "image", (1, 2))
    x = homogeneous(finite_points(uv, "uv", 2))
    lines = x @ (F.T if image == 1 else F)
    norm = np.hypot(lines[:, 0], lines[:, 1])
    bad = np.flatnonzero(norm <= 1e-12 * np.linalg.norm(F) * np.linalg.norm(x, axis=1))
    if len(bad):
        raise DegenerateGeometryError(
            f"point {int(bad[0])} of `uv` lies at the epipole of image {image}: every line through it is an epipolar "
            f"line; "
            "pick points away from the epipole"
        )
    return lines / norm[:, None]


def point_line_distance(uv: npt.ArrayLike, lines: npt.ArrayLike) -> np.ndarray:
    """Distance (K,) px of points (K, 2) px to lines (K, 3) ``a u + b v + c = 0`` (any scale)."""
    p = finite_points(uv, "uv", 2)
    L = as_array(lines, "lines", shape=(len(p), 3))
    norm = np.hypot(L[:, 0], L[:, 1])
    if np.any(norm == 0):
        raise InputError("parameter `lines` has a row with a = b = 0 (the line at infinity): no distance to it")
    return np.abs(p[:, 0] * L[:, 0] + p[:, 1] * L[:, 1] + L[:, 2]) / norm


def epipolar_distances(F: npt.ArrayLike, uv1: npt.ArrayLike, uv2: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """How far corresponding points (K, 2) px lie from each other's epipolar lines.

    Returns
    -------
    d2 : ndarray of shape (K,), px
        Distance of ``uv2`` from the epipolar lines of ``uv1`` in image 2.
    d1 : ndarray of shape (K,), px
        Distance of ``uv1`` from the epipolar lines of ``uv2`` in image 1.
    """
    return (
        point_line_distance(uv2, epipolar_lines(F, uv1, image=1)),
        point_line_distance(uv1, epipolar_lines(F, uv2, image=2)),
    )


def epipoles(F: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The epipoles of F in homogeneous form.

    Parameters
    ----------
    F : array_like of shape (3, 3), rank 2

    Returns
    -------
    e1 : ndarray of shape (3,), float64
        Epipole in image 1 (``F e1 = 0``): the image of the second source.
    e2 : ndarray of shape (3,), float64
        Epipole in image 2 (``F^T e2 = 0``).
        Both have unit norm with a non-negative last coordinate; divide by
        it for pixels. For parallel views it is 0: the epipole lies at
        infinity in the direction (e[0], e[1]) of the epipolar lines.

    Raises
    ------
    DegenerateGeometryError
        When F does not have rank 2 (its null space is not one point).
    """
    F = _as_F(F)
    U, s, Vt = np.linalg.svd(F)
    if s[1] <= 1e-9 * s[0]:
        raise DegenerateGeometryError(
            f"F has rank 1 (singular values {s.tolist()}): its epipoles are not points; F is not a fundamental matrix"
        )
    if s[2] > 1e-6 * s[0]:
        raise DegenerateGeometryError(
            f"F has full rank (smallest singular value {s[2] / s[0]:.2g} of the largest): it has no epipoles; "
            "enforce rank 2 (fundamental_8point does)"
        )

    def orient(e: np.ndarray) -> np.ndarray:
        k = 2 if abs(e[2]) > 1e-12 else int(np.argmax(np.abs(e)))
        return e if e[k] >= 0 else -e

    return orient(Vt[-1]), orient(U[:, -1])
