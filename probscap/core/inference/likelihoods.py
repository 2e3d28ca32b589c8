"""Likelihood terms of the posterior, vectorised over walkers: 3D landmarks, 2D landmark reprojection, silhouettes.

Every term scores world positions of its vertices, ``points`` (W, K, 3) mm
(one row per walker), and returns a log-likelihood (W,) up to a constant
that does not depend on the shape or pose. Every term also gives its
*Gaussian linearisation* at one configuration as
:class:`~probscap.core.observations.Observations` (the Gauss-Newton
approximation, with iteratively reweighted least-squares weights for the
robust loss): the reference Gaussian over all shape coefficients comes
from those (:func:`probscap.core.inference.posterior.linearized_reference`).

- :class:`Landmarks3D`: ``-½ Σ rᵀ Σ⁻¹ r`` for landmark positions known in 3D.
- :class:`Landmarks2D`: ``-½ Σ |uv(x) - p|² / σ²`` in one view (exactly
  Gaussian in 3D for a parallel view, linearised for a perspective one).
- :class:`Silhouette`: ``-c Σ ρ(d(uv(x_i)) / σ)`` over the outer rim
  vertices of the base shape in one view, with ``d`` the signed distance
  (px) to the detected contour, ``ρ`` a robust loss (Student-t, Huber or
  Gaussian) and ``c = min(1, spacing / correlation)`` the weight of
  neighbouring rim points whose contour errors are not independent. The rim
  vertices are those of the base shape (recomputed at every
  relinearisation): the silhouette of a slightly changed shape is, to first
  order, the projection of the old rim, since the surface is tangent to the
  rays there.

Each term carries a ``weight`` (tempering) multiplying its log-likelihood.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, check_positive
from probscap.core.observations import Observations
from probscap.errors import InputError

if TYPE_CHECKING:
    from probscap.core.contours import Contours
    from probscap.core.geometry.view import View
    from probscap.core.inference._distance import SignedDistanceField
    from probscap.core.mesh.mesh import Mesh

__all__ = [
    "robust_loss",
    "robust_weight",
    "Term",
    "Landmarks3D",
    "Landmarks2D",
    "Silhouette",
    "project",
    "outer_boundary_rim",
]


def robust_loss(r: npt.ArrayLike, kind: str = "student_t", *, df: float = 5.0, threshold: float = 2.0) -> np.ndarray:
    """The loss ``ρ(r)`` of residuals ``r`` in standard deviations: the negative log-likelihood up to a constant.

    ``gaussian``: ``r²/2``. ``huber``: ``r²/2`` for ``|r| <= threshold``,
    ``threshold (|r| - threshold/2)`` beyond (its influence ``ρ'`` is
    bounded by ``threshold``). ``student_t``: ``(df + 1)/2 log(1 + r²/df)``
    (its influence ``ρ' = (df + 1) r / (df + r²)`` falls back to 0 for
    gross outliers: it redescends).
    """
    r = np.asarray(r, dtype=np.float64)
    if kind == "gaussian":
        return 0.5 * r * r
    if kind == "huber":
        a = np.abs(r)
        return np.where(a <= threshold, 0.5 * r * r, threshold * (a - 0.5 * threshold))
    if kind == "student_t":
        return 0.5 * (df + 1.0) * np.log1p(r * r / df)
    raise InputError(f"unknown loss {kind!r}; use 'student_t', 'huber' or 'gaussian'")


def robust_weight(r: npt.ArrayLike, kind: str = "student_t", *, df: float = 5.0, threshold: float = 2.0) -> np.ndarray:
    """The IRLS weight ``ρ'(r) / r`` (> 0): the curvature a Gaussian approximation gives each residual."""
    r = np.asarray(r, dtype=np.float64)
    if kind == "gaussian":
        return np.ones_like(r)
    if kind == "huber":
        a = np.abs(r)
        return np.where(a <= threshold, 1.0, threshold / np.maximum(a, 1e-300))
    if kind == "student_t":
        return (df + 1.0) / (df + r * r)
    raise InputError(f"unknown loss {kind!r}; use 'student_t', 'huber' or 'gaussian'")


