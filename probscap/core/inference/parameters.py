"""The parameter vector of the sampler: pose and the leading shape coefficients; the rest follow a Gaussian.

A parameter vector ``θ`` (D,) is, in this order,

- ``ω`` (3,), rad: a rotation vector (axis times angle) about the centroid
  ``c`` of the base model's mean (absent with ``sample_pose=False``);
- ``t`` (3,), mm: a translation (absent with ``sample_pose=False``);
- ``log s`` (1,): an isotropic log-scale about ``c`` (only with ``scale=True``);
- ``α_1 .. α_k``: the leading ``k`` coefficients of the shape model.

The world position of vertex ``i`` is ``s R(ω) (x_i - c) + c + t`` with
``x = μ + W α`` the base model's instance (``μ``, ``W = B diag(√λ)``, in
the world frame of the base pose). The other ``r - k`` coefficients
``α_rest`` are not sampled by emcee; they follow a :class:`RestConditional`,
the Gaussian ``N(offset + gain θ, F Fᵀ)`` of a reference Gaussian over
the pose (linearised) and all coefficients, conditioned on the *whole*
parameter vector ``θ`` (pose and leading coefficients): the rest follows
the sampled pose as well as the sampled shape.

- ``"conditional"``: the log-density uses ``α_rest`` at that conditional
  mean (and its prior term ``-|α_rest|²/2``), and posterior samples add
  ``F z`` with ``z ~ N(0, I)``. When the reference is the exact posterior
  of Gaussian-linear terms this is exact: for a joint Gaussian,
  ``max over α_rest of p(θ, α_rest | y)`` is proportional to the
  marginal ``p(θ | y)``, and ``α_rest | θ`` is that conditional.
- ``"held"``: ``α_rest`` is the reference mean, always (no variance).

Priors: ``α ~ N(0, I)`` (the model's own), ``ω ~ N(0, rotation_sd² I)``,
``t ~ N(0, translation_sd² I)`` and ``log s ~ N(0, log_scale_sd²)`` about
the *original* base pose: after :meth:`Parameterization.rebased` (moving
the base to a MAP) the prior is still centred where it was.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, check_positive
from probscap.errors import InputError

if TYPE_CHECKING:
    from probscap.core.shape.gp import LowRankGP

__all__ = ["Parameterization", "RestConditional", "rotation_matrices", "rotation_vectors", "pose_matrix"]


def rotation_matrices(omega: npt.ArrayLike) -> np.ndarray:
    """Rotation matrices (W, 3, 3) of rotation vectors ``omega`` (W, 3), rad (Rodrigues, stable near 0)."""
    w = np.asarray(omega, dtype=np.float64).reshape(-1, 3)
    th2 = np.einsum("wi,wi->w", w, w)
    th = np.sqrt(th2)
    small = th < 1e-4
    safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def rotation_vectors(R: npt.ArrayLike) -> np.ndarray:
    """Rotation vectors (W, 3), rad, of rotation matrices (W, 3, 3) (the inverse of :func:`rotation_matrices`)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)).as_rotvec()


