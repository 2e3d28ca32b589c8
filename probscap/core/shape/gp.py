"""The statistical shape model: a low-rank Gaussian process on a reference mesh.

``x = mean + B diag(√λ) α`` with ``α ~ N(0, I_r)``: the vertex positions
``x`` (N, 3) mm of every instance share the reference's faces. Names follow
Scalismo (``instance``, ``sample``, ``coefficients``, ``logpdf``,
``truncate``, ``marginal``, ``posterior``); every method returns a new
model and mutates nothing.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from probscap._util.validation import as_array, as_rng, check_positive
from probscap.core.mesh import Mesh
from probscap.errors import InputError

__all__ = ["LowRankGP", "ORTHONORMAL_TOL"]

#: Largest entry of ``|BᵀB - I|`` accepted for a basis given to the constructor.
ORTHONORMAL_TOL = 1e-6


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class LowRankGP:
    """A low-rank Gaussian process shape model on a reference mesh.

    Parameters
    ----------
    reference : Mesh or ndarray of shape (N, 3)
        The reference surface; its faces are shared by every instance. A
        point array gives a point-cloud model (no faces).
    mean : ndarray of shape (N, 3), float64, mm, optional
        Mean vertex positions (absolute, not displacements); the reference
        vertices when omitted.
    basis : ndarray of shape (3N, r), float64
        Orthonormal columns; rows interleaved x1, y1, z1, x2, ...
    eigenvalues : ndarray of shape (r,), float64, mm²
        Variance of each component (>= 0), in the order of the columns.
    noise_variance : float, mm², default 0
        Observation noise assumed when a method is given no noise.
    landmark_ids : dict of str to int, optional
        Named landmarks -> vertex ids (A..F for the scapula).
    info : dict of str to str, optional
        How the model was built (kernel, data); written to statismo's
        ``modelinfo``.

    Attributes
    ----------
    approximation : ApproximationReport or None
        The low-rank error report, for models built from a kernel.
    """

    def __init__(
        self,
        reference,
        mean=None,
        basis=None,
        eigenvalues=None,
        *,
        noise_variance: float = 0.0,
        landmark_ids: dict | None = None,
        info: dict | None = None,
        _check: bool = True,
    ):
        if not isinstance(reference, Mesh):
            reference = Mesh(as_array(reference, "reference", shape=(None, 3)), np.zeros((0, 3), np.int64))
        self._reference = reference
        N = reference.n_vertices
        mu = reference.vertices.copy() if mean is None else as_array(mean, "mean", shape=(N, 3), copy=True)
        if basis is None or eigenvalues is None:
            raise InputError("a LowRankGP needs `basis` (3N, r) and `eigenvalues` (r,)")
        B = as_array(basis, "basis", shape=(3 * N, None), copy=_check)
        lam = as_array(eigenvalues, "eigenvalues", shape=(B.shape[1],), copy=_check)
        if _check:
            if np.any(lam < 0):
                k = int(np.flatnonzero(lam < 0)[0])
                raise InputError(
                    f"parameter `eigenvalues` must be >= 0 (variances, mm²), got {lam[k]!r} at component {k}"
                )
            if B.shape[1]:
                dev = float(np.abs(B.T @ B - np.eye(B.shape[1])).max())
                if dev > ORTHONORMAL_TOL:
                    raise InputError(
                        f"the columns of `basis` are not orthonormal (largest |BᵀB - I| = {dev:.3g}); "
                        "build the model with LowRankGP.from_factor(reference, mean, factor) to orthonormalise it"
                    )
        self._mean = _readonly(mu)
        self._basis = _readonly(B)
        self._eigenvalues = _readonly(lam)
        self._noise_variance = check_positive(noise_variance, "noise_variance", strict=False)
        ids = {}
        for k, v in dict(landmark_ids or {}).items():
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) < N:
                raise InputError(f"landmark {k!r} must be a vertex id in [0, {N}), got {v!r}")
            ids[str(k)] = int(v)
        self._landmark_ids = ids
        self.info: dict = {str(k): str(v) for k, v in dict(info or {}).items()}
        self.approximation = None
        self._W = None

    # ------------------------------------------------------------------ attributes
    @property
    def reference(self) -> Mesh:
        return self._reference

    @property
    def mean(self) -> np.ndarray:
        """Mean vertex positions (N, 3), mm."""
        return self._mean

    @property
    def basis(self) -> np.ndarray:
        """Orthonormal basis (3N, r), rows interleaved x1, y1, z1, ..."""
        return self._basis

    @property
    def eigenvalues(self) -> np.ndarray:
        """Component variances (r,), mm²."""
        return self._eigenvalues

    @property
    def noise_variance(self) -> float:
        return self._noise_variance

    @property
    def landmark_ids(self) -> dict[str, int]:
        """Named landmarks -> vertex ids (a copy)."""
        return dict(self._landmark_ids)

    @property
    def rank(self) -> int:
        return self._basis.shape[1]

    @property
    def n_vertices(self) -> int:
        return self._reference.n_vertices

    @property
    def scaled_basis(self) -> np.ndarray:
        """``B diag(√λ)`` (3N, r), mm: instances are ``mean + scaled_basis @ α``."""
        if self._W is None:
            self._W = _readonly(self._basis * np.sqrt(self._eigenvalues))
        return self._W

    def __repr__(self) -> str:
        return f"LowRankGP(n_vertices={self.n_vertices}, rank={self.rank}, landmarks={sorted(self._landmark_ids)})"

    def _derive(
        self,
        *,
        reference=None,
        mean=None,
        basis=None,
        eigenvalues=None,
        landmark_ids=None,
        noise_variance=None,
        info=None,
    ):
        """A new model sharing what is not replaced (no re-validation of trusted arrays)."""
        out = LowRankGP(
            self._reference if reference is None else reference,
            self._mean if mean is None else mean,
            self._basis if basis is None else basis,
            self._eigenvalues if eigenvalues is None else eigenvalues,
            noise_variance=self._noise_variance if noise_variance is None else noise_variance,
            landmark_ids=self._landmark_ids if landmark_ids is None else landmark_ids,
            info=self.info if info is None else info,
            _check=False,
        )
        return out

    # ------------------------------------------------------------------ ids
    def point_ids(self, point_ids) -> np.ndarray:
        """Vertex ids (K,) int64 from ints and/or landmark names."""
        arr = np.asarray(point_ids) if not isinstance(point_ids, (str, int, np.integer)) else None
        if arr is not None and arr.dtype.kind in "iu":
            ids = arr.reshape(-1).astype(np.int64)
            bad = ids[(ids < 0) | (ids >= self.n_vertices)]
            if len(bad):
                raise InputError(
                    f"point id {int(bad[0])} is out of range: the model has {self.n_vertices} vertices "
                    f"(0..{self.n_vertices - 1})"
                )
            return ids
        items = [point_ids] if arr is None else list(np.ravel(np.asarray(point_ids, dtype=object)))
        out = np.empty(len(items), dtype=np.int64)
        for k, v in enumerate(items):
            if isinstance(v, str):
                if v not in self._landmark_ids:
                    raise InputError(
                        f"unknown landmark {v!r}; this model has: {', '.join(sorted(self._landmark_ids)) or '(none)'}"
                    )
                out[k] = self._landmark_ids[v]
            elif isinstance(v, (int, np.integer)) and not isinstance(v, bool):
                if not 0 <= int(v) < self.n_vertices:
                    raise InputError(
                        f"point id {int(v)} is out of range: the model has {self.n_vertices} vertices "
                        f"(0..{self.n_vertices - 1})"
                    )
                out[k] = int(v)
            else:
                raise InputError(f"point ids must be vertex indices (int) or landmark names (str), got {v!r}")
        return out

    def _rows(self, ids: np.ndarray) -> np.ndarray:
        """Rows of the scaled basis at vertices ``ids``: (K, 3, r)."""
        return self.scaled_basis.reshape(self.n_vertices, 3, self.rank)[ids]

    def _coefficients(self, coefficients, name: str = "coefficients") -> np.ndarray:
        c = as_array(coefficients, name)
        if c.ndim not in (1, 2) or c.shape[-1] != self.rank:
            raise InputError(f"parameter `{name}` must have shape ({self.rank},) or (S, {self.rank}), got {c.shape}")
        return c

    # ------------------------------------------------------------------ instances
    def instance_points(self, coefficients) -> np.ndarray:
        """Vertex positions (N, 3) mm for coefficients (r,), or (S, N, 3) for (S, r)."""
        c = self._coefficients(coefficients)
        d = c @ self.scaled_basis.T
        return self._mean + d.reshape(*c.shape[:-1], self.n_vertices, 3)

    def instance(self, coefficients) -> Mesh:
        """The mesh of coefficients (r,)."""
        c = self._coefficients(coefficients)
        if c.ndim != 1:
            raise InputError(
                f"parameter `coefficients` must have shape ({self.rank},) for one instance; use "
                f"instance_points for many"
            )
        return Mesh(self.instance_points(c), self._reference.faces)

    def mean_instance(self) -> Mesh:
        """The mean mesh."""
        return Mesh(self._mean, self._reference.faces)

    def sample_coefficients(self, rng=None, n: int = 1) -> np.ndarray:
        """Standard normal coefficients (n, r)."""
        return as_rng(rng).standard_normal((int(n), self.rank))

    def sample(self, rng=None) -> Mesh:
        """A random instance (no observation noise added)."""
        return self.instance(self.sample_coefficients(rng, 1)[0])

    def logpdf(self, coefficients):
        """Log density of coefficients under ``N(0, I_r)``: a float for (r,), (S,) for (S, r)."""
        c = self._coefficients(coefficients)
        out = -0.5 * np.sum(c * c, axis=-1) - 0.5 * self.rank * np.log(2.0 * np.pi)
        return float(out) if c.ndim == 1 else out

    def coefficients(self, shape, *, noise_variance: float | None = None) -> np.ndarray:
        """MAP coefficients (r,) of a mesh, a mesh file or points (N, 3) in correspondence.

        ``argmin |x - mean - Wα|² / σ² + |α|²`` with ``σ²`` the model's noise
        variance (or ``noise_variance``); with ``σ² = 0`` the least-squares
        projection ``Bᵀ(x - mean) / √λ`` (0 for components of zero variance).
        """
        where = ""
        if isinstance(shape, (str, os.PathLike)):
            from probscap.core.mesh import read_mesh

            where = f"{Path(shape)}: "
            shape = read_mesh(shape)
        pts = shape.vertices if isinstance(shape, Mesh) else as_array(shape, "shape", shape=(None, 3))
        if len(pts) != self.n_vertices:
            raise InputError(
                f"{where}the shape has {len(pts)} vertices but the model has {self.n_vertices}; it must "
                f"be in correspondence with the reference"
            )
        s2 = (
            self._noise_variance
            if noise_variance is None
            else check_positive(noise_variance, "noise_variance", strict=False)
        )
        proj = self._basis.T @ (pts - self._mean).reshape(-1)
        lam = self._eigenvalues
        sq = np.sqrt(lam)
        denom = lam + s2
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(denom > 0, sq * proj / np.where(denom > 0, denom, 1.0), 0.0)

    # ------------------------------------------------------------------ derived models
    def truncate(self, rank: int) -> LowRankGP:
        """The model with only its first ``rank`` components."""
        if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)) or not 1 <= rank <= self.rank:
            raise InputError(f"parameter `rank` must be an integer in [1, {self.rank}], got {rank!r}")
        out = self._derive(
            basis=np.ascontiguousarray(self._basis[:, :rank]), eigenvalues=self._eigenvalues[:rank].copy()
        )
        out.approximation = None
        return out

    def marginal(self, point_ids) -> LowRankGP:
        """The model on some vertices only (a point cloud, no faces).

        Its basis is re-orthonormalised (an SVD of the rows kept), so its
        coefficients are not those of the full model.
        """
        from probscap.core.shape.lowrank import orthonormal_factor

        ids = self.point_ids(point_ids)
        if len(ids) == 0:
            raise InputError("parameter `point_ids` is empty")
        U, ev = orthonormal_factor(self._rows(ids).reshape(3 * len(ids), self.rank), rtol=0.0)
        pos = {int(v): k for k, v in enumerate(ids)}
        lms = {name: pos[v] for name, v in self._landmark_ids.items() if v in pos}
        ref = Mesh(self._reference.vertices[ids], np.zeros((0, 3), np.int64))
        return LowRankGP(
            ref,
            self._mean[ids],
            U,
            ev,
            noise_variance=self._noise_variance,
            landmark_ids=lms,
            info=self.info,
            _check=False,
        )

    def transformed(self, matrix) -> LowRankGP:
        """The whole model moved by a rigid or similarity 4x4 transform (mm)."""
        T = as_array(matrix, "matrix", shape=(4, 4))
        A = T[:3, :3]
        det = float(np.linalg.det(A))
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-12) or not det > 0:
            raise InputError(
                "parameter `matrix` must be a rigid or similarity transform with last row (0, 0, 0, 1) "
                "and no reflection"
            )
        s = det ** (1.0 / 3.0)
        R = A / s
        if float(np.abs(R.T @ R - np.eye(3)).max()) > 1e-9:
            raise InputError(
                "parameter `matrix` has shear or anisotropic scale; only rotation x isotropic scale + "
                "translation keeps the model a shape model"
            )
        N, r = self.n_vertices, self.rank
        B = np.einsum("ab,nbr->nar", R, self._basis.reshape(N, 3, r)).reshape(3 * N, r)
        return self._derive(
            reference=self._reference.transformed(T),
            mean=self._mean @ A.T + T[:3, 3],
            basis=B,
            eigenvalues=self._eigenvalues * s * s,
            noise_variance=self._noise_variance * s * s,
        )

    def mirrored(self, center=None) -> LowRankGP:
        """The model reflected left-right: ``x -> x - 2 (x - c)_x e_x``, through the plane at ``center`` normal to x.

        A model of one side (a left scapula) becomes one of the other; the
        faces are reversed so that their normals still point out, and the
        landmark ids are kept (vertex k stays vertex k).

        Parameters
        ----------
        center : ndarray of shape (3,), mm, optional
            A point of the mirror plane; the mean's centroid (vertex mean) by default.
        """
        c = self._mean.mean(axis=0) if center is None else as_array(center, "center", shape=(3,))
        F = np.array([-1.0, 1.0, 1.0])

        def flip(points):
            out = points * F
            out[:, 0] += 2.0 * c[0]
            return out

        N, r = self.n_vertices, self.rank
        ref = self._reference
        info = dict(self.info)
        if info.pop("mirrored", None) is None:  # mirrored twice is the model as built
            info["mirrored"] = "left-right"
        return self._derive(
            reference=Mesh(flip(ref.vertices), ref.faces[:, ::-1]),
            mean=flip(self._mean),
            basis=(self._basis.reshape(N, 3, r) * F[:, None]).reshape(3 * N, r),
            info=info,
        )

    def without_pose(self, *, scale: bool = False) -> LowRankGP:
        """The model with its infinitesimal rigid motions (and isotropic scaling with ``scale``) projected out.

        The covariance becomes ``(I - Q Qᵀ) W Wᵀ (I - Q Qᵀ)`` with Q an
        orthonormal basis of the translations and the rotations about the
        mean's centroid (and the scaling about it), evaluated at the mean:
        what is left is shape, and pose can be fitted separately
        (:meth:`aligned`). Re-orthonormalised by an SVD; same rank or less.
        """
        from probscap.core.shape.alignment import pose_basis
        from probscap.core.shape.lowrank import orthonormal_factor

        Q = pose_basis(self._mean, scale=scale)
        W = self.scaled_basis
        W = W - Q @ (Q.T @ W)
        U, ev = orthonormal_factor(W)
        info = dict(self.info)
        info["pose_removed"] = "translations, rotations" + (", scaling" if scale else "")
        out = self._derive(basis=U, eigenvalues=ev, info=info)
        return out

    def aligned(self, point_ids, targets, *, scale: bool = False, weights=None) -> tuple[LowRankGP, np.ndarray]:
        """The model moved so its mean at ``point_ids`` best fits ``targets`` (Kabsch, or Umeyama with ``scale``).

        Returns the moved model and the 4x4 transform applied.
        """
        from probscap.core.shape.alignment import rigid_align, similarity_matrix

        ids = self.point_ids(point_ids)
        Y = as_array(targets, "targets", shape=(len(ids), 3))
        R, t, s = rigid_align(self._mean[ids], Y, scale=scale, weights=weights)
        T = similarity_matrix(R, t, s)
        return self.transformed(T), T

    # ------------------------------------------------------------------ conditioning
    def _condition(self, point_ids, targets, noise, precision, *, marginal_likelihood=False, least_squares=False):
        from probscap.core.shape.posterior import condition, noise_axes

        ids = self.point_ids(point_ids)
        if len(ids) == 0:
            raise InputError("parameter `point_ids` is empty: give at least one observation")
        Y = as_array(targets, "targets", shape=(len(ids), 3))
        axes, variances = noise_axes(len(ids), noise, precision, default_variance=self._noise_variance)
        res = Y - self._mean[ids]
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is detected below and explained
            cond = condition(
                self._rows(ids),
                res,
                axes,
                variances,
                marginal_likelihood=marginal_likelihood,
                least_squares=least_squares,
            )
        finite = np.all(np.isfinite(cond.mean)) and np.all(np.isfinite(cond.factor))
        if marginal_likelihood and not np.isfinite(cond.log_marginal_likelihood):
            finite = False
        if not finite:
            far = float(np.abs(res).max())
            raise InputError(
                f"the posterior overflowed: targets lie up to {far:.3g} mm from the model mean; align "
                f"the model to the targets first (aligned()) or check their units"
            )
        if cond.constraint_residual is not None:
            import warnings

            from probscap.errors import InconsistentConstraintsWarning

            warnings.warn(
                InconsistentConstraintsWarning(
                    f"exact observations contradict each other: {cond.detail} "
                    "(the warning's residual_mm gives it per observation)",
                    cond.constraint_residual,
                ),
                stacklevel=3,
            )
        return cond

    def posterior_coefficients(
        self, point_ids, targets, noise=None, *, precision=None, least_squares: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """The posterior over coefficients: mean (r,) and covariance (r, r).

        Same arguments as :meth:`posterior`.
        """
        cond = self._condition(point_ids, targets, noise, precision, least_squares=least_squares)
        return cond.mean, cond.covariance

    def posterior(self, point_ids, targets, noise=None, *, precision=None, least_squares: bool = False) -> LowRankGP:
        """The model conditioned on observed vertex positions, in closed form.

        Parameters
        ----------
        point_ids : sequence of int or str, length K
            Observed vertices (ids or landmark names); repeats allowed.
        targets : ndarray of shape (K, 3), float64, mm
        noise : float, ndarray of shape (K, 3) or (K, 3, 3), optional
            Observation noise: one standard deviation (mm), per-axis
            standard deviations (mm) or covariances (mm²). Zero means exact.
            The model's ``noise_variance`` when neither this nor
            ``precision`` is given.
        precision : ndarray of shape (K, 3, 3), 1/mm², optional
            Inverse noise covariances, possibly singular: a point seen in
            one view constrains only the two coordinates across its ray.
        least_squares : bool
            Exact (zero-noise) observations that contradict each other (two
            targets for one vertex, more exact points than the model can
            meet) have no exact posterior and raise :class:`InputError`; with
            ``least_squares=True`` they are met in the least-squares sense (the
            limit of equal, vanishing noise) and an
            :class:`~probscap.errors.InconsistentConstraintsWarning` gives the
            residual per observation (``residual_mm``, mm).

        Returns
        -------
        LowRankGP
            Same rank; its mean passes near the targets and its variance
            shrinks there. Directions pinned exactly get zero variance.
        """
        cond = self._condition(point_ids, targets, noise, precision, least_squares=least_squares)
        sq = np.sqrt(self._eigenvalues)
        from scipy.linalg import svd

        U, s, _ = svd(sq[:, None] * cond.factor, full_matrices=True, lapack_driver="gesdd", check_finite=False)
        ev = np.zeros(self.rank)
        ev[: len(s)] = s**2
        mean = self._mean + (self._basis @ (sq * cond.mean)).reshape(-1, 3)
        out = self._derive(mean=mean, basis=self._basis @ U, eigenvalues=ev)
        return out

    def log_marginal_likelihood(self, point_ids, targets, noise=None, *, precision=None) -> float:
        """``log p(targets)`` under the model and the noise (nats), to compare noise levels or kernels.

        With a singular ``precision`` it is the density of the observed
        components (those across the rays). Zero noise on dependent
        observations has no density and raises :class:`InputError`.
        """
        return float(
            self._condition(point_ids, targets, noise, precision, marginal_likelihood=True).log_marginal_likelihood
        )

    # ------------------------------------------------------------------ variances
    def vertex_covariance(self, point_ids=None) -> np.ndarray:
        """Marginal covariance of each vertex (K, 3, 3), mm² (all vertices when ``point_ids`` is None)."""
        ids = np.arange(self.n_vertices) if point_ids is None else self.point_ids(point_ids)
        Wi = self._rows(ids)
        return np.einsum("kar,kbr->kab", Wi, Wi)

    def vertex_std(self, point_ids=None) -> np.ndarray:
        """``√trace`` of each vertex covariance (K,), mm: the RMS length of its displacement."""
        ids = np.arange(self.n_vertices) if point_ids is None else self.point_ids(point_ids)
        B = self._basis.reshape(self.n_vertices, 3, self.rank)[ids]
        return np.sqrt(np.einsum("kar,kar,r->k", B, B, self._eigenvalues))

    def total_variance(self) -> float:
        """Sum of the eigenvalues (mm²): the trace of the 3N x 3N covariance."""
        return float(self._eigenvalues.sum())

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_factor(
        cls,
        reference,
        mean,
        factor,
        *,
        rank: int | None = None,
        noise_variance: float = 0.0,
        landmark_ids=None,
        info=None,
    ) -> LowRankGP:
        """A model whose covariance is ``F Fᵀ`` for any factor F (3N, q), orthonormalised by an SVD."""
        from probscap.core.shape.lowrank import orthonormal_factor

        ref = (
            reference
            if isinstance(reference, Mesh)
            else Mesh(as_array(reference, "reference", shape=(None, 3)), np.zeros((0, 3), np.int64))
        )
        F = as_array(factor, "factor", shape=(3 * ref.n_vertices, None))
        U, ev = orthonormal_factor(F)
        if rank is not None:
            U, ev = U[:, :rank], ev[:rank]
        return cls(ref, mean, U, ev, noise_variance=noise_variance, landmark_ids=landmark_ids, info=info, _check=False)

    @classmethod
    def from_kernel(
        cls,
        reference,
        kernel,
        *,
        rank: int | None = None,
        retained_variance: float | None = None,
        method: str = "nystrom",
        n_inducing: int = 1000,
        mean=None,
        noise_variance: float = 0.0,
        landmark_ids=None,
        info=None,
        rng=0,
    ) -> LowRankGP:
        """A model from a kernel on the reference vertices (Nyström or pivoted Cholesky).

        See :func:`probscap.core.shape.lowrank.low_rank` for the arguments;
        the error report is in ``model.approximation``.
        """
        from probscap.core.shape.lowrank import low_rank

        ref = (
            reference
            if isinstance(reference, Mesh)
            else Mesh(as_array(reference, "reference", shape=(None, 3)), np.zeros((0, 3), np.int64))
        )
        B, ev, report = low_rank(
            kernel,
            ref.vertices,
            rank=rank,
            retained_variance=retained_variance,
            method=method,
            n_inducing=n_inducing,
            rng=rng,
        )
        meta = {
            "builder": f"probscap {method} low-rank GP",
            "kernel": repr(kernel),
            "rank": str(report.rank),
            "retained_variance": f"{report.retained_variance:.6f}",
        }
        meta.update(info or {})
        model = cls(ref, mean, B, ev, noise_variance=noise_variance, landmark_ids=landmark_ids, info=meta, _check=False)
        model.approximation = report
        return model

    @classmethod
    def from_meshes(cls, meshes, **kwargs) -> LowRankGP:
        """A PCA model of meshes in correspondence; see :func:`probscap.core.shape.pca.pca_model`."""
        from probscap.core.shape.pca import pca_model

        return pca_model(meshes, **kwargs)

    def augmented(self, kernel, **kwargs) -> LowRankGP:
        """This model plus a kernel, re-orthonormalised; see :func:`probscap.core.shape.pca.augment`."""
        from probscap.core.shape.pca import augment

        return augment(self, kernel, **kwargs)

    # ------------------------------------------------------------------ I/O
    def save(self, path, *, exact: bool = True) -> Path:
        """Write a statismo/Scalismo .h5 file; see :func:`probscap.core.shape.statismo.write_statismo`."""
        from probscap.core.shape.statismo import write_statismo

        return write_statismo(self, path, exact=exact)

    @classmethod
    def load(cls, path) -> LowRankGP:
        """Read a statismo/Scalismo .h5 file; see :func:`probscap.core.shape.statismo.read_statismo`."""
        from probscap.core.shape.statismo import read_statismo

        return read_statismo(path)