def project(view: View, points: npt.ArrayLike) -> np.ndarray:
    """Pixels (..., 2) of world points (..., 3) mm in ``view`` (parallel or perspective), vectorised."""
    P = view.P
    X = np.asarray(points, dtype=np.float64)
    if view.kind == "parallel":
        return X @ P[:2, :3].T + P[:2, 3]
    h = X @ P[:, :3].T + P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[..., :2] / h[..., 2:3]


def outer_boundary_rim(
    mesh: Mesh, view: View, *, offset_px: float = 1.5, closing_px: float = 2.0, envelope_px: float = 0.3
) -> tuple[np.ndarray, np.ndarray]:
    """Rim vertices of ``mesh`` on the outer boundary of its projection in ``view``, as a detector sees it: ids (R,),
    pixels (R, 2).

    :func:`probscap.core.geometry.silhouette.outer_rim` keeps rim vertices whose
    outward neighbourhood (``offset_px``) is not covered by the projected
    mesh. Two kinds pass that test but are not on the silhouette a detector
    reports, and would be scored against a contour they never reach:

    - rim vertices at the bottom of a narrow pocket or on the rim of a hole
      (the gap a thin process leaves against the blade): detected contours
      are outer boundaries smoothed over a pixel or two. The projection is
      closed morphologically with a disk of radius ``closing_px`` and its
      holes filled; a vertex is kept when the point ``offset_px`` outside
      it is not covered by that;
    - rim vertices up to ``offset_px`` *inside* the outline (a fold of the
      surface seen just within it): a vertex is kept only when it lies
      within ``envelope_px`` of the outline of the projection itself.
    """
    from scipy import ndimage

    from probscap.core.geometry.silhouette import _covered, outer_rim, silhouette_contours, silhouette_mask

    ids, uv, n2 = outer_rim(mesh, view, offset_px=offset_px)
    if len(ids) == 0:
        return ids, uv
    mask, s = silhouette_mask(mesh, view, supersample=2)
    r = max(1, int(round(closing_px * s)))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = xx * xx + yy * yy <= r * r
    closed = ndimage.binary_closing(np.pad(mask, r + 1), structure=disk)[r + 1 : -(r + 1), r + 1 : -(r + 1)]
    filled = ndimage.binary_fill_holes(closed | mask)
    keep = ~_covered(filled, s, uv + offset_px * n2)
    outline = silhouette_contours(mesh, view, supersample=4)
    if not outline.is_empty:
        keep &= outline.distance_to(uv) <= envelope_px
    return ids[keep], uv[keep]


class Term:
    """A likelihood term: vertices it looks at, a vectorised log-likelihood and its Gaussian linearisation."""

    #: Name used in config (`[inference] terms`, `weights`) and reports.
    name: str = "term"
    weight: float = 1.0
    vertex_ids: np.ndarray

    def log_likelihood(self, points: npt.ArrayLike) -> np.ndarray:  # pragma: no cover - abstract
        """Log-likelihood (W,) of world positions ``points`` (W, K, 3) mm of :attr:`vertex_ids`."""
        raise NotImplementedError

    def linearize(self, points: npt.ArrayLike) -> Observations:  # pragma: no cover - abstract
        """The Gaussian approximation of ``weight x log-likelihood`` at positions ``points`` (K, 3) mm."""
        raise NotImplementedError

    def at(self, mesh: Mesh) -> Term:
        """The term re-derived at a base shape (world-frame Mesh); most terms do not depend on it."""
        return self

    def restored(self, vertex_ids: npt.ArrayLike, density: float = 1.0) -> Term:
        """The term on stored vertex ids (a saved setup); only terms whose vertices depend on the shape change."""
        return self

    def summary(self) -> dict:
        return {"name": self.name, "weight": self.weight, "vertices": int(len(self.vertex_ids))}

    def _points(self, points: npt.ArrayLike) -> np.ndarray:
        X = np.asarray(points, dtype=np.float64)
        if X.ndim == 2:
            X = X[None]
        if X.ndim != 3 or X.shape[1:] != (len(self.vertex_ids), 3):
            raise InputError(
                f"term {self.name!r}: `points` must have shape (W, {len(self.vertex_ids)}, 3), got {np.shape(points)}"
            )
        return X


