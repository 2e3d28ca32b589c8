"""Observations of model vertices: what the correspondence plugins find and the GP posterior consumes.

One observation says "vertex ``point_id`` of the shape lies at ``target``
(mm), up to Gaussian noise". The noise is stored in its eigenbasis: three
orthonormal ``axes`` per observation and the noise ``variances`` (mm²)
along them, where a variance of ``0`` is an exact constraint and ``inf``
means that direction is not observed at all. That one form holds every
case the pipeline needs:

- a triangulated landmark: a full covariance (all variances finite);
- a silhouette point seen in one view: the precision ``Jᵀ S⁻¹ J`` of the
  pixel noise ``S`` through the projection Jacobian ``J``, which is zero
  along the ray (``inf`` variance there), so only the two coordinates
  across the ray are constrained;
- an exact constraint (zero noise).

:meth:`Observations.condition` hands them to
:meth:`~probscap.core.shape.LowRankGP.posterior` as covariances, as
precisions, or in two exact sequential steps when they mix exact and
unobserved directions (Bayes' rule applied twice gives the same posterior).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from probscap._util.validation import as_array
from probscap.errors import InputError

__all__ = ["Observations", "KINDS"]

#: Kinds of observation the built-in plugins make.
KINDS = ("landmark", "frontier", "rim", "other")

#: Largest |QᵀQ - I| accepted for the noise axes.
_ORTHO_TOL = 1e-8


def _eig_psd(matrices: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (K, 3) (clipped at 0) and eigenvectors (K, 3, 3) of symmetric PSD matrices."""
    scale = np.maximum(np.abs(matrices).max(axis=(1, 2)), 1e-300)
    asym = np.abs(matrices - np.swapaxes(matrices, 1, 2)).max(axis=(1, 2)) / scale
    bad = np.flatnonzero(asym > 1e-9)
    if len(bad):
        raise InputError(
            f"parameter `{name}`[{bad[0]}] is not symmetric (relative asymmetry {asym[bad[0]]:.2g}); "
            f"give symmetric 3x3 matrices"
        )
    w, Q = np.linalg.eigh(0.5 * (matrices + np.swapaxes(matrices, 1, 2)))
    neg = np.flatnonzero((w < -1e-9 * scale[:, None]).any(axis=1))
    if len(neg):
        raise InputError(
            f"parameter `{name}`[{neg[0]}] is not positive semi-definite (eigenvalues {w[neg[0]].tolist()})"
        )
    return np.clip(w, 0.0, None), Q


