"""What a posterior gives a user: the mean mesh, per-vertex SD, credible bands, sample meshes, coverage.

Both the sampled posterior (:class:`PosteriorSamples`, from emcee) and the
analytic GP posterior (:class:`GaussianPosterior`, a
:class:`~probscap.core.shape.LowRankGP`) answer the same questions the same
way, so their bands and coverages compare directly.

**The credible band.** For vertex ``i`` with posterior mean ``x̄_i`` the
band at level ``q`` is the ball of radius ``r_q(i)`` about ``x̄_i`` that
holds a fraction ``q`` of the posterior's mass of that vertex: the
``q``-quantile of ``|x_i - x̄_i|`` over the samples (or, for the Gaussian,
of ``sqrt(Σ_j λ_ij z_j²)``, ``λ_ij`` the eigenvalues of the vertex's 3x3
covariance, by Monte Carlo with common draws). A true vertex position lies
in the band when ``|x_true,i - x̄_i| <= r_q(i)``; its *PIT value* is the
posterior probability of the ball through it, ``P(|x_i - x̄_i| <=
|x_true,i - x̄_i|)``, so the coverage at every level ``q`` is the fraction
of vertices with PIT ``<= q``, and a calibrated posterior has coverage ``q``
at every ``q``.

**The per-vertex SD** is ``sqrt(trace Σ_i)`` (mm), the RMS distance of the
vertex from its mean, as :meth:`LowRankGP.vertex_std`.

**Surface bands** (for truths not in correspondence with the model, such as
a real bone): the *surface PIT* of a point of the true surface is
``erf(d / (√2 σ_n))``, ``d`` its distance to the posterior mean surface and
``σ_n = sqrt(nᵀ Σ_i n)`` the posterior SD along the normal ``n`` at the
closest mean vertex ``i``: the point lies in the 95 % band when ``d <= 1.96 σ_n``.

**Unresolved model error.** A model whose blocks leave part of the model
error unresolved (:attr:`HierarchicalGP.unresolved_sd`, ``τ`` mm) adds an
independent ``N(0, τ²)`` displacement along the mean's normal at every
vertex: ``τ² n nᵀ`` in the covariance, and in the band radii and PIT values
(for samples, one such draw per sample and vertex, seeded).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, as_rng, check_probability
from probscap.core.mesh import Mesh
from probscap.errors import InputError

if TYPE_CHECKING:
    from probscap.core.inference.parameters import Parameterization
    from probscap.core.shape.gp import LowRankGP

__all__ = ["LEVELS", "PosteriorSamples", "GaussianPosterior", "coverage_from_pit", "surface_pit"]

#: Nominal levels of the calibration study and the reliability plot.
LEVELS = (0.5, 0.68, 0.8, 0.9, 0.95, 0.99)

_CHUNK = 64


def coverage_from_pit(pit: npt.ArrayLike, levels: Iterable[float] = LEVELS) -> dict[float, float]:
    """Coverage at each nominal level: the fraction of PIT values (N,) at or below it."""
    u = np.asarray(pit, dtype=np.float64)
    return {float(q): float(np.mean(u <= q)) for q in levels}


def surface_pit(mean: Mesh, covariance: npt.ArrayLike, truth: Mesh | npt.ArrayLike) -> np.ndarray:
    """Surface PIT values (M,) of the points of a true surface: ``erf(d / (√2 σ_n))`` (see the module text).

    Parameters
    ----------
    mean : Mesh
        The posterior mean surface (world frame, mm).
    covariance : ndarray of shape (N, 3, 3), mm²
        Posterior covariance of each mean vertex.
    truth : Mesh or ndarray of shape (M, 3), mm
        The true surface (any vertex layout): its vertices are scored.
    """
    from scipy.spatial import cKDTree
    from scipy.special import erf

    from probscap.core.mesh.metrics import point_to_surface_distance

    pts = truth.vertices if isinstance(truth, Mesh) else as_array(truth, "truth", shape=(None, 3))
    C = as_array(covariance, "covariance", shape=(mean.n_vertices, 3, 3))
    n = mean.vertex_normals()
    d = point_to_surface_distance(pts, mean)
    _, i = cKDTree(mean.vertices).query(pts)
    sd = np.sqrt(np.clip(np.einsum("ka,kab,kb->k", n[i], C[i], n[i]), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(sd > 0, erf(d / (np.sqrt(2.0) * np.where(sd > 0, sd, 1.0))), np.where(d > 0, 1.0, 0.0))


def model_error_sd(value: float | npt.ArrayLike, n_vertices: int) -> float | np.ndarray:
    """An unresolved model error SD checked: a float (every vertex) or a read-only (N,) array, mm, finite, >= 0."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        tau = float(a)
    elif a.shape == (n_vertices,):
        tau = a.copy()
        tau.setflags(write=False)
    else:
        raise InputError(
            f"parameter `unresolved_sd` must be a number or one per vertex ({n_vertices},), got shape {a.shape}"
        )
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InputError("parameter `unresolved_sd` must be finite and >= 0 (mm)")
    return tau