def _covariances(value: float | npt.ArrayLike, K: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        sd = check_positive(arr, name)
        return np.broadcast_to(np.eye(3) * sd * sd, (K, 3, 3)).copy()
    if arr.shape == (K, 3, 3):
        C = as_array(arr, name, shape=(K, 3, 3))
        ev = np.linalg.eigvalsh(0.5 * (C + np.swapaxes(C, 1, 2)))
        if np.any(ev <= 0):
            raise InputError(
                f"parameter `{name}` must hold positive-definite covariances (mm²); landmark "
                f"{int(np.flatnonzero(np.any(ev <= 0, axis=1))[0])} has eigenvalues "
                f"{ev[np.any(ev <= 0, axis=1)][0].tolist()}"
            )
        return C
    raise InputError(
        f"parameter `{name}` must be a standard deviation (mm) or covariances of shape ({K}, 3, 3), got "
        f"shape {arr.shape}"
    )


class Landmarks3D(Term):
    """Landmarks known in 3D: ``-½ Σ_k (x_k - y_k)ᵀ Σ_k⁻¹ (x_k - y_k)``.

    Parameters
    ----------
    vertex_ids : ndarray of shape (K,), int
        Model vertices of the landmarks.
    targets : ndarray of shape (K, 3), float64, mm
    noise : float (SD, mm) or ndarray of shape (K, 3, 3) (covariances, mm²)
    weight : float
    labels : sequence of str, optional
    """

    name = "landmarks3d"

    def __init__(
        self,
        vertex_ids: npt.ArrayLike,
        targets: npt.ArrayLike,
        noise: float | npt.ArrayLike = 1.0,
        *,
        weight: float = 1.0,
        labels: Sequence[str] | None = None,
    ) -> None:
        self.vertex_ids = np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
        K = len(self.vertex_ids)
        if K == 0:
            raise InputError("the 3D landmark term needs at least one landmark")
        self.targets = as_array(targets, "targets", shape=(K, 3), copy=True)
        self.covariance = _covariances(noise, K, "noise")
        self.precision = np.linalg.inv(self.covariance)
        self.weight = check_positive(weight, "weight")
        self.labels = tuple(labels) if labels is not None else tuple(str(i) for i in self.vertex_ids)

    def log_likelihood(self, points: npt.ArrayLike) -> np.ndarray:
        r = self._points(points) - self.targets
        return -0.5 * self.weight * np.einsum("wki,wki->w", (r[:, :, None, :] @ self.precision)[:, :, 0, :], r)

    def linearize(self, points: npt.ArrayLike) -> Observations:
        return Observations.from_covariance(
            self.vertex_ids,
            self.targets,
            self.covariance / self.weight,
            kinds=("landmark",) * len(self.vertex_ids),
            labels=self.labels,
        )


class Landmarks2D(Term):
    """2D landmarks in one view: ``-½ Σ_k |uv(x_k) - p_k|² / σ²`` (pixels).

    Parameters
    ----------
    view : View
    vertex_ids : ndarray of shape (K,), int
    pixels : ndarray of shape (K, 2), float64, (u, v) px
    sd_px : float
        SD of u and of v, px.
    weight : float
    labels : sequence of str, optional
    """

    name = "landmarks2d"

    def __init__(
        self,
        view: View,
        vertex_ids: npt.ArrayLike,
        pixels: npt.ArrayLike,
        sd_px: float = 1.0,
        *,
        weight: float = 1.0,
        labels: Sequence[str] | None = None,
    ) -> None:
        self.view = view
        self.vertex_ids = np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
        K = len(self.vertex_ids)
        if K == 0:
            raise InputError(f"the 2D landmark term of view {view.name!r} needs at least one landmark")
        self.pixels = as_array(pixels, "pixels", shape=(K, 2), copy=True)
        self.sd_px = check_positive(sd_px, "sd_px")
        self.weight = check_positive(weight, "weight")
        self.labels = tuple(labels) if labels is not None else tuple(str(i) for i in self.vertex_ids)

    def log_likelihood(self, points: npt.ArrayLike) -> np.ndarray:
        r = project(self.view, self._points(points)) - self.pixels
        out = -0.5 * self.weight * np.einsum("wki,wki->w", r, r) / self.sd_px**2
        return np.where(np.isfinite(out), out, -np.inf)

    def linearize(self, points: npt.ArrayLike) -> Observations:
        from probscap.core.geometry.triangulation import projection_jacobians

        X = as_array(points, "points", shape=(len(self.vertex_ids), 3))
        uv, J, _ = projection_jacobians([self.view], X)
        uv, J = uv[0], J[0]
        P = self.weight * np.einsum("kai,kaj->kij", J, J) / self.sd_px**2
        step = np.einsum("kia,ka->ki", np.linalg.pinv(J), self.pixels - uv)  # min-norm move onto the pixel's ray
        return Observations.from_precision(
            self.vertex_ids,
            X + step,
            P,
            kinds=("landmark",) * len(self.vertex_ids),
            labels=tuple(f"{self.view.name}:{lab}" for lab in self.labels),
        )

    def summary(self) -> dict:
        return {**super().summary(), "view": self.view.name, "sd_px": self.sd_px}


class Silhouette(Term):
    """Agreement of the projected rim of the shape with the detected contour in one view, with a robust loss.

    Parameters
    ----------
    view : View
    contours : Contours
        The detected silhouette (all its polylines are used).
    sd_px : float
        SD of the contour about the true silhouette, px.
    loss : {"student_t", "huber", "gaussian"}
    df : float
        Student-t degrees of freedom.
    threshold : float
        Huber threshold, SDs.
    correlation_px : float
        Arc length over which contour errors are correlated, px; rim
        vertices closer than that weigh ``spacing / correlation_px`` each.
    weight : float
    vertex_ids : ndarray of shape (K,), int, optional
        Rim vertices to score; set by :meth:`at` from a base shape.
    """

    name = "silhouette"

    def __init__(
        self,
        view: View,
        contours: Contours | None,
        sd_px: float = 0.5,
        *,
        loss: str = "student_t",
        df: float = 5.0,
        threshold: float = 2.0,
        correlation_px: float = 3.0,
        weight: float = 1.0,
        vertex_ids: npt.ArrayLike | None = None,
        _field: SignedDistanceField | None = None,
    ) -> None:
        from probscap.core.inference._distance import SignedDistanceField

        if loss not in ("student_t", "huber", "gaussian"):
            raise InputError(f"parameter `loss` must be 'student_t', 'huber' or 'gaussian', got {loss!r}")
        self.view = view
        self.contours = contours
        self.sd_px = check_positive(sd_px, "sd_px")
        self.loss = loss
        self.df = check_positive(df, "df")
        self.threshold = check_positive(threshold, "threshold")
        self.correlation_px = check_positive(correlation_px, "correlation_px", strict=False)
        self.weight = check_positive(weight, "weight")
        if _field is None:
            if contours is None or contours.is_empty:
                raise InputError(
                    f"the silhouette term of view {view.name!r} needs a detected contour, got none; "
                    f"check the contour detection of that view"
                )
            _field = SignedDistanceField(contours.polylines, view.image_shape)
        self.field = _field
        self.vertex_ids = (
            np.zeros(0, np.int64) if vertex_ids is None else np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
        )
        self.density = 1.0

    def at(self, mesh: Mesh) -> Silhouette:
        """The term on the outer rim vertices of ``mesh`` (world frame) in this view, thinned and weighted by their
        spacing.

        Only rim vertices on the outer boundary of the projected shape are
        used (:func:`outer_boundary_rim`), since detected contours are outer
        boundaries. Rim vertices closer than ``correlation_px / 2`` in the image carry
        the same contour error, so one per cell of that size is kept
        (the same information, half the work); the rest weigh
        ``min(1, spacing / correlation_px)`` each.
        """
        from scipy.spatial import cKDTree

        ids, uv = outer_boundary_rim(mesh, self.view)
        if len(ids) < 3:
            raise InputError(
                f"the shape's silhouette in view {self.view.name!r} has {len(ids)} outer rim vertices; "
                f"it does not project into the image: check the pose and the view"
            )
        if self.correlation_px > 0:
            cell = np.floor(uv / (0.5 * self.correlation_px)).astype(np.int64)
            _, keep = np.unique(cell, axis=0, return_index=True)
            keep = np.sort(keep)
            if len(keep) >= 3:
                ids, uv = ids[keep], uv[keep]
        spacing = float(np.median(cKDTree(uv).query(uv, k=2)[0][:, 1]))
        return self.restored(ids, 1.0 if self.correlation_px <= 0 else min(1.0, spacing / self.correlation_px))

    def restored(self, vertex_ids: npt.ArrayLike, density: float = 1.0) -> Silhouette:
        out = Silhouette(
            self.view,
            self.contours,
            self.sd_px,
            loss=self.loss,
            df=self.df,
            threshold=self.threshold,
            correlation_px=self.correlation_px,
            weight=self.weight,
            vertex_ids=vertex_ids,
            _field=self.field,
        )
        out.density = float(density)
        return out

    def residuals(self, points: npt.ArrayLike) -> np.ndarray:
        """Signed distances (W, K) of the projected vertices from the contour, in SDs (positive outside)."""
        uv = project(self.view, self._points(points))
        r = self.field(uv) / self.sd_px
        return np.where(np.all(np.isfinite(uv), axis=-1), r, np.inf)

    def log_likelihood(self, points: npt.ArrayLike) -> np.ndarray:
        if len(self.vertex_ids) == 0:
            raise InputError(
                f"the silhouette term of view {self.view.name!r} has no rim vertices yet; derive it at a "
                f"base shape with .at(mesh)"
            )
        r = self.residuals(points)
        out = -self.weight * self.density * robust_loss(r, self.loss, df=self.df, threshold=self.threshold).sum(axis=1)
        return np.where(np.isfinite(out), out, -np.inf)

    def linearize(self, points: npt.ArrayLike) -> Observations:
        from probscap.core.geometry.triangulation import projection_jacobians

        X = as_array(points, "points", shape=(len(self.vertex_ids), 3))
        uv, J, _ = projection_jacobians([self.view], X)
        uv, J = uv[0], J[0]
        d = self.field(uv)
        g2 = self.field.gradient(uv)
        g = np.einsum("kai,ka->ki", J, g2)  # d(distance)/dX, px/mm
        gg = np.einsum("ki,ki->k", g, g)
        ok = gg > 1e-12
        w = robust_weight(d / self.sd_px, self.loss, df=self.df, threshold=self.threshold)
        prec = (self.weight * self.density * w / self.sd_px**2)[:, None, None] * np.einsum("ki,kj->kij", g, g)
        targets = X - (d / np.where(ok, gg, 1.0))[:, None] * g
        sel = np.flatnonzero(ok)
        return Observations.from_precision(
            self.vertex_ids[sel],
            targets[sel],
            prec[sel],
            kinds=("rim",) * len(sel),
            labels=(f"{self.view.name}:silhouette",) * len(sel),
        )

    def summary(self) -> dict:
        return {
            **super().summary(),
            "view": self.view.name,
            "sd_px": self.sd_px,
            "loss": self.loss,
            "density": self.density,
        }
