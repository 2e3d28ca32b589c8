"""Triangulation: 3D points from their pixels in two or more calibrated views.

The linear solution is the dissertation's equation (6.1): for every view
the two rows ``(u P[2] - P[0]) X~ = 0`` and ``(v P[2] - P[1]) X~ = 0``,
solved for X in least squares (``X = pinv(C) UV``, eq. 6.3). A first pass
gives each point's depth w in each view; the second divides each row by w
(and whitens it by the pixel covariance when one is given), so every row
is a reprojection error in pixels and views of different magnification
weigh what their pixels are worth. For parallel views w = 1 and the linear
solution already minimises the reprojection error. ``refine=True`` then
minimises the (whitened) reprojection error exactly by Levenberg-Marquardt,
point by point.

The first-order covariance of a point is ``(sum_i J_i^T S_i^-1 J_i)^-1``
with ``J_i`` the (2, 3) Jacobian of its pixels in view i (px/mm) and
``S_i`` the (2, 2) pixel covariance (px^2): the covariance of the
maximum-likelihood point (``refine=True``) to first order in the noise.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, check_positive
from probscap.core.geometry.checks import check_condition, finite_points
from probscap.core.geometry.view import View, as_view
from probscap.errors import DegenerateGeometryError, InputError

__all__ = [
    "Triangulation",
    "triangulate",
    "reprojection_errors",
    "point_covariance",
    "projection_jacobians",
    "TRIANGULATION_WARN_CONDITION",
    "TRIANGULATION_FAIL_CONDITION",
]

#: Condition number of a point's stacked Jacobian above which a warning is given
#: (about 1.1 degrees between two rays of equal pixel size: cond = 1 / sin(angle / 2)).
TRIANGULATION_WARN_CONDITION = 1e2
#: Above this the rays count as parallel (about 1e-6 degrees apart).
TRIANGULATION_FAIL_CONDITION = 1e8

_ADVICE = (
    "the rays through this point are (nearly) parallel, so its depth is undetermined; use views at clearly "
    "different angles"
)


@dataclass(frozen=True, eq=False)
class Triangulation:
    """Triangulated points with their reprojection errors and uncertainty.

    Attributes
    ----------
    points : ndarray of shape (K, 3), float64, mm
    residuals : ndarray of shape (V, K, 2), float64, px
        Reprojected minus measured pixels, per view.
    condition_number : ndarray of shape (K,), float64
        Condition number of each point's stacked (whitened) projection
        Jacobian (2V, 3): 1 / sin(angle / 2) for two rays of equal pixel
        size; large means nearly parallel rays.
    covariance : ndarray of shape (K, 3, 3), float64, mm^2, or None
        First-order covariance of each point, when a pixel noise was given.
    view_names : tuple of str
    """

    points: np.ndarray
    residuals: np.ndarray
    condition_number: np.ndarray
    covariance: np.ndarray | None
    view_names: tuple[str, ...]

    @property
    def reprojection_errors(self) -> np.ndarray:
        """Distance (V, K) px between reprojected and measured pixels."""
        return np.linalg.norm(self.residuals, axis=2)

    @property
    def rms(self) -> np.ndarray:
        """Reprojection RMS (V,) px per view."""
        return np.sqrt(np.mean(np.sum(self.residuals**2, axis=2), axis=1))

    @property
    def std(self) -> np.ndarray | None:
        """Standard deviations (K, 3) mm along x, y, z, or None without a pixel noise."""
        if self.covariance is None:
            return None
        return np.sqrt(np.einsum("kii->ki", self.covariance))


def triangulate(
    views: Iterable[View | npt.ArrayLike],
    points2d: npt.ArrayLike | Sequence[npt.ArrayLike],
    *,
    refine: bool = False,
    pixel_sd: float | None = None,
    pixel_covariance: npt.ArrayLike | None = None,
    max_iterations: int = 50,
) -> Triangulation:
    """Triangulate 3D points from their pixels in two or more views.

    Parameters
    ----------
    views : sequence of View (or (3, 4) projection matrices), length V >= 2
    points2d : array_like of shape (V, K, 2), or a sequence of V arrays (K, 2)
        (u, v) pixels of the same K points in each view (u = column, v = row).
    refine : bool, default False
        Minimise the reprojection error by Levenberg-Marquardt after the
        linear solution (only changes perspective views' answers).
    pixel_sd : float, optional
        Standard deviation (px) of independent noise on u and v, for the
        covariance and the weighting.
    pixel_covariance : array_like, optional
        Pixel covariance (px^2) instead of ``pixel_sd``: shape (2, 2),
        (V, 2, 2) per view, or (V, K, 2, 2) per view and point.
    max_iterations : int, default 50
        Levenberg-Marquardt iterations at most.

    Returns
    -------
    Triangulation
        ``covariance`` is set when ``pixel_sd`` or ``pixel_covariance`` is given.

    Raises
    ------
    DegenerateGeometryError
        Fewer than 2 views, non-finite pixels, (nearly) parallel rays, or a
        point that lands behind the source of a perspective view.
    """
    views, uv = _inputs(views, points2d)
    V, K = uv.shape[:2]
    whiten = _whitening(V, K, pixel_sd, pixel_covariance)
    X = _linear(views, uv, None, None)
    _, _, w = projection_jacobians(views, X)
    w = np.abs(w)
    # a first guess on a source plane: leave its rows as they are
    w = np.where(w > 1e-12 * w.max(axis=0, keepdims=True), w, 1.0)
    X = _linear(views, uv, w, whiten)
    if refine:
        X = _levenberg_marquardt(views, uv, X, whiten, int(max_iterations))
    proj, J, w = projection_jacobians(views, X)
    _check_in_front(views, w)
    Jw = J if whiten is None else np.einsum("vkab,vkbj->vkaj", whiten, J)
    cond = _stacked_condition(Jw)
    worst = int(np.argmax(cond))
    check_condition(
        cond[worst],
        f"triangulation of point {worst} (of {K})",
        _ADVICE,
        warn_above=TRIANGULATION_WARN_CONDITION,
        fail_above=TRIANGULATION_FAIL_CONDITION,
    )
    cov = None
    if whiten is not None:
        cov = _spd_inverse(np.einsum("vkai,vkaj->kij", Jw, Jw))
    return Triangulation(X, proj - uv, cond, cov, tuple(v.name for v in views))


def reprojection_errors(
    views: Iterable[View | npt.ArrayLike], points3d: npt.ArrayLike, points2d: npt.ArrayLike | Sequence[npt.ArrayLike]
) -> np.ndarray:
    """Distance (V, K) px between the projections of ``points3d`` (K, 3) mm and measured ``points2d`` (V, K, 2) px."""
    views, uv = _inputs(views, points2d)
    X = finite_points(points3d, "points3d", 3)
    if len(X) != uv.shape[1]:
        raise InputError(f"parameter `points3d` has {len(X)} points but `points2d` has {uv.shape[1]} per view")
    return np.stack([np.linalg.norm(v.project(X) - p, axis=1) for v, p in zip(views, uv)])


def point_covariance(
    views: Iterable[View | npt.ArrayLike],
    points3d: npt.ArrayLike,
    *,
    pixel_sd: float | None = 1.0,
    pixel_covariance: npt.ArrayLike | None = None,
) -> np.ndarray:
    """First-order covariance (K, 3, 3) mm^2 of points triangulated from pixels with the given noise.

    This is how pixel error becomes 3D error: ``(sum_i J_i^T S_i^-1 J_i)^-1``
    with ``J_i`` the (2, 3) Jacobian of the pixels of each point in view i
    at ``points3d`` (K, 3) mm. The covariance scales with ``pixel_sd**2``.

    Raises
    ------
    DegenerateGeometryError
        When a point's rays are parallel (the covariance is unbounded).
    """
    views = _views(views)
    X = finite_points(points3d, "points3d", 3)
    if pixel_sd is None and pixel_covariance is None:
        raise InputError("give `pixel_sd` (px) or `pixel_covariance` (px^2) for the covariance")
    whiten = _whitening(len(views), len(X), pixel_sd if pixel_covariance is None else None, pixel_covariance)
    _, J, w = projection_jacobians(views, X)
    _check_in_front(views, w)
    Jw = np.einsum("vkab,vkbj->vkaj", whiten, J)
    cond = _stacked_condition(Jw)
    worst = int(np.argmax(cond))
    check_condition(
        cond[worst],
        f"the covariance of point {worst}",
        _ADVICE,
        warn_above=np.inf,
        fail_above=TRIANGULATION_FAIL_CONDITION,
    )
    return _spd_inverse(np.einsum("vkai,vkaj->kij", Jw, Jw))


def projection_jacobians(views: Sequence[View], points3d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels, their Jacobians and depths of points in each view.

    Parameters
    ----------
    views : sequence of View, length V
    points3d : ndarray of shape (K, 3), float64, mm

    Returns
    -------
    pixels : ndarray of shape (V, K, 2), px
    jacobians : ndarray of shape (V, K, 2, 3), px/mm
        d(u, v)/dX of each point in each view.
    w : ndarray of shape (V, K)
        Third homogeneous coordinate ``P[2] @ (X, 1)``; positive in front of
        a perspective view's source, 1 for parallel views.
    """
    X = np.asarray(points3d, dtype=np.float64)
    pixels, jac, ws = [], [], []
    for view in views:
        M, p4 = view.P[:, :3], view.P[:, 3]
        h = X @ M.T + p4
        w = h[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = h[:, :2] / w[:, None]
            J = (M[None, :2, :] - uv[:, :, None] * M[None, 2:3, :]) / w[:, None, None]
        pixels.append(uv)
        jac.append(J)
        ws.append(w)
    return np.stack(pixels), np.stack(jac), np.stack(ws)


# ---------------------------------------------------------------------- internals
def _views(views: Iterable[View | npt.ArrayLike]) -> list[View]:
    try:
        views = list(views)
    except TypeError as exc:
        raise InputError(f"parameter `views` must be a sequence of View objects, got {type(views).__name__}") from exc
    return [as_view(v, f"views[{i}]") for i, v in enumerate(views)]


def _inputs(
    views: Iterable[View | npt.ArrayLike], points2d: npt.ArrayLike | Sequence[npt.ArrayLike]
) -> tuple[list[View], np.ndarray]:
    views = _views(views)
    if len(views) < 2:
        raise DegenerateGeometryError(
            f"triangulation needs at least 2 views, got {len(views)}: a point seen in one view is known only up to "
            f"its ray; add a second view"
        )
    if isinstance(points2d, np.ndarray) and points2d.ndim == 3:
        items = list(points2d)
    else:
        try:
            items = list(points2d)
        except TypeError as exc:
            raise InputError(
                "parameter `points2d` must be an array (V, K, 2) or a sequence of V arrays (K, 2)"
            ) from exc
    if len(items) != len(views):
        raise InputError(
            f"parameter `points2d` must hold one (K, 2) array per view ({len(views)} views), got {len(items)}"
        )
    uv = [finite_points(p, f"points2d[{i}]", 2) for i, p in enumerate(items)]
    counts = {len(p) for p in uv}
    if len(counts) != 1:
        raise InputError(f"every view must give the same number of points, got {[len(p) for p in uv]}")
    return views, np.stack(uv)


def _whitening(V: int, K: int, pixel_sd: float | None, pixel_covariance: npt.ArrayLike | None) -> np.ndarray | None:
    """Matrices (V, K, 2, 2) that turn pixel residuals into unit-variance ones (L^-1 of S = L L^T), or None."""
    if pixel_sd is not None and pixel_covariance is not None:
        raise InputError("give either `pixel_sd` or `pixel_covariance`, not both")
    if pixel_sd is not None:
        sd = check_positive(pixel_sd, "pixel_sd")
        return np.broadcast_to(np.eye(2) / sd, (V, K, 2, 2))
    if pixel_covariance is None:
        return None
    S = as_array(pixel_covariance, "pixel_covariance")
    if S.shape == (2, 2):
        S = np.broadcast_to(S, (V, K, 2, 2))
    elif S.shape == (V, 2, 2):
        S = np.broadcast_to(S[:, None], (V, K, 2, 2))
    elif S.shape != (V, K, 2, 2):
        raise InputError(
            f"parameter `pixel_covariance` must have shape (2, 2), ({V}, 2, 2) or ({V}, {K}, 2, 2), got {S.shape}"
        )
    if not np.allclose(S, np.swapaxes(S, -1, -2), rtol=1e-10, atol=0):
        raise InputError("parameter `pixel_covariance` must be symmetric")
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError as exc:
        raise InputError(
            "parameter `pixel_covariance` must be positive definite (every variance > 0, |correlation| < 1)"
        ) from exc
    return np.linalg.inv(L)


def _linear(views: list[View], uv: np.ndarray, w: np.ndarray | None, whiten: np.ndarray | None) -> np.ndarray:
    """Least-squares solution (K, 3) of the stacked DLT rows (dissertation eq. 6.1), rows divided by ``w`` and
    whitened."""
    rows = []
    for i, view in enumerate(views):
        # first pass: perspective rows in mm of depth x px; second: divided by w, rows in px whatever P's scale
        P = view.P if (view.kind == "parallel" or w is not None) else view.P / np.linalg.norm(view.P[2, :3])
        A = uv[i][:, :, None] * P[2][None, None, :] - P[None, :2, :]  # (K, 2, 4)
        if w is not None:
            A = A / w[i][:, None, None]
        if whiten is not None:
            A = np.einsum("kab,kbj->kaj", whiten[i], A)
        rows.append(A)
    A = np.concatenate(rows, axis=1)  # (K, 2V, 4)
    C, b = A[:, :, :3], -A[:, :, 3]
    U, s, Vt = np.linalg.svd(C, full_matrices=False)
    tiny = s[:, :1] * 1e-14
    if np.any(s[:, 2:3] <= tiny):
        k = int(np.flatnonzero(s[:, 2] <= tiny[:, 0])[0])
        raise DegenerateGeometryError(f"triangulation of point {k}: {_ADVICE}")
    coef = np.einsum("kra,kr->ka", U, b) / s
    return np.einsum("kai,ka->ki", Vt, coef)


def _cost(
    views: Sequence[View], uv: np.ndarray, X: np.ndarray, whiten: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    proj, J, w = projection_jacobians(views, X)
    r = proj - uv
    if whiten is not None:
        r = np.einsum("vkab,vkb->vka", whiten, r)
        J = np.einsum("vkab,vkbj->vkaj", whiten, J)
    cost = np.sum(r**2, axis=(0, 2))
    behind = np.zeros(len(X), dtype=bool)
    for i, view in enumerate(views):
        if view.kind == "perspective":
            behind |= w[i] <= 0
    cost = np.where(behind | ~np.isfinite(cost), np.inf, cost)
    return cost, r, J, w


def _levenberg_marquardt(
    views: Sequence[View], uv: np.ndarray, X: np.ndarray, whiten: np.ndarray | None, max_iterations: int
) -> np.ndarray:
    """Minimise each point's (whitened) reprojection error; vectorised over points."""
    X = X.copy()
    lam = np.full(len(X), 1e-3)
    cost, r, J, _ = _cost(views, uv, X, whiten)
    active = np.isfinite(cost)
    for _ in range(max_iterations):
        if not active.any():
            break
        JtJ = np.einsum("vkai,vkaj->kij", J, J)
        Jtr = np.einsum("vkai,vka->ki", J, r)
        damped = JtJ + lam[:, None, None] * np.einsum("kii->ki", JtJ)[:, :, None] * np.eye(3)
        step = -np.linalg.solve(damped, Jtr[:, :, None])[:, :, 0]
        step[~active] = 0.0
        trial = X + step
        new_cost, new_r, new_J, _ = _cost(views, uv, trial, whiten)
        better = active & (new_cost <= cost)
        X[better] = trial[better]
        cost = np.where(better, new_cost, cost)
        r = np.where(better[None, :, None], new_r, r)
        J = np.where(better[None, :, None, None], new_J, J)
        lam = np.where(better, lam / 10.0, lam * 10.0)
        small = np.linalg.norm(step, axis=1) <= 1e-12 * (1.0 + np.linalg.norm(X, axis=1))
        active &= ~(small & better) & (lam < 1e12)
    return X


def _check_in_front(views: list[View], w: np.ndarray) -> None:
    for i, view in enumerate(views):
        if view.kind == "perspective":
            bad = np.flatnonzero(~(w[i] > 0))
            if len(bad):
                raise DegenerateGeometryError(
                    f"triangulated point {int(bad[0])} ({len(bad)} point(s) in all) lies behind the source of view "
                    f"{view.name!r}: "
                    "its pixels do not correspond between the views (check the point order), or the view's P has the "
                    "wrong sign"
                )


def _stacked_condition(J: np.ndarray) -> np.ndarray:
    """Condition number (K,) of each point's stacked Jacobian (V, K, 2, 3) -> (K, 2V, 3)."""
    V, K = J.shape[:2]
    stacked = np.transpose(J, (1, 0, 2, 3)).reshape(K, 2 * V, 3)
    s = np.linalg.svd(stacked, compute_uv=False)
    with np.errstate(divide="ignore"):
        return np.where(s[:, 2] > 0, s[:, 0] / s[:, 2], np.inf)


def _spd_inverse(A: np.ndarray) -> np.ndarray:
    """Inverse of symmetric positive-definite matrices (K, n, n): Cholesky, a jitter ladder, then eigenvalues."""
    n = A.shape[-1]
    eye = np.eye(n)
    try:
        L = np.linalg.cholesky(A)
        Linv = np.linalg.inv(L)
        return np.swapaxes(Linv, -1, -2) @ Linv
    except np.linalg.LinAlgError:
        pass
    out = np.empty_like(A)
    for k, a in enumerate(A):
        scale = np.trace(a) / n if np.trace(a) > 0 else 1.0
        for jitter in (0.0, 1e-12, 1e-10, 1e-8, 1e-6):
            try:
                Linv = np.linalg.inv(np.linalg.cholesky(a + jitter * scale * eye))
                out[k] = Linv.T @ Linv
                break
            except np.linalg.LinAlgError:
                continue
        else:
            vals, vecs = np.linalg.eigh(0.5 * (a + a.T))
            vals = np.maximum(vals, vals.max() * 1e-15)
            out[k] = (vecs / vals) @ vecs.T
    return out
