"""Closed-form Gaussian conditioning of a low-rank GP in coefficient space.

The model is ``x = μ + W α`` with ``W = B diag(√λ)`` (3N, r) and
``α ~ N(0, I_r)``. Observing vertex ``i_k`` at ``y_k`` with Gaussian noise
of covariance ``Σ_k`` (or of precision ``P_k``, possibly singular) gives a
Gaussian posterior over ``α``, computed here without approximation:

1. Each observation is rotated into the eigenbasis of its noise:
   ``z_kj = q_kjᵀ (y_k - μ_ik) = q_kjᵀ W_ik α + η_kj`` with independent
   ``η_kj ~ N(0, s_kj)``. Directions of zero precision (``s = ∞``: along an
   X-ray's ray) carry no information and are dropped, exactly.
2. Rows with ``s > 0`` ("soft") are absorbed by a QR factorisation of
   ``[I; D^{-1/2} G]``: the posterior precision is ``RᵀR = I + Gᵀ D⁻¹ G``
   and the mean solves the least-squares problem, with the conditioning of
   ``R`` (the square root of that of the normal equations).
3. Rows with ``s = 0`` (or below ``HARD_RTOL`` times their prior variance;
   "hard") are exact linear constraints ``G_h α = z_h`` on that Gaussian.
   With ``α = m + L w`` (``L = R⁻¹``) they read ``H w = e``, ``H = G_h L``;
   an SVD ``H = U S Vᵀ`` gives ``w = V S⁻¹ Uᵀ e + (I - V Vᵀ) w'``. This is
   the zero-noise limit of the noisy answer, also when the constraints are
   duplicated. Dependent constraints that contradict each other (two exact
   targets for one vertex, more exact points than the model can meet) have
   no exact answer: they raise :class:`~probscap.errors.InputError`, or,
   with ``least_squares=True``, are met in the least-squares sense (the
   limit of equal, vanishing noise on all of them) and the residual is
   returned.

The posterior covariance of ``α`` is returned as a square-root factor ``F``
(``Cov = F Fᵀ``), so a posterior model is again a low-rank GP with
orthonormal basis ``B U`` and eigenvalues ``σ²`` from the SVD
``diag(√λ) F = U diag(σ) Vᵀ``: exact, not an approximation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from probscap._util.validation import as_array
from probscap.errors import InputError

__all__ = ["Conditioning", "noise_axes", "condition", "HARD_RTOL", "CONSTRAINT_RCOND", "CONSTRAINT_ATOL_MM"]

#: A noise variance at most this times the prior variance of its row is treated as zero (an exact constraint).
HARD_RTOL = 1e-12
#: Exact constraints whose singular value is below this times the largest are dependent (duplicates) and dropped.
CONSTRAINT_RCOND = 1e-10
#: Dependent exact constraints that the solution misses by more than this (mm, plus 1e-9 of the largest target
#: offset, for rounding) contradict each other.
CONSTRAINT_ATOL_MM = 1e-6
_LOG2PI = float(np.log(2.0 * np.pi))


def _symmetric(a: np.ndarray, name: str) -> np.ndarray:
    scale = np.maximum(np.abs(a).max(axis=(1, 2)), 1e-300)
    asym = np.abs(a - np.swapaxes(a, 1, 2)).max(axis=(1, 2)) / scale
    bad = np.flatnonzero(asym > 1e-9)
    if len(bad):
        raise InputError(
            f"parameter `{name}`[{bad[0]}] is not symmetric (relative asymmetry {asym[bad[0]]:.2g}); "
            f"give symmetric 3x3 matrices"
        )
    return 0.5 * (a + np.swapaxes(a, 1, 2))


def _psd_eigh(value, name: str, K: int):
    """Eigenvalues (K, 3), eigenvectors (K, 3, 3) and scale (K, 1) of symmetric PSD 3x3 matrices, or InputError."""
    a = _symmetric(as_array(value, name, shape=(K, 3, 3)), name)
    e, Q = np.linalg.eigh(a)
    scale = np.maximum(np.abs(e).max(axis=1, keepdims=True), 1e-300)
    bad = (e < -1e-9 * scale).any(axis=1)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"parameter `{name}`[{k}] is not positive semi-definite (eigenvalues {e[k].tolist()}); give PSD matrices"
        )
    return e, Q, scale


#: Largest noise standard deviation accepted, mm: its square (the variance) must stay a finite float64.
MAX_NOISE_SD_MM = 1e150


def _check_variance_finite(sd) -> None:
    big = float(np.max(sd))
    if big > MAX_NOISE_SD_MM:
        raise InputError(
            f"parameter `noise` (a standard deviation in mm) of {big:.3g} has no finite variance in float64; an "
            "observation that uncertain says nothing: leave it out, or give a precision of 0 along the direction it "
            "does not constrain"
        )


def noise_axes(n_obs: int, noise=None, precision=None, *, default_variance: float = 0.0):
    """Per-observation noise eigenbases and variances along them.

    Parameters
    ----------
    n_obs : int
        Number of observations K.
    noise : float, ndarray of shape (K, 3) or (K, 3, 3), optional
        A standard deviation (mm) for every coordinate, per-axis standard
        deviations (mm), or covariance matrices (mm²).
    precision : ndarray of shape (K, 3, 3), optional
        Inverse covariances (1/mm²), possibly singular; instead of ``noise``.
    default_variance : float, mm²
        Used when neither is given (the model's noise variance).

    Returns
    -------
    axes : ndarray of shape (K, 3, 3)
        Orthonormal columns: the directions of independent noise.
    variances : ndarray of shape (K, 3), mm²
        Noise variance along each axis; ``inf`` where the precision is zero.
    """
    K = n_obs
    eye = np.broadcast_to(np.eye(3), (K, 3, 3))
    if noise is not None and precision is not None:
        raise InputError("give `noise` (standard deviations or covariances) or `precision`, not both")
    if precision is not None:
        p, Q, scale = _psd_eigh(precision, "precision", K)
        with np.errstate(divide="ignore"):
            s = np.where(p > 1e-12 * scale, 1.0 / np.where(p > 0, p, 1.0), np.inf)
        return Q, s
    if noise is None:
        v = float(default_variance)
        return eye.copy(), np.full((K, 3), v)
    arr = np.asarray(noise, dtype=float) if not isinstance(noise, np.ndarray) else noise
    if np.ndim(arr) == 0:
        sd = as_array(arr, "noise", shape=())
        if not sd >= 0:
            raise InputError(f"parameter `noise` (a standard deviation in mm) must be >= 0, got {float(sd)!r}")
        _check_variance_finite(sd)
        return eye.copy(), np.full((K, 3), float(sd) ** 2)
    if np.ndim(arr) == 2:
        sd = as_array(arr, "noise", shape=(K, 3))
        if np.any(sd < 0):
            raise InputError("parameter `noise` (per-axis standard deviations, mm) must be >= 0")
        _check_variance_finite(sd)
        return eye.copy(), sd**2
    if np.ndim(arr) == 3:
        s, Q, _ = _psd_eigh(arr, "noise", K)
        return Q, np.clip(s, 0.0, None)
    raise InputError(
        f"parameter `noise` must be a standard deviation (a number, mm), per-axis sds of shape ({K}, 3) "
        f"or covariances of shape ({K}, 3, 3), got shape {np.shape(arr)}"
    )


@dataclass(frozen=True)
class Conditioning:
    """The posterior over coefficients: ``α ~ N(mean, factor factorᵀ)``, and the log marginal likelihood."""

    mean: np.ndarray  # (r,)
    factor: np.ndarray  # (r, r)
    log_marginal_likelihood: float | None
    n_constraints: int  # independent exact constraints (zero-noise directions) used
    detail: str = ""
    #: (K,) mm: by how much the mean misses each observation's exact coordinates, when they contradict each other
    #: (``least_squares=True``); None when every exact coordinate is met.
    constraint_residual: np.ndarray | None = None

    @property
    def covariance(self) -> np.ndarray:
        return self.factor @ self.factor.T


def condition(
    W_obs, residual, axes, variances, *, marginal_likelihood: bool = False, least_squares: bool = False
) -> Conditioning:
    """Condition ``α ~ N(0, I)`` on ``residual_k = W_obs,k α + ε_k``.

    Parameters
    ----------
    W_obs : ndarray of shape (K, 3, r)
        Rows of ``B diag(√λ)`` at the observed vertices, mm.
    residual : ndarray of shape (K, 3), mm
        Targets minus the model mean at those vertices.
    axes, variances : from :func:`noise_axes`
    marginal_likelihood : bool
        Also compute ``log p(targets)``; raises :class:`InputError` when the
        observations are degenerate (exact and dependent).
    least_squares : bool
        Exact (zero-noise) coordinates that contradict each other are met in
        the least-squares sense, and their residual is returned
        (``constraint_residual``), instead of raising :class:`InputError`.
    """
    from scipy.linalg import qr, solve_triangular, svd

    K, _, r = W_obs.shape
    G = np.einsum("kaj,kar->kjr", axes, W_obs).reshape(3 * K, r)
    z = np.einsum("kaj,ka->kj", axes, residual).reshape(3 * K)
    s = variances.reshape(3 * K)
    informative = np.isfinite(s)
    G, z, s = G[informative], z[informative], s[informative]
    row_obs = np.repeat(np.arange(K), 3)[informative]  # the observation of each row
    prior_var = np.einsum("ij,ij->i", G, G)
    hard = s <= HARD_RTOL * prior_var
    soft = ~hard
    Gs, zs, ss = G[soft], z[soft], s[soft]
    Gh, zh = G[hard], z[hard]

    # soft rows: QR of [I; D^{-1/2} G]
    if len(ss):
        # QR of [[I, 0], [D^{-1/2} G, D^{-1/2} z]]: R's last column holds Qᵀc and the residual norm
        w = 1.0 / np.sqrt(ss)
        M = np.zeros((r + len(ss), r + 1))
        M[:r, :r] = np.eye(r)
        M[r:, :r] = Gs * w[:, None]
        M[r:, r] = zs * w
        Ra = qr(M, mode="r", check_finite=False)[0]
        R, qc = Ra[:r, :r], Ra[:r, r]
        resid2 = float(Ra[r, r] ** 2) if Ra.shape[0] > r else 0.0  # |c|² - |Qᵀc|²
        m = solve_triangular(R, qc, check_finite=False)
        L = solve_triangular(R, np.eye(r), check_finite=False)  # R⁻¹: Cov = L Lᵀ
    else:
        m, L, R = np.zeros(r), np.eye(r), None
    logml = None
    if marginal_likelihood:
        logml = 0.0
        if len(ss):
            logml += (
                -0.5 * len(ss) * _LOG2PI - 0.5 * float(np.sum(np.log(ss))) - float(np.sum(np.log(np.abs(np.diag(R)))))
            )
            logml += -0.5 * resid2

    n_constraints = 0
    detail = ""
    if len(zh):
        H = Gh @ L
        e = zh - Gh @ m
        U, S, Vt = svd(H, full_matrices=False, lapack_driver="gesdd", check_finite=False)
        q = int(np.sum(S > CONSTRAINT_RCOND * S[0])) if len(S) and S[0] > 0 else 0
        n_constraints = q
        if q:
            Uq, Sq, Vq = U[:, :q], S[:q], Vt[:q].T
            coef = (Uq.T @ e) / Sq
            m = m + L @ (Vq @ coef)
            L = L - (L @ Vq) @ Vq.T  # L (I - V Vᵀ): square root of the constrained covariance
        if marginal_likelihood:
            if q < len(zh):
                raise InputError(
                    f"{len(zh)} observed coordinates have zero noise but only {q} of them are independent for this "
                    f"model "
                    "(duplicated observations or more exact constraints than the model can meet); the marginal "
                    "likelihood is degenerate: give noise > 0"
                )
            logml += -0.5 * q * _LOG2PI - float(np.sum(np.log(Sq))) - 0.5 * float(coef @ coef)
        if q < len(zh):
            missed = zh - Gh @ m  # mm along the noise axes: zero (to rounding) for duplicates that agree
            worst = float(np.abs(missed).max())
            if worst > CONSTRAINT_ATOL_MM + 1e-9 * float(np.abs(zh).max()):
                if not least_squares:
                    raise InputError(
                        f"{len(zh)} observed coordinates have zero noise, but the model cannot meet them all: only "
                        f"{q} of them are independent, and the closest fit misses them by up to {worst:.3g} mm; give "
                        "those observations noise > 0, remove the ones that contradict the others, or ask for the "
                        "least-squares fit (least_squares=True)"
                    )
                per_obs = np.zeros(K)
                np.add.at(per_obs, row_obs[hard], missed**2)
                constraint_residual = np.sqrt(per_obs)
                detail = (
                    f"{len(zh) - q} of {len(zh)} zero-noise coordinates contradict the others; met in the "
                    f"least-squares sense, missed by up to {worst:.3g} mm"
                )
                return Conditioning(m, L, logml, n_constraints, detail, constraint_residual)
            detail = f"{len(zh) - q} of {len(zh)} zero-noise coordinates repeat the others (dropped)"
    return Conditioning(m, L, logml, n_constraints, detail)