@dataclass(frozen=True, eq=False)
class Observations:
    """Noisy observations of vertex positions, in the world frame.

    Parameters
    ----------
    point_ids : ndarray of shape (K,), int64
        Observed model vertices (repeats allowed).
    targets : ndarray of shape (K, 3), float64, mm
        Where each vertex was observed.
    axes : ndarray of shape (K, 3, 3), float64
        Orthonormal columns: the directions of independent noise.
    variances : ndarray of shape (K, 3), float64, mm²
        Noise variance along each axis; ``0`` = exact, ``inf`` = not observed.
        Every observation must observe at least one direction.
    kinds : tuple of str, length K
        ``"landmark"``, ``"frontier"``, ``"rim"`` or ``"other"``.
    labels : tuple of str, length K
        A name per observation (landmark id, ``"AP:rim"``, ...).
    pixels : dict of str to ndarray of shape (K, 2), float64, (u, v) px
        Where each observation was seen in each view (NaN where not seen);
        for overlays and residual reports.
    provenance : dict
        JSON-able notes on how the observations were made (plugin, parameters, counts).
    """

    point_ids: np.ndarray
    targets: np.ndarray
    axes: np.ndarray
    variances: np.ndarray
    kinds: tuple = ()
    labels: tuple = ()
    pixels: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        ids = np.asarray(self.point_ids)
        if ids.ndim != 1 or (ids.size and ids.dtype.kind not in "iu"):
            raise InputError(
                f"parameter `point_ids` must be a 1-dimensional array of vertex ids (int), got dtype "
                f"{ids.dtype} and shape {ids.shape}"
            )
        ids = ids.astype(np.int64)
        if np.any(ids < 0):
            raise InputError(f"parameter `point_ids` must be >= 0, got {int(ids[ids < 0][0])}")
        K = len(ids)
        targets = as_array(self.targets, "targets", shape=(K, 3), copy=True)
        axes = as_array(self.axes, "axes", shape=(K, 3, 3), copy=True)
        var = as_array(self.variances, "variances", shape=(K, 3), finite=False, copy=True)
        if np.any(np.isnan(var)) or np.any(var < 0):
            raise InputError(
                "parameter `variances` must be >= 0 (mm²; inf for an unobserved direction), got NaN or a negative value"
            )
        if K and np.any(np.all(np.isinf(var), axis=1)):
            k = int(np.flatnonzero(np.all(np.isinf(var), axis=1))[0])
            raise InputError(f"observation {k} has infinite variance on every axis: it constrains nothing; drop it")
        if K:
            dev = np.abs(np.einsum("kai,kaj->kij", axes, axes) - np.eye(3)).max()
            if dev > _ORTHO_TOL:
                raise InputError(f"parameter `axes` must hold orthonormal columns (largest |QᵀQ - I| = {dev:.2g})")
        kinds = tuple(str(k) for k in self.kinds) if self.kinds else ("other",) * K
        labels = tuple(str(k) for k in self.labels) if self.labels else ("",) * K
        if len(kinds) != K or len(labels) != K:
            raise InputError(
                f"Observations needs one kind and one label per observation ({K}), got {len(kinds)} "
                f"kinds and {len(labels)} labels"
            )
        unknown = sorted(set(kinds) - set(KINDS))
        if unknown:
            raise InputError(f"unknown observation kind(s) {unknown}; kinds are: {', '.join(KINDS)}")
        pixels = {}
        for name, uv in dict(self.pixels).items():
            pixels[str(name)] = as_array(uv, f"pixels[{name!r}]", shape=(K, 2), finite=False, copy=True)
        for a in (ids, targets, axes, var, *pixels.values()):
            a.setflags(write=False)
        object.__setattr__(self, "point_ids", ids)
        object.__setattr__(self, "targets", targets)
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "variances", var)
        object.__setattr__(self, "kinds", kinds)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "pixels", pixels)
        object.__setattr__(self, "provenance", dict(self.provenance))

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls, *, provenance: dict | None = None) -> Observations:
        """No observation."""
        return cls(
            np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), provenance=provenance or {}
        )

    @classmethod
    def from_covariance(cls, point_ids, targets, covariance, **kwargs) -> Observations:
        """Observations with noise covariances.

        Parameters
        ----------
        point_ids : array_like of int, shape (K,)
        targets : array_like of shape (K, 3), mm
        covariance : float, array_like of shape (K, 3) or (K, 3, 3)
            One standard deviation (mm) for every coordinate, per-axis
            standard deviations (K, 3) mm, or covariances (K, 3, 3) mm²
            (PSD; zero eigenvalues are exact constraints).
        **kwargs
            ``kinds``, ``labels``, ``pixels``, ``provenance``.
        """
        ids = np.asarray(point_ids, dtype=np.int64).reshape(-1)
        K = len(ids)
        cov = np.asarray(covariance, dtype=np.float64)
        if cov.ndim == 0:
            sd = float(cov)
            if not sd >= 0 or not np.isfinite(sd):
                raise InputError(
                    f"parameter `covariance` (a standard deviation, mm) must be finite and >= 0, got {sd!r}"
                )
            axes, var = np.broadcast_to(np.eye(3), (K, 3, 3)).copy(), np.full((K, 3), sd * sd)
        elif cov.ndim == 2:
            sd = as_array(cov, "covariance", shape=(K, 3))
            if np.any(sd < 0):
                raise InputError("parameter `covariance` (per-axis standard deviations, mm) must be >= 0")
            axes, var = np.broadcast_to(np.eye(3), (K, 3, 3)).copy(), sd**2
        else:
            C = as_array(cov, "covariance", shape=(K, 3, 3))
            var, axes = _eig_psd(C, "covariance") if K else (np.zeros((0, 3)), np.zeros((0, 3, 3)))
        return cls(ids, targets, axes, var, **kwargs)

    @classmethod
    def from_precision(cls, point_ids, targets, precision, **kwargs) -> Observations:
        """Observations with noise precisions (inverse covariances, 1/mm²), possibly singular.

        A zero eigenvalue of a precision is a direction that is not observed
        (infinite variance): the ray of a point seen in one view.

        Parameters
        ----------
        point_ids : array_like of int, shape (K,)
        targets : array_like of shape (K, 3), mm
        precision : array_like of shape (K, 3, 3), 1/mm²
        **kwargs
            ``kinds``, ``labels``, ``pixels``, ``provenance``.
        """
        ids = np.asarray(point_ids, dtype=np.int64).reshape(-1)
        K = len(ids)
        P = as_array(precision, "precision", shape=(K, 3, 3))
        if K == 0:
            return cls(ids, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), **kwargs)
        p, axes = _eig_psd(P, "precision")
        scale = np.maximum(p.max(axis=1, keepdims=True), 1e-300)
        with np.errstate(divide="ignore"):
            var = np.where(p > 1e-12 * scale, 1.0 / np.where(p > 0, p, 1.0), np.inf)
        return cls(ids, targets, axes, var, **kwargs)

    # ------------------------------------------------------------------ views of the noise
    def __len__(self) -> int:
        return len(self.point_ids)

    @property
    def is_empty(self) -> bool:
        return len(self.point_ids) == 0

    @property
    def exact(self) -> np.ndarray:
        """Whether each observation has an exact (zero-variance) direction, (K,) bool."""
        return np.any(self.variances == 0, axis=1)

    @property
    def ray_degenerate(self) -> np.ndarray:
        """Whether each observation leaves a direction unobserved (infinite variance), (K,) bool."""
        return np.any(np.isinf(self.variances), axis=1)

    @property
    def covariance(self) -> np.ndarray:
        """Noise covariances (K, 3, 3) mm²; raises for observations with an unobserved direction."""
        if np.any(self.ray_degenerate):
            k = int(np.flatnonzero(self.ray_degenerate)[0])
            raise InputError(
                f"observation {k} ({self.kinds[k]} {self.labels[k]!r}) has an unobserved direction "
                f"(infinite variance): it has a precision, not a covariance"
            )
        return np.einsum("kai,ki,kbi->kab", self.axes, self.variances, self.axes)

    @property
    def precision(self) -> np.ndarray:
        """Noise precisions (K, 3, 3) 1/mm², zero along unobserved directions; raises for exact observations."""
        if np.any(self.exact):
            k = int(np.flatnonzero(self.exact)[0])
            raise InputError(
                f"observation {k} ({self.kinds[k]} {self.labels[k]!r}) is exact (zero variance): its "
                f"precision is infinite"
            )
        with np.errstate(divide="ignore"):
            inv = np.where(np.isinf(self.variances), 0.0, 1.0 / self.variances)
        return np.einsum("kai,ki,kbi->kab", self.axes, inv, self.axes)

    def count(self) -> dict[str, int]:
        """Number of observations of each kind."""
        out: dict[str, int] = {}
        for k in self.kinds:
            out[k] = out.get(k, 0) + 1
        return out

    # ------------------------------------------------------------------ combination
    def subset(self, index) -> Observations:
        """The observations selected by a boolean mask (K,) or an index array."""
        idx = np.asarray(index)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise InputError(f"a boolean selection must have shape ({len(self)},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64).reshape(-1)
        return Observations(
            self.point_ids[idx],
            self.targets[idx],
            self.axes[idx],
            self.variances[idx],
            tuple(self.kinds[i] for i in idx),
            tuple(self.labels[i] for i in idx),
            {k: v[idx] for k, v in self.pixels.items()},
            self.provenance,
        )

    @classmethod
    def concatenate(cls, parts, *, provenance: dict | None = None) -> Observations:
        """All observations of ``parts`` (a sequence of Observations) in order.

        Pixels of views that a part does not have are NaN for its rows; the
        provenance is a list of the parts' provenances unless given.
        """
        parts = [p for p in parts if p is not None]
        if not parts:
            return cls.empty(provenance=provenance)
        for i, p in enumerate(parts):
            if not isinstance(p, Observations):
                raise InputError(f"parts[{i}] must be Observations, got {type(p).__name__}")
        views = []
        for p in parts:
            views += [v for v in p.pixels if v not in views]
        pixels = {v: np.vstack([p.pixels.get(v, np.full((len(p), 2), np.nan)) for p in parts]) for v in views}
        return cls(
            np.concatenate([p.point_ids for p in parts]),
            np.vstack([p.targets for p in parts]),
            np.concatenate([p.axes for p in parts]),
            np.vstack([p.variances for p in parts]),
            sum((p.kinds for p in parts), ()),
            sum((p.labels for p in parts), ()),
            pixels,
            provenance if provenance is not None else {"parts": [p.provenance for p in parts]},
        )

    def __add__(self, other: Observations) -> Observations:
        if not isinstance(other, Observations):
            return NotImplemented
        return Observations.concatenate([self, other])

    def transformed(self, matrix) -> Observations:
        """The observations moved by a rigid or similarity 4x4 transform (targets, axes; variances scale by s²)."""
        T = as_array(matrix, "matrix", shape=(4, 4))
        A = T[:3, :3]
        det = float(np.linalg.det(A))
        if not det > 0:
            raise InputError("parameter `matrix` must be a rigid or similarity transform without reflection")
        s = det ** (1.0 / 3.0)
        R = A / s
        if float(np.abs(R.T @ R - np.eye(3)).max()) > 1e-9:
            raise InputError(
                "parameter `matrix` has shear or anisotropic scale; only rigid or similarity transforms "
                "keep the noise model"
            )
        return Observations(
            self.point_ids,
            self.targets @ A.T + T[:3, 3],
            np.einsum("ab,kbi->kai", R, self.axes),
            self.variances * s * s,
            self.kinds,
            self.labels,
            self.pixels,
            self.provenance,
        )

    # ------------------------------------------------------------------ use
    def check_ids(self, n_vertices: int, *, where: str = "observations") -> None:
        """Raise :class:`InputError` when a vertex id is not below ``n_vertices``."""
        bad = np.flatnonzero(self.point_ids >= n_vertices)
        if len(bad):
            k = int(bad[0])
            raise InputError(
                f"{where}: observation {k} ({self.kinds[k]} {self.labels[k]!r}) names vertex {int(self.point_ids[k])}, "
                f"but the model has {n_vertices} vertices; make the observations with the same model"
            )

    def condition(self, model):
        """The posterior of ``model`` (a LowRankGP) given these observations, in closed form.

        Covariance observations (finite variances, zeros allowed) and
        precision observations (infinite variances allowed) go through
        :meth:`LowRankGP.posterior`; when both exact and unobserved
        directions occur, the exact-or-finite ones are conditioned on first
        and the rest on that posterior (the same posterior, by Bayes' rule).
        """
        if self.is_empty:
            raise InputError("there are no observations to condition on; the correspondence found nothing")
        self.check_ids(model.n_vertices)
        degenerate = self.ray_degenerate
        if not degenerate.any():
            return model.posterior(self.point_ids, self.targets, self.covariance)
        if not self.exact.any():
            return model.posterior(self.point_ids, self.targets, precision=self.precision)
        first, second = self.subset(~degenerate), self.subset(degenerate)
        return first.condition(model).posterior(second.point_ids, second.targets, precision=second.precision)

    def mahalanobis(self, points) -> np.ndarray:
        """Noise-whitened distance (K,) of model positions ``points`` (K, 3) mm from the targets (unobserved directions
        ignored).

        Exact directions count as variance 1e-12 mm².
        """
        X = as_array(points, "points", shape=(len(self), 3))
        r = np.einsum("kai,ka->ki", self.axes, X - self.targets)
        with np.errstate(divide="ignore"):
            inv = np.where(np.isinf(self.variances), 0.0, 1.0 / np.maximum(self.variances, 1e-12))
        return np.sqrt(np.sum(r * r * inv, axis=1))

    def summary(self) -> dict:
        """A JSON-able summary: counts by kind, and the provenance."""
        return {
            "n": len(self),
            "by_kind": self.count(),
            "ray_degenerate": int(np.count_nonzero(self.ray_degenerate)),
            "provenance": self.provenance,
        }

    def __repr__(self) -> str:
        counts = ", ".join(f"{k}={n}" for k, n in self.count().items())
        return f"Observations({len(self)}: {counts})"