def pose_matrix(
    omega: npt.ArrayLike, t: npt.ArrayLike, log_s: float = 0.0, center: npt.ArrayLike = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """The 4x4 matrix of ``x -> s R(ω) (x - c) + c + t`` (mm)."""
    R = rotation_matrices(as_array(omega, "omega", shape=(3,)))[0]
    s = float(np.exp(log_s))
    c = as_array(center, "center", shape=(3,))
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = c + as_array(t, "t", shape=(3,)) - s * R @ c
    return T


@dataclass(frozen=True, eq=False)
class RestConditional:
    """The coefficients beyond the leading ``k``: ``α_rest | θ ~ N(offset + gain θ, factor factorᵀ)``.

    Attributes
    ----------
    n_lead : int
        Length of the vector it is conditioned on: the parameter vector ``θ``
        (pose parameters, then the leading coefficients).
    offset : ndarray of shape (r - k,)
    gain : ndarray of shape (r - k, n_lead)
    factor : ndarray of shape (r - k, r - k)
        Square root of the conditional covariance (lower triangular).
    held : ndarray of shape (r - k,)
        The value kept in ``"held"`` mode: the reference Gaussian's mean of the rest.
    mode : {"conditional", "held"}
    """

    n_lead: int
    offset: np.ndarray
    gain: np.ndarray
    factor: np.ndarray
    held: np.ndarray
    mode: str = "conditional"

    def __post_init__(self) -> None:
        if self.mode not in ("conditional", "held"):
            raise InputError(f"parameter `mode` must be 'conditional' or 'held', got {self.mode!r}")

    @property
    def n_rest(self) -> int:
        return len(self.offset)

    @classmethod
    def prior(cls, n_rest: int, n_lead: int, *, mode: str = "conditional") -> RestConditional:
        """The model's prior: ``α_rest ~ N(0, I)`` whatever ``θ``."""
        return cls(int(n_lead), np.zeros(n_rest), np.zeros((n_rest, n_lead)), np.eye(n_rest), np.zeros(n_rest), mode)

    @classmethod
    def from_gaussian(
        cls, mean: npt.ArrayLike, factor: npt.ArrayLike, n_lead: int, *, mode: str = "conditional"
    ) -> RestConditional:
        """The conditional of ``N(mean, factor factorᵀ)`` given its first ``n_lead`` entries.

        With ``C = L Lᵀ`` (``L = Rᵀ`` from a QR factorisation of ``factorᵀ``,
        lower triangular), ``lead = m_l + L_ll z_l`` and
        ``rest = m_r + L_rl z_l + L_rr z_r``, so given the lead the rest has
        mean ``m_r + L_rl L_ll⁻¹ (lead - m_l)`` and square-root covariance
        ``L_rr``: no matrix is inverted but the triangular ``L_ll``. Lead
        directions of zero variance (pinned exactly) are handled by a
        pseudo-inverse.

        Parameters
        ----------
        mean : ndarray of shape (n,)
            Over the lead (``θ``) then the rest.
        factor : ndarray of shape (n, q)
            Any square root of the covariance (``Cov = factor factorᵀ``).
        n_lead : int
        mode : {"conditional", "held"}
        """
        from scipy.linalg import qr, solve_triangular

        m = as_array(mean, "mean", ndim=1)
        n = len(m)
        F = as_array(factor, "factor", shape=(n, None))
        k = int(n_lead)
        if not 0 <= k <= n:
            raise InputError(f"parameter `n_lead` must lie in [0, {n}], got {n_lead}")
        if F.shape[1] < n:
            F = np.hstack([F, np.zeros((n, n - F.shape[1]))])
        L = qr(F.T, mode="r", check_finite=False)[0][:n, :n].T  # C = F Fᵀ = Rᵀ R = L Lᵀ
        L_ll, L_rl, L_rr = L[:k, :k], L[k:, :k], L[k:, k:]
        d = np.abs(np.diag(L_ll))
        if k and np.all(d > 1e-12 * max(float(d.max()), 1e-300)):
            gain = solve_triangular(L_ll, L_rl.T, lower=True, trans="T", check_finite=False).T  # L_rl L_ll⁻¹
        elif k:
            gain = L_rl @ np.linalg.pinv(L_ll, rcond=1e-12)
        else:
            gain = np.zeros((n - k, 0))
        offset = m[k:] - gain @ m[:k]
        return cls(k, offset, gain, np.ascontiguousarray(L_rr), m[k:].copy(), mode)

    def mean(self, lead: npt.ArrayLike) -> np.ndarray:
        """Conditional mean (W, r - k) given lead vectors (W, n_lead); the held value in ``held`` mode."""
        a = np.asarray(lead, dtype=np.float64).reshape(-1, self.n_lead)
        if self.mode == "held":
            return np.broadcast_to(self.held, (len(a), self.n_rest)).copy()
        return self.offset + a @ self.gain.T

    def draw(self, lead: npt.ArrayLike, z: npt.ArrayLike | None = None) -> np.ndarray:
        """Rest coefficients (W, r - k): the conditional mean plus ``factor @ z`` (``z`` (W, r - k); never in
        ``held`` mode)."""
        mu = self.mean(lead)
        if self.mode == "held" or z is None or self.n_rest == 0:
            return mu
        return mu + np.asarray(z, dtype=np.float64).reshape(len(mu), self.n_rest) @ self.factor.T

    def shifted(self, lead_origin: npt.ArrayLike) -> RestConditional:
        """The same conditional with the lead measured from ``lead_origin`` (n_lead,): ``mean(θ)`` becomes ``mean(θ +
        origin)``."""
        o = np.asarray(lead_origin, dtype=np.float64).reshape(self.n_lead)
        return RestConditional(self.n_lead, self.offset + self.gain @ o, self.gain, self.factor, self.held, self.mode)


class _Affine:
    """Vertex positions at fixed ids (before the pose) as an affine function of the parameter vector: ``x = o + θ E``.

    The rest coefficients are ``offset + gain θ`` (or the held value), so
    ``x = μ + W_l α_l + W_r α_rest`` is affine in ``θ = (pose, α_l)``.
    """

    def __init__(self, model: LowRankGP, ids: np.ndarray, rest: RestConditional, n_pose: int) -> None:
        W = model.scaled_basis.reshape(model.n_vertices, 3, model.rank)[ids].reshape(3 * len(ids), model.rank)
        k = model.rank - rest.n_rest
        Wl, Wr = W[:, :k], W[:, k:]
        held = rest.mode == "held"
        self.offset = np.asarray(model.mean)[ids].reshape(-1) + Wr @ (rest.held if held else rest.offset)
        E = np.zeros((rest.n_lead, W.shape[0]))
        E[n_pose:] = Wl.T
        if not held and rest.n_rest:
            E += (Wr @ rest.gain).T
        self.lead = E  # (D, 3K)
        self.n = len(ids)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        return (self.offset + theta @ self.lead).reshape(len(theta), self.n, 3)


class Parameterization:
    """Pose and leading shape coefficients of a base model in the world frame.

    Parameters
    ----------
    model : LowRankGP
        The shape prior already in the world frame (e.g. ``Reconstruction.prior``).
    k : int
        Number of leading coefficients sampled (0 .. rank).
    sample_pose : bool
        Rotation and translation are parameters (else the pose is fixed).
    scale : bool
        Also an isotropic log-scale (needs ``sample_pose``).
    rotation_sd : float, rad
    translation_sd : float, mm
    log_scale_sd : float
        Prior SDs of the pose parameters about the base pose.
    rest : RestConditional, optional
        The coefficients beyond ``k``; the prior ``N(0, I)`` when absent.
    center : ndarray of shape (3,), mm, optional
        Rotation centre; the centroid of the model's mean by default.
    """

    def __init__(
        self,
        model: LowRankGP,
        *,
        k: int = 10,
        sample_pose: bool = True,
        scale: bool = False,
        rotation_sd: float = np.deg2rad(5.0),
        translation_sd: float = 10.0,
        log_scale_sd: float = 0.05,
        rest: RestConditional | None = None,
        center: npt.ArrayLike | None = None,
        _accumulated: tuple[np.ndarray, np.ndarray, float] | None = None,
    ) -> None:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k <= model.rank:
            raise InputError(
                f"parameter `k` (sampled shape coefficients) must be an integer in [0, {model.rank}] "
                f"(the model's rank), got {k!r}"
            )
        if scale and not sample_pose:
            raise InputError(
                "parameter `scale` needs `sample_pose`: the scale is a pose parameter; turn pose "
                "sampling on or scale off"
            )
        if not sample_pose and k == 0:
            raise InputError(
                "nothing to sample: the pose is fixed and k = 0; sample the pose or at least one shape "
                "coefficient (k >= 1)"
            )
        self.model = model
        self.k = int(k)
        self.sample_pose = bool(sample_pose)
        self.scale = bool(scale)
        self.rotation_sd = check_positive(rotation_sd, "rotation_sd")
        self.translation_sd = check_positive(translation_sd, "translation_sd")
        self.log_scale_sd = check_positive(log_scale_sd, "log_scale_sd")
        self.rest = RestConditional.prior(model.rank - self.k, self.dim) if rest is None else rest
        if self.rest.n_lead != self.dim or self.rest.n_rest != model.rank - self.k:
            raise InputError(
                f"the rest conditional is given {self.rest.n_lead} parameters and {self.rest.n_rest} "
                f"rest coefficients; "
                f"this parameterization has {self.dim} parameters and {model.rank - self.k} rest "
                f"coefficients"
            )
        self.center = np.asarray(model.mean).mean(axis=0) if center is None else as_array(center, "center", shape=(3,))
        # pose of this base relative to the original one (rotation, translation, log-scale), for the prior
        acc = _accumulated or (np.eye(3), np.zeros(3), 0.0)
        self._acc_R, self._acc_t, self._acc_log_s = np.asarray(acc[0], float), np.asarray(acc[1], float), float(acc[2])
        self._affine: dict = {}

    # ------------------------------------------------------------------ layout
    @property
    def n_pose(self) -> int:
        return (6 + int(self.scale)) if self.sample_pose else 0

    @property
    def dim(self) -> int:
        """Number of parameters D."""
        return self.n_pose + self.k

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names with units, in order."""
        pose = []
        if self.sample_pose:
            pose = ["rot_x (rad)", "rot_y (rad)", "rot_z (rad)", "t_x (mm)", "t_y (mm)", "t_z (mm)"]
            if self.scale:
                pose.append("log_scale")
        return tuple(pose + [f"alpha_{i + 1}" for i in range(self.k)])

    def _theta(self, theta: npt.ArrayLike) -> np.ndarray:
        th = np.asarray(theta, dtype=np.float64)
        th = th.reshape(1, -1) if th.ndim == 1 else th
        if th.ndim != 2 or th.shape[1] != self.dim:
            raise InputError(
                f"parameter `theta` must have shape ({self.dim},) or (W, {self.dim}) for parameters "
                f"{list(self.names)}, got {np.shape(theta)}"
            )
        return th

    def split(self, theta: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(ω (W, 3), t (W, 3), log s (W,), α_lead (W, k))`` of parameter vectors (W, D) (zeros where not sampled)."""
        th = self._theta(theta)
        W = len(th)
        if self.sample_pose:
            omega, t = th[:, 0:3], th[:, 3:6]
            log_s = th[:, 6] if self.scale else np.zeros(W)
        else:
            omega, t, log_s = np.zeros((W, 3)), np.zeros((W, 3)), np.zeros(W)
        return omega, t, log_s, th[:, self.n_pose :]

    def theta_for(self, alpha: npt.ArrayLike) -> np.ndarray:
        """The parameter vector (D,) of the base pose and full coefficients ``alpha`` (r,) (only the first k are
        kept)."""
        a = as_array(alpha, "alpha", shape=(self.model.rank,))
        return np.concatenate([np.zeros(self.n_pose), a[: self.k]])

    # ------------------------------------------------------------------ priors
    def log_prior(self, theta: npt.ArrayLike) -> np.ndarray:
        """Log prior density (W,) up to a constant: pose about the original base, ``N(0, I)`` coefficients."""
        th = self._theta(theta)
        omega, t, log_s, a = self.split(th)
        out = -0.5 * np.einsum("wi,wi->w", a, a)
        if self.rest.mode == "conditional" and self.rest.n_rest:
            ar = self.rest.mean(th)
            out = out - 0.5 * np.einsum("wi,wi->w", ar, ar)
        if self.sample_pose:
            if self._acc_log_s == 0.0 and not self._acc_t.any() and np.array_equal(self._acc_R, np.eye(3)):
                w_tot, t_tot, s_tot = omega, t, log_s
            else:
                w_tot = rotation_vectors(rotation_matrices(omega) @ self._acc_R)
                t_tot, s_tot = t + self._acc_t, log_s + self._acc_log_s
            out = out - 0.5 * np.einsum("wi,wi->w", w_tot, w_tot) / self.rotation_sd**2
            out = out - 0.5 * np.einsum("wi,wi->w", t_tot, t_tot) / self.translation_sd**2
            if self.scale:
                out = out - 0.5 * s_tot**2 / self.log_scale_sd**2
        return out

    # ------------------------------------------------------------------ positions
    def coefficients(self, theta: npt.ArrayLike, z_rest: npt.ArrayLike | None = None) -> np.ndarray:
        """Full coefficients (W, r): the leading ones and the rest (its conditional mean, plus ``F z_rest`` when
        given)."""
        th = self._theta(theta)
        return np.hstack([self.split(th)[3], self.rest.draw(th, z_rest)])

    def apply_pose(self, points: npt.ArrayLike, theta: npt.ArrayLike) -> np.ndarray:
        """Base-frame world points (W, K, 3) moved by the pose of each parameter vector (W, D)."""
        P = np.asarray(points, dtype=np.float64)
        if not self.sample_pose:
            return P
        omega, t, log_s, _ = self.split(theta)
        R = rotation_matrices(omega) * np.exp(log_s)[:, None, None]
        return (P - self.center) @ np.swapaxes(R, 1, 2) + (self.center + t)[:, None, :]

    def points(self, theta: npt.ArrayLike, ids: npt.ArrayLike | None = None) -> np.ndarray:
        """World positions (W, K, 3) mm of vertices ``ids`` (all when None) at the rest's conditional mean."""
        th = self._theta(theta)
        if ids is None:
            ids = np.arange(self.model.n_vertices)
        ids = np.asarray(ids, dtype=np.int64)
        key = ids.tobytes()
        aff = self._affine.get(key)
        if aff is None:
            aff = _Affine(self.model, ids, self.rest, self.n_pose)
            if len(self._affine) > 8:
                self._affine.clear()
            self._affine[key] = aff
        return self.apply_pose(aff(th), th)

    def points_of(
        self, theta: npt.ArrayLike, coefficients: npt.ArrayLike, ids: npt.ArrayLike | None = None
    ) -> np.ndarray:
        """World positions (W, K, 3) mm of vertices ``ids`` (all when None) for full coefficients (W, r) and poses
        (W, D)."""
        th = self._theta(theta)
        c = np.asarray(coefficients, dtype=np.float64).reshape(len(th), self.model.rank)
        if ids is None:
            X = self.model.instance_points(c)
        else:
            ids = np.asarray(ids, dtype=np.int64)
            W = self.model.scaled_basis.reshape(self.model.n_vertices, 3, self.model.rank)[ids]
            X = np.asarray(self.model.mean)[ids] + np.einsum("kar,wr->wka", W, c)
        return self.apply_pose(X.reshape(len(th), -1, 3), th)

    def pose_matrices(self, theta: npt.ArrayLike) -> np.ndarray:
        """The pose of each parameter vector as 4x4 matrices (W, 4, 4) acting on base-frame world points."""
        omega, t, log_s, _ = self.split(theta)
        W = len(omega)
        T = np.tile(np.eye(4), (W, 1, 1))
        if self.sample_pose:
            R = rotation_matrices(omega) * np.exp(log_s)[:, None, None]
            T[:, :3, :3] = R
            T[:, :3, 3] = self.center + t - np.einsum("wij,j->wi", R, self.center)
        return T

    # ------------------------------------------------------------------ derived parameterizations
    def with_rest(self, rest: RestConditional) -> Parameterization:
        """The same base and pose prior with another rest conditional."""
        return Parameterization(
            self.model,
            k=self.k,
            sample_pose=self.sample_pose,
            scale=self.scale,
            rotation_sd=self.rotation_sd,
            translation_sd=self.translation_sd,
            log_scale_sd=self.log_scale_sd,
            rest=rest,
            center=self.center,
            _accumulated=(self._acc_R, self._acc_t, self._acc_log_s),
        )

    def rebased(self, theta: npt.ArrayLike) -> tuple[Parameterization, np.ndarray, np.ndarray]:
        """The parameterization whose base is the pose of ``theta`` (D,): the new one, ``θ`` there (zero pose) and the
        4x4 move.

        Coefficients keep their meaning (the model is moved rigidly or by a
        similarity); the rotation centre moves with the model; the prior
        stays centred on the original base; the rest's conditional mean is
        carried over to first order in the pose (its pose gain is kept,
        measured from the new base).
        """
        th = self._theta(theta)[0]
        if not self.sample_pose:
            return self, th.copy(), np.eye(4)
        omega, t, log_s, a = self.split(th)
        T = self.pose_matrices(th)[0]
        R = rotation_matrices(omega)[0]
        acc = (R @ self._acc_R, self._acc_t + t[0], self._acc_log_s + float(log_s[0]))
        origin = np.concatenate([th[: self.n_pose], np.zeros(self.k)])
        out = Parameterization(
            self.model.transformed(T),
            k=self.k,
            sample_pose=True,
            scale=self.scale,
            rotation_sd=self.rotation_sd,
            translation_sd=self.translation_sd,
            log_scale_sd=self.log_scale_sd,
            rest=self.rest.shifted(origin),
            center=self.center + t[0],
            _accumulated=acc,
        )
        return out, np.concatenate([np.zeros(self.n_pose), a[0]]), T

    @property
    def accumulated_pose(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Rotation (3, 3), translation (3,) mm and log-scale of this base relative to the original base."""
        return self._acc_R.copy(), self._acc_t.copy(), self._acc_log_s

    def prior_mean_pose(self) -> np.ndarray:
        """The pose prior's centre (n_pose,) in this base's coordinates: the original base (first order in the
        rotation)."""
        if not self.sample_pose:
            return np.zeros(0)
        out = [rotation_vectors(self._acc_R.T)[0], -self._acc_t]  # R(ω) R_acc = I
        if self.scale:
            out.append([-self._acc_log_s])
        return np.concatenate(out)

    def pose_jacobian(self, points: npt.ArrayLike) -> np.ndarray:
        """d(position)/d(pose parameters) (K, 3, n_pose) at zero pose, at base-frame world points (K, 3) mm."""
        X = as_array(points, "points", shape=(None, 3))
        d = X - self.center
        J = np.zeros((len(X), 3, self.n_pose))
        if not self.sample_pose:
            return J
        for j, e in enumerate(np.eye(3)):
            J[:, :, j] = np.cross(e, d)
            J[:, j, 3 + j] = 1.0
        if self.scale:
            J[:, :, 6] = d
        return J

    def prior_sds(self) -> np.ndarray:
        """The prior SD (D,) of each parameter (rad, mm, log-scale, 1 per coefficient)."""
        pose = (
            ([self.rotation_sd] * 3 + [self.translation_sd] * 3 + ([self.log_scale_sd] if self.scale else []))
            if self.sample_pose
            else []
        )
        return np.array(pose + [1.0] * self.k, dtype=np.float64)

    def typical_scales(self) -> np.ndarray:
        """A scale (D,) per parameter for the optimiser and finite differences: 0.01 rad, 1 mm, 0.01, and 1 per
        coefficient."""
        pose = ([0.01] * 3 + [1.0] * 3 + ([0.01] if self.scale else [])) if self.sample_pose else []
        return np.array(pose + [1.0] * self.k, dtype=np.float64)