class _Summary:
    """Shared API of the two posteriors: needs ``mean_points``, ``vertex_covariance``, ``faces`` and ``pit``."""

    faces: np.ndarray
    unresolved_sd: float = 0.0

    def _unresolved_covariance(self) -> np.ndarray | float:
        """``τ² n nᵀ`` (N, 3, 3) along the mean's normals, or 0 without unresolved model error."""
        tau = np.asarray(self.unresolved_sd)
        if not np.any(tau > 0):
            return 0.0
        n = self.mean_mesh().vertex_normals()
        t2 = tau**2 if tau.ndim == 0 else (tau**2)[:, None, None]
        return t2 * np.einsum("ka,kb->kab", n, n)

    def surface_pit(self, truth: Mesh | npt.ArrayLike) -> np.ndarray:
        """Surface PIT values (M,) of the vertices of a true surface in any vertex layout (:func:`surface_pit`)."""
        return surface_pit(self.mean_mesh(), self.vertex_covariance(), truth)

    def surface_coverage(self, truth: Mesh | npt.ArrayLike, levels: Iterable[float] = LEVELS) -> dict[float, float]:
        """Fraction of the true surface's vertices within each level's band along the normal (1.96 σ_n at 0.95)."""
        return coverage_from_pit(self.surface_pit(truth), levels)

    def mean_mesh(self) -> Mesh:
        """The posterior mean mesh (world frame, mm)."""
        return Mesh(self.mean_points, self.faces)

    def vertex_std(self) -> np.ndarray:
        """``sqrt(trace)`` of each vertex's posterior covariance (N,), mm."""
        return np.sqrt(np.clip(np.einsum("kii->k", self.vertex_covariance()), 0.0, None))

    def coverage(self, truth: Mesh | npt.ArrayLike, levels: Iterable[float] = LEVELS) -> dict[float, float]:
        """Fraction of vertices whose true position lies in the band, at each level; ``truth`` a Mesh or points (N,
        3) mm."""
        return coverage_from_pit(self.pit(truth), levels)

    def _truth(self, truth: Mesh | npt.ArrayLike) -> np.ndarray:
        pts = truth.vertices if isinstance(truth, Mesh) else truth
        return as_array(pts, "truth", shape=(len(self.mean_points), 3))

    def errors(self, truth: Mesh | npt.ArrayLike) -> np.ndarray:
        """Distance (N,) mm of the posterior mean from a ground truth in correspondence."""
        return np.linalg.norm(self.mean_points - self._truth(truth), axis=1)


class PosteriorSamples(_Summary):
    """Posterior samples of pose and shape: parameter vectors and the rest coefficients' noise.

    Sample ``s`` has parameters ``theta[s]`` (pose, leading coefficients)
    and rest coefficients ``α_rest = mean(α_lead) + F z[s]``
    (:class:`~probscap.core.inference.parameters.RestConditional`); its
    vertices are computed on demand, in chunks.

    Parameters
    ----------
    parameterization : Parameterization
    theta : ndarray of shape (S, D)
    rest_noise : ndarray of shape (S, r - k), optional
        Standard-normal draws for the rest (zeros when absent: the rest at its conditional mean).
    log_prob : ndarray of shape (S,), optional
    unresolved_sd : float or ndarray of shape (N,), float64, mm
        Unresolved model error along the normal (module text), one for every vertex or one each
        (a Reconstruction's ``model_error_sd``), 0 by default.
    seed : int
        Seed of the draws of the unresolved model error in the band radii and PIT values.
    """

    def __init__(
        self,
        parameterization: Parameterization,
        theta: npt.ArrayLike,
        *,
        rest_noise: npt.ArrayLike | None = None,
        log_prob: npt.ArrayLike | None = None,
        unresolved_sd: float | npt.ArrayLike = 0.0,
        seed: int = 0,
    ) -> None:
        self.parameterization = parameterization
        self.theta = as_array(theta, "theta", shape=(None, parameterization.dim), copy=True)
        S = len(self.theta)
        if S < 2:
            raise InputError(f"need at least 2 posterior samples, got {S}")
        n_rest = parameterization.rest.n_rest
        self.rest_noise = (
            np.zeros((S, n_rest))
            if rest_noise is None
            else as_array(rest_noise, "rest_noise", shape=(S, n_rest), copy=True)
        )
        self.log_prob = (
            None if log_prob is None else as_array(log_prob, "log_prob", shape=(S,), finite=False, copy=True)
        )
        self.faces = parameterization.model.reference.faces
        self.unresolved_sd = model_error_sd(unresolved_sd, parameterization.model.n_vertices)
        self._seed = int(seed)
        self._mean = self._cov = self._dist = None

    def __len__(self) -> int:
        return len(self.theta)

    def __repr__(self) -> str:
        p = self.parameterization
        return f"PosteriorSamples({len(self)} samples, {p.dim} parameters, k = {p.k}, rest = {p.rest.mode!r})"

    @property
    def coefficients(self) -> np.ndarray:
        """Full shape coefficients (S, r) of every sample."""
        return self.parameterization.coefficients(self.theta, self.rest_noise)

    @property
    def poses(self) -> np.ndarray:
        """Each sample's pose (S, 4, 4) acting on the base model's world frame."""
        return self.parameterization.pose_matrices(self.theta)

    def points(self, index: int | slice | npt.ArrayLike | None = None, ids: npt.ArrayLike | None = None) -> np.ndarray:
        """World positions (s, K, 3) mm of vertices ``ids`` (all when None) of samples ``index`` (all when None)."""
        sel = np.arange(len(self)) if index is None else np.atleast_1d(np.arange(len(self))[index])
        th = self.theta[sel]
        coef = self.parameterization.coefficients(th, self.rest_noise[sel])
        return self.parameterization.points_of(th, coef, ids)

    def _chunks(self) -> Iterator[np.ndarray]:
        for a in range(0, len(self), _CHUNK):
            yield self.points(slice(a, a + _CHUNK))

    def _moments(self) -> tuple[np.ndarray, np.ndarray]:
        if self._mean is None:
            n = len(self)
            s1 = np.zeros((self.parameterization.model.n_vertices, 3))
            for X in self._chunks():
                s1 += X.sum(axis=0)
            mean = s1 / n
            s2 = np.zeros((len(mean), 3, 3))
            for X in self._chunks():
                d = X - mean
                s2 += np.einsum("ski,skj->kij", d, d)
            self._mean, self._cov = mean, s2 / (n - 1)
        return self._mean, self._cov

    @property
    def mean_points(self) -> np.ndarray:
        """Posterior mean of every vertex (N, 3), mm."""
        return self._moments()[0]

    def vertex_covariance(self) -> np.ndarray:
        """Sample covariance of every vertex (N, 3, 3), mm² (plus the unresolved model error's ``τ² n nᵀ``)."""
        return self._moments()[1] + self._unresolved_covariance()

    def distances(self) -> np.ndarray:
        """Distance (S, N) float32 mm of every sample's vertex from the posterior mean (unresolved error drawn)."""
        if self._dist is None:
            mean = self.mean_points
            tau = np.asarray(self.unresolved_sd)
            n = self.mean_mesh().vertex_normals() if np.any(tau > 0) else None
            gen = np.random.default_rng([self._seed, 11])
            rows = []
            for X in self._chunks():
                d = X - mean
                if n is not None:
                    d = d + (tau * gen.standard_normal(d.shape[:2]))[:, :, None] * n
                rows.append(np.linalg.norm(d, axis=2).astype(np.float32))
            self._dist = np.vstack(rows)
        return self._dist

    def radius(self, level: float = 0.95) -> np.ndarray:
        """Radius (N,) mm of the credible ball of each vertex at ``level``: the quantile of its distance from the
        mean."""
        q = check_probability(level, "level")
        return np.quantile(self.distances(), q, axis=0).astype(np.float64)

    def pit(self, truth: Mesh | npt.ArrayLike) -> np.ndarray:
        """Posterior probability (N,) of the ball about the mean through each true vertex (see the module doc)."""
        d_true = np.linalg.norm(self._truth(truth) - self.mean_points, axis=1)
        return np.mean(self.distances() <= d_true[None, :].astype(np.float32), axis=0)

    def mesh(self, i: int) -> Mesh:
        """Sample ``i`` as a mesh."""
        if not -len(self) <= int(i) < len(self):
            raise InputError(f"sample index {i} is out of range: there are {len(self)} samples")
        return Mesh(self.points(int(i))[0], self.faces)

    def write_meshes(self, folder: str | os.PathLike, n: int | None = None, *, suffix: str = ".ply") -> list[Path]:
        """Write ``n`` samples (evenly spaced; all when None) as meshes ``sample_0000.ply``, ... into ``folder``
        (atomically)."""
        from probscap.core.mesh import write_mesh

        folder = Path(folder)
        count = len(self) if n is None else max(1, min(int(n), len(self)))
        picks = np.unique(np.linspace(0, len(self) - 1, count).round().astype(int))
        return [write_mesh(self.mesh(int(i)), folder / f"sample_{j:04d}{suffix}") for j, i in enumerate(picks)]

    def save(self, path: str | os.PathLike) -> Path:
        """Write the parameter vectors, rest noise and log-probabilities to a ``.npz`` file (atomically)."""
        import io

        from probscap._util.atomic import write_bytes

        buf = io.BytesIO()
        arrays = {"theta": self.theta, "rest_noise": self.rest_noise, "names": np.array(self.parameterization.names)}
        if self.log_prob is not None:
            arrays["log_prob"] = self.log_prob
        np.savez_compressed(buf, **arrays)
        return write_bytes(path, buf.getvalue())


class GaussianPosterior(_Summary):
    """The analytic posterior (a LowRankGP) seen through the same summaries as :class:`PosteriorSamples`.

    Parameters
    ----------
    model : LowRankGP
        The posterior (world frame).
    n_draws : int
        Standard-normal draws behind the band radii and PIT values (shared by every vertex).
    rng : Generator, int or None
    unresolved_sd : float or ndarray of shape (N,), float64, mm
        Unresolved model error along the normal (module text; a Reconstruction's ``model_error_sd``), one for
        every vertex or one each, 0 by default.
    """

    def __init__(
        self,
        model: LowRankGP,
        *,
        n_draws: int = 4000,
        rng: np.random.Generator | int | None = 0,
        unresolved_sd: float | npt.ArrayLike = 0.0,
    ) -> None:
        self.model = model
        self.faces = model.reference.faces
        self.unresolved_sd = model_error_sd(unresolved_sd, model.n_vertices)
        self.mean_points = np.asarray(model.mean)
        self._cov = None
        z = as_rng(rng).standard_normal((int(n_draws), 3))
        self._z2 = z * z
        self._ev = None

    def __repr__(self) -> str:
        return f"GaussianPosterior({self.model!r})"

    def vertex_covariance(self) -> np.ndarray:
        if self._cov is None:
            self._cov = self.model.vertex_covariance() + self._unresolved_covariance()
        return self._cov

    def vertex_std(self) -> np.ndarray:
        return np.sqrt(self.model.vertex_std() ** 2 + self.unresolved_sd**2)

    def _eigenvalues(self) -> np.ndarray:
        if self._ev is None:
            self._ev = np.clip(np.linalg.eigvalsh(self.vertex_covariance()), 0.0, None)
        return self._ev

    def _squared_draws(self, a: int, b: int) -> np.ndarray:
        return self._z2 @ self._eigenvalues()[a:b].T  # (n_draws, b - a) squared distances

    def radius(self, level: float = 0.95) -> np.ndarray:
        q = check_probability(level, "level")
        N = len(self.mean_points)
        out = np.empty(N)
        for a in range(0, N, 512):
            out[a : a + 512] = np.sqrt(np.quantile(self._squared_draws(a, a + 512), q, axis=0))
        return out

    def pit(self, truth: Mesh | npt.ArrayLike) -> np.ndarray:
        d2 = np.sum((self._truth(truth) - self.mean_points) ** 2, axis=1)
        N = len(d2)
        out = np.empty(N)
        for a in range(0, N, 512):
            out[a : a + 512] = np.mean(self._squared_draws(a, a + 512) <= d2[None, a : a + 512], axis=0)
        return out
