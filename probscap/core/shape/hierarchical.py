"""A low-rank GP whose covariance is a sum of blocks with amplitudes, fit per case by the evidence.

The covariance of the 3N vertex coordinates is

    K(a) = Σ_j a_j² F_j F_jᵀ,        F_j (3N, r_j) mm, a_j >= 0,

the blocks ``F_j`` being low-rank factors of kernels (the default
scapula model's shape kernel, its regional kernels at the processes and
angles, a model-error kernel) at their nominal standard deviations, and the
amplitudes ``a`` dimensionless multipliers of those SDs. All blocks live in
one orthonormal basis ``Q`` (3N, q) of their joint span, ``F_j = Q C_j``
with ``C_j`` (q, r_j), so the model at any amplitudes is the eigen-
decomposition of the small ``Σ a_j² C_j C_jᵀ`` (q x q) and one product:
:class:`HierarchicalGP` *is* a :class:`~probscap.core.shape.LowRankGP` at
its current amplitudes (everything a LowRankGP does works on it; its
posterior is a plain LowRankGP) and also knows its blocks.

**The evidence.** Observations ``y_k = x_{i_k} + ε_k`` (noise covariance or
precision, possibly singular: a ray) give, with the whitened rows
``G = D^{-1/2} qᵀ Q_o`` and data ``z = D^{-1/2} qᵀ (y - μ_o)`` (the noise in
its eigenbasis, unobserved directions dropped), the sufficient statistics
``H = GᵀG`` (q, q), ``b = Gᵀz``, ``c = zᵀz``. With ``β ~ N(0, I_R)`` the
stacked block coefficients, ``L(a) = [a_1 C_1, ..., a_m C_m]``, ``P = CᵀHC``
and ``v = Cᵀb``, the matrix determinant lemma and Woodbury give

    log p(y | a) = -½ [n log 2π + Σ log s + log det A + c - uᵀ A⁻¹ u],
    A = I_R + D P D,   u = D v,   D = diag(a_j repeated r_j times),

exactly ``log N(y; μ_o, K_oo(a) + Σ)``. Its gradient in ``log a_j`` is
``|w_j|² + tr(A⁻¹)_jj - r_j`` with ``w = A⁻¹ u`` (the posterior mean of
block j's coefficients: the classic variance-component identity), so a
fit costs one q x q product per call and an R x R Cholesky per evaluation.
:meth:`HierarchicalGP.fit_amplitudes` maximises the evidence times a
log-normal hyperprior on each amplitude (``log a_j ~ N(0, prior_sd_j²)``,
flat when the SD is infinite) within each block's bounds (L-BFGS-B).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from probscap._util.validation import as_array
from probscap.core.shape.gp import LowRankGP
from probscap.errors import InputError

__all__ = ["Block", "EvidenceFit", "HierarchicalGP"]

_LOG2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class Block:
    """One additive part of a :class:`HierarchicalGP`'s covariance and the range of its amplitude.

    Parameters
    ----------
    name : str
    bounds : (float, float)
        Smallest and largest amplitude the evidence fit may choose (``lo > 0``; ``lo == hi`` fixes it).
    prior_sd : float
        SD of ``log a`` under the hyperprior ``log a ~ N(0, prior_sd²)`` (``inf``: flat within the bounds).
    description : str
        What the block is (kernel, length scales), for reports.
    unresolved_sd : float, mm
        SD (at amplitude 1) of the part of the block's field finer than its
        low-rank factor resolves, taken as independent at every vertex along
        the surface normal: it scales with the amplitude and is added to the
        posterior's variance (:attr:`HierarchicalGP.unresolved_sd`), not
        conditioned on.
    prior_mean_block : str or None
        The hyperprior is ``log a ~ N(log a_parent, prior_sd²)`` with the
        amplitude of this other block (an exchangeable pair: where the
        observations cannot tell this block's amplitude, it follows the
        parent's) instead of ``N(0, prior_sd²)``; None (default) for the latter.
    """

    name: str
    bounds: tuple[float, float] = (1.0, 1.0)
    prior_sd: float = float("inf")
    description: str = ""
    unresolved_sd: float = 0.0
    prior_mean_block: str | None = None

    def __post_init__(self):
        lo, hi = (float(b) for b in self.bounds)
        if not (0 < lo <= hi < np.inf):
            raise InputError(f"block {self.name!r}: `bounds` must satisfy 0 < lo <= hi < inf, got {self.bounds!r}")
        if not self.prior_sd > 0:
            raise InputError(
                f"block {self.name!r}: `prior_sd` must be > 0 (inf for a flat hyperprior), got {self.prior_sd!r}"
            )
        if self.prior_mean_block == self.name:
            raise InputError(f"block {self.name!r}: `prior_mean_block` must name another block")
        if not 0 <= self.unresolved_sd < np.inf:
            raise InputError(
                f"block {self.name!r}: `unresolved_sd` must be finite and >= 0 (mm), got {self.unresolved_sd!r}"
            )
        object.__setattr__(self, "bounds", (lo, hi))


@dataclass(frozen=True)
class EvidenceFit:
    """The amplitudes that maximise the evidence (times the hyperprior) for some observations.

    Attributes
    ----------
    amplitudes : dict of str to float
    log_evidence : float
        ``log p(y | amplitudes)``, nats.
    log_evidence_start : float
        ``log p(y | amplitudes)`` at the amplitudes the fit started from.
    log_hyperprior : float
        ``Σ log N(log a_j; c_j, prior_sd_j²)`` up to its constant (0 for flat ones), ``c_j`` 0 or the parent's
        ``log a`` (:attr:`Block.prior_mean_block`).
    at_upper_bound : tuple of str
        Blocks whose amplitude (or ``noise:GROUP`` whose noise scale) ended at its upper bound (the data asked for
        more).
    evaluations : int
    noise_scales : dict
        The factor ``κ`` on the noise SDs of each observation group (empty without groups).
    """

    amplitudes: dict
    log_evidence: float
    log_evidence_start: float
    log_hyperprior: float
    at_upper_bound: tuple = ()
    evaluations: int = 0
    noise_scales: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "amplitudes": dict(self.amplitudes),
            "noise_scales": {str(k): v for k, v in self.noise_scales.items()},
            "log_evidence": self.log_evidence,
            "log_evidence_start": self.log_evidence_start,
            "log_hyperprior": self.log_hyperprior,
            "at_upper_bound": list(self.at_upper_bound),
            "evaluations": self.evaluations,
        }


def _view(Q: np.ndarray, C: list[np.ndarray], amps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Basis (3N, q) and eigenvalues (q,) descending of ``Q (Σ a_j² C_j C_jᵀ) Qᵀ``."""
    from scipy.linalg import eigh

    M = sum(a * a * (Cj @ Cj.T) for a, Cj in zip(amps, C))
    ev, U = eigh(0.5 * (M + M.T), check_finite=False)
    ev, U = np.clip(ev[::-1], 0.0, None), U[:, ::-1]
    return Q @ U, ev


class HierarchicalGP(LowRankGP):
    """A :class:`LowRankGP` at amplitudes ``a`` of additive covariance blocks, which the evidence can refit.

    Build one with :meth:`from_factors`. Its LowRankGP attributes (``basis``,
    ``eigenvalues``, ...) are those of ``K(a)``; :meth:`with_amplitudes`,
    :meth:`fit_amplitudes` and :meth:`transformed` return HierarchicalGPs,
    every other derived model (posterior, truncation, marginal) a plain LowRankGP.

    Parameters
    ----------
    reference : Mesh
    mean : ndarray of shape (N, 3), float64, mm, or None (the reference's vertices)
    q_basis : ndarray of shape (3N, q)
        Orthonormal basis of the blocks' joint span (rows interleaved x1, y1, z1, ...).
    coefficients : sequence of ndarray of shape (q, r_j), mm
        ``C_j``: block j's factor is ``q_basis @ C_j`` at amplitude 1.
    blocks : sequence of Block
        One per entry of ``coefficients``, in the same order.
    amplitudes : dict of str to float
        The amplitude of every block.
    noise_variance, landmark_ids, info
        As :class:`LowRankGP`.
    """

    def __init__(
        self,
        reference,
        mean,
        q_basis,
        coefficients,
        blocks,
        amplitudes,
        *,
        noise_variance: float = 0.0,
        landmark_ids: dict | None = None,
        info: dict | None = None,
        _view_cache=None,
    ):
        self._q = q_basis
        self._c = [np.asarray(c) for c in coefficients]
        self._blocks = tuple(blocks)
        self._amps = np.array([float(amplitudes[b.name]) for b in self._blocks])
        names = {b.name for b in self._blocks}
        for b in self._blocks:
            if b.prior_mean_block is not None and b.prior_mean_block not in names:
                raise InputError(
                    f"block {b.name!r}: `prior_mean_block` {b.prior_mean_block!r} is not a block of this model "
                    f"({', '.join(sorted(names))})"
                )
        basis, ev = _view(self._q, self._c, self._amps) if _view_cache is None else _view_cache
        meta = dict(info or {})
        meta["amplitudes"] = ", ".join(f"{b.name}={a:.4g}" for b, a in zip(self._blocks, self._amps))
        super().__init__(
            reference,
            mean,
            basis,
            ev,
            noise_variance=noise_variance,
            landmark_ids=landmark_ids,
            info=meta,
            _check=False,
        )

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_factors(
        cls,
        reference,
        mean,
        factors: dict,
        blocks,
        *,
        amplitudes: dict | None = None,
        noise_variance: float = 0.0,
        landmark_ids=None,
        info=None,
        rtol: float = 1e-10,
    ) -> HierarchicalGP:
        """A model from block factors at their nominal SDs.

        Parameters
        ----------
        reference : Mesh
        mean : ndarray of shape (N, 3), float64, mm, or None (the reference)
        factors : dict of str to ndarray of shape (3N, r_j), mm
            ``F_j`` with ``K_j = F_j F_jᵀ``, by block name.
        blocks : sequence of Block
            One per factor (order kept).
        amplitudes : dict of str to float, optional
            Starting amplitudes (1, clipped to each block's bounds, when absent).
        rtol : float
            Directions of the joint span with squared singular value below ``rtol`` times the largest are dropped.
        """
        from scipy.linalg import svd

        blocks = list(blocks)
        names = [b.name for b in blocks]
        if sorted(names) != sorted(factors) or len(set(names)) != len(names):
            raise InputError(
                f"`blocks` ({names}) and `factors` ({sorted(factors)}) must name the same blocks, once each"
            )
        N = reference.n_vertices
        F = [as_array(factors[n], f"factors[{n!r}]", shape=(3 * N, None)) for n in names]
        U, s, _ = svd(np.concatenate(F, axis=1), full_matrices=False, lapack_driver="gesdd", check_finite=False)
        keep = s**2 > rtol * s[0] ** 2
        Q = np.ascontiguousarray(U[:, keep])
        C = [Q.T @ f for f in F]
        amps = {
            b.name: float(
                np.clip(1.0 if amplitudes is None or b.name not in amplitudes else amplitudes[b.name], *b.bounds)
            )
            for b in blocks
        }
        return cls(
            reference, mean, Q, C, blocks, amps, noise_variance=noise_variance, landmark_ids=landmark_ids, info=info
        )

    # ------------------------------------------------------------------ attributes
    @property
    def blocks(self) -> tuple[Block, ...]:
        return self._blocks

    @property
    def amplitudes(self) -> dict[str, float]:
        """Current amplitude of each block (a copy)."""
        return {b.name: float(a) for b, a in zip(self._blocks, self._amps)}

    @property
    def unresolved_sd(self) -> float:
        """SD (mm) along the surface normal of the model error no block resolves: ``sqrt(Σ (a_j unresolved_sd_j)²)``.

        Independent at every vertex; :func:`~probscap.core.pipeline.fit` and
        the sampler add its square to each vertex's variance along the normal.
        """
        return float(np.sqrt(sum((a * b.unresolved_sd) ** 2 for a, b in zip(self._amps, self._blocks))))

    def block_ranks(self) -> dict[str, int]:
        return {b.name: int(c.shape[1]) for b, c in zip(self._blocks, self._c)}

    def block_factor(self, name: str) -> np.ndarray:
        """``F_j = Q C_j`` (3N, r_j), mm, at the nominal SD (amplitude 1) and the current pose."""
        return self._q @ self._c[self._index(name)]

    def _index(self, name: str) -> int:
        for k, b in enumerate(self._blocks):
            if b.name == name:
                return k
        raise InputError(f"unknown block {name!r}; this model has: {', '.join(b.name for b in self._blocks)}")

    def __repr__(self) -> str:
        amps = ", ".join(f"{k}={v:.3g}" for k, v in self.amplitudes.items())
        return f"HierarchicalGP(n_vertices={self.n_vertices}, rank={self.rank}, amplitudes=({amps}))"

    def _like(
        self,
        *,
        reference=None,
        mean=None,
        q_basis=None,
        coefficients=None,
        amplitudes=None,
        landmark_ids=None,
        info=None,
        noise_variance=None,
        view=None,
    ) -> HierarchicalGP:
        return HierarchicalGP(
            self._reference if reference is None else reference,
            self._mean if mean is None else mean,
            self._q if q_basis is None else q_basis,
            self._c if coefficients is None else coefficients,
            self._blocks,
            self.amplitudes if amplitudes is None else amplitudes,
            noise_variance=self._noise_variance if noise_variance is None else noise_variance,
            landmark_ids=self._landmark_ids if landmark_ids is None else landmark_ids,
            info=self.info if info is None else info,
            _view_cache=view,
        )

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
        if (
            reference is None and mean is None and basis is None and eigenvalues is None
        ):  # same covariance: keep the blocks
            view = (self._basis, self._eigenvalues)
            return self._like(landmark_ids=landmark_ids, noise_variance=noise_variance, info=info, view=view)
        return super()._derive(
            reference=reference,
            mean=mean,
            basis=basis,
            eigenvalues=eigenvalues,
            landmark_ids=landmark_ids,
            noise_variance=noise_variance,
            info=info,
        )

    # ------------------------------------------------------------------ amplitudes
    def with_amplitudes(self, amplitudes: dict) -> HierarchicalGP:
        """The same blocks at other amplitudes (names not given keep theirs); each must lie within its block's
        bounds."""
        amps = self.amplitudes
        for name, a in dict(amplitudes).items():
            b = self._blocks[self._index(name)]
            a = float(a)
            lo, hi = b.bounds
            if not lo * (1 - 1e-9) <= a <= hi * (1 + 1e-9):
                raise InputError(f"amplitude of block {name!r} must lie in [{lo:g}, {hi:g}], got {a!r}")
            amps[name] = float(np.clip(a, lo, hi))
        return self._like(amplitudes=amps)

    def transformed(self, matrix) -> HierarchicalGP:
        """The whole model moved by a rigid or similarity 4x4 transform (mm); the amplitudes are kept."""
        moved = LowRankGP.transformed(self, matrix)  # validates; rotates the current basis, scales the eigenvalues
        T = np.asarray(matrix, dtype=float)
        s = float(np.linalg.det(T[:3, :3])) ** (1.0 / 3.0)
        R = T[:3, :3] / s
        N, q = self.n_vertices, self._q.shape[1]
        Q = np.einsum("ab,nbr->nar", R, self._q.reshape(N, 3, q)).reshape(3 * N, q)
        return self._like(
            reference=moved.reference,
            mean=moved.mean,
            q_basis=Q,
            coefficients=[s * c for c in self._c],
            noise_variance=moved.noise_variance,
            view=(moved.basis, moved.eigenvalues),
        )

    def _statistics(self, point_ids, targets, noise, precision) -> tuple:
        """Whitened sufficient statistics of observations: H (q, q), b (q,), c, n, Σ log s."""
        from probscap.core.shape.posterior import HARD_RTOL, noise_axes

        ids = self.point_ids(point_ids)
        if len(ids) == 0:
            raise InputError("parameter `point_ids` is empty: give at least one observation")
        Y = as_array(targets, "targets", shape=(len(ids), 3))
        axes, variances = noise_axes(len(ids), noise, precision, default_variance=self._noise_variance)
        q = self._q.shape[1]
        Qo = self._q.reshape(self.n_vertices, 3, q)[ids]
        G = np.einsum("kaj,kar->kjr", axes, Qo).reshape(-1, q)
        z = np.einsum("kaj,ka->kj", axes, Y - self._mean[ids]).reshape(-1)
        s = variances.reshape(-1)
        ok = np.isfinite(s)
        G, z, s = G[ok], z[ok], s[ok]
        GL = G @ np.concatenate([a * c for a, c in zip(self._amps, self._c)], axis=1)
        if np.any(s <= HARD_RTOL * np.maximum(np.einsum("ij,ij->i", GL, GL), 1e-300)):
            raise InputError(
                "the evidence of the amplitudes needs noisy observations; some have zero noise: give them noise > 0"
            )
        w = 1.0 / np.sqrt(s)
        Gw, zw = G * w[:, None], z * w
        return Gw.T @ Gw, Gw.T @ zw, float(zw @ zw), len(s), float(np.sum(np.log(s)))

    def _evidence_function(self, point_ids, targets, noise, precision, noise_groups=None):
        """``f(θ) -> (log p(y | a, κ), gradient)`` with ``θ = (log a_1, ..., log a_m, log κ_1, ...)``.

        ``κ_g`` multiplies the noise SDs of observation group ``g`` (``noise_groups``: one integer label per
        observation; no κ when None).
        """
        from scipy.linalg import cho_factor, cho_solve, solve_triangular

        groups = None if noise_groups is None else np.asarray(noise_groups).reshape(-1)
        labels = [None] if groups is None else sorted(set(groups.tolist()))
        stats = []
        for g in labels:  # sufficient statistics per noise group
            sel = None if g is None else np.flatnonzero(groups == g)
            ids = point_ids if sel is None else self.point_ids(point_ids)[sel]
            Y = targets if sel is None else np.asarray(targets)[sel]
            nz = noise if sel is None or noise is None or np.ndim(noise) == 0 else np.asarray(noise)[sel]
            pr = precision if sel is None or precision is None else np.asarray(precision)[sel]
            stats.append(self._statistics(ids, Y, nz, pr))
        C = np.concatenate(self._c, axis=1)
        Ps = [C.T @ H @ C for H, *_ in stats]
        vs = [C.T @ b for _, b, *_ in stats]
        sizes = [cj.shape[1] for cj in self._c]
        edges = np.cumsum([0] + sizes)
        m = len(sizes)
        R = int(edges[-1])

        def f(theta):
            theta = np.asarray(theta, dtype=float)
            a = np.exp(theta[:m])
            lam = np.ones(len(stats)) if groups is None else np.exp(-2.0 * theta[m:])  # 1 / κ²
            d = np.repeat(a, sizes)
            A = sum(l * P for l, P in zip(lam, Ps))
            A = d[:, None] * A * d[None, :]
            A[np.diag_indices_from(A)] += 1.0
            cf = cho_factor(A, lower=True, check_finite=False)
            u = d * sum(l * v for l, v in zip(lam, vs))
            w = cho_solve(cf, u, check_finite=False)
            logdet = 2.0 * float(np.sum(np.log(np.diag(cf[0]))))
            const = sum(n * _LOG2PI + logs - n * np.log(l) + l * c for (_, _, c, n, logs), l in zip(stats, lam))
            logp = -0.5 * (const + logdet - float(u @ w))
            Linv = solve_triangular(cf[0], np.eye(R), lower=True, check_finite=False)
            S = Linv.T @ Linv if groups is not None else None
            diag_s = np.einsum("ij,ij->j", Linv, Linv)
            t = w * w + diag_s
            grad = [t[edges[j] : edges[j + 1]].sum() - sizes[j] for j in range(m)]
            for (_, _, c, n, _), l, P, v in zip(stats, lam, Ps, vs) if groups is not None else ():
                # d log p / d log κ_g = -n_g + l_g [c_g - 2 wᵀ D v_g + wᵀ D P_g D w + tr(S D P_g D)]
                dw = d * w
                grad.append(
                    -n
                    + l
                    * (c - 2.0 * float(dw @ v) + float(dw @ P @ dw) + float(np.sum(S * (d[:, None] * P * d[None, :]))))
                )
            return logp, np.array(grad)

        return f

    def log_evidence(
        self,
        point_ids,
        targets,
        noise=None,
        *,
        precision=None,
        amplitudes: dict | None = None,
        noise_groups=None,
        noise_scales: dict | None = None,
    ) -> float:
        """``log p(targets | amplitudes)`` (nats), at this model's amplitudes or at ``amplitudes``.

        Same as :meth:`LowRankGP.log_marginal_likelihood` of the model at those amplitudes, computed without forming
        it. With ``noise_groups`` (a label per observation), ``noise_scales`` (label -> κ) multiplies each group's
        noise SDs.
        """
        amps = self.amplitudes if amplitudes is None else {**self.amplitudes, **dict(amplitudes)}
        theta = list(np.log([max(float(amps[b.name]), 1e-300) for b in self._blocks]))
        if noise_groups is not None:
            labels = sorted(set(np.asarray(noise_groups).reshape(-1).tolist()))
            theta += [float(np.log((noise_scales or {}).get(g, 1.0))) for g in labels]
        return self._evidence_function(point_ids, targets, noise, precision, noise_groups)(np.array(theta))[0]

    def evidence_fit(
        self,
        point_ids,
        targets,
        noise=None,
        *,
        precision=None,
        noise_groups=None,
        noise_scale_bounds=(1.0, 5.0),
        max_evaluations: int = 200,
    ) -> EvidenceFit:
        """The amplitudes maximising ``log p(targets | a) + log hyperprior(a)`` within the blocks' bounds.

        Same observation arguments as :meth:`LowRankGP.posterior` (noise SDs
        or covariances, or a possibly singular ``precision``). Starts from the
        current amplitudes; L-BFGS-B on ``log a`` with the exact gradient.

        Parameters
        ----------
        noise_groups : array_like of shape (K,), optional
            A label (int or str) per observation: each group's noise SDs are
            multiplied by a factor ``κ_g`` fit with the amplitudes (flat
            hyperprior within ``noise_scale_bounds``): how much worse than
            their stated noise the model meets them. ``EvidenceFit.noise_scales``
            holds them.
        noise_scale_bounds : (float, float)
        """
        from scipy.optimize import minimize

        labels = [] if noise_groups is None else sorted(set(np.asarray(noise_groups).reshape(-1).tolist()))
        if noise_groups is not None:
            lo_k, hi_k = (float(b) for b in noise_scale_bounds)
            if not 0 < lo_k <= hi_k < np.inf:
                raise InputError(
                    f"parameter `noise_scale_bounds` must satisfy 0 < lo <= hi < inf, got {noise_scale_bounds!r}"
                )
        f = self._evidence_function(point_ids, targets, noise, precision, noise_groups)
        lo = (
            np.log([b.bounds[0] for b in self._blocks] + [lo_k] * len(labels))
            if labels
            else np.log([b.bounds[0] for b in self._blocks])
        )
        hi = (
            np.log([b.bounds[1] for b in self._blocks] + [hi_k] * len(labels))
            if labels
            else np.log([b.bounds[1] for b in self._blocks])
        )
        inv_var = np.array(
            [0.0 if not np.isfinite(b.prior_sd) else 1.0 / b.prior_sd**2 for b in self._blocks] + [0.0] * len(labels)
        )
        # the hyperprior's centre: 0, or the log amplitude of the parent block (theta_j - theta_parent)
        parent = np.array(
            [-1 if b.prior_mean_block is None else self._index(b.prior_mean_block) for b in self._blocks]
            + [-1] * len(labels)
        )
        coupled = np.flatnonzero(parent >= 0)

        def hyper(theta: np.ndarray) -> tuple[float, np.ndarray]:
            dev = theta.copy()
            dev[coupled] -= theta[parent[coupled]]
            grad = inv_var * dev
            np.add.at(grad, parent[coupled], -grad[coupled])
            return -0.5 * float(np.sum(inv_var * dev * dev)), -grad

        theta0 = np.clip(np.concatenate([np.log(self._amps), np.zeros(len(labels))]), lo, hi)
        count = [0]

        def objective(theta):
            count[0] += 1
            lp, g = f(theta)
            lh, gh = hyper(theta)
            return -(lp + lh), -(g + gh)

        start = f(theta0)[0]
        free = hi > lo
        if np.any(free):
            res = minimize(
                objective,
                theta0,
                jac=True,
                method="L-BFGS-B",
                bounds=list(zip(lo, hi)),
                options={"maxfun": int(max_evaluations), "ftol": 1e-10, "gtol": 1e-6},
            )
            theta = np.clip(res.x, lo, hi)
        else:
            theta = theta0
        logp = f(theta)[0]
        m = len(self._blocks)
        amps = {b.name: float(np.exp(t)) for b, t in zip(self._blocks, theta[:m])}
        names = [b.name for b in self._blocks] + [f"noise:{g}" for g in labels]
        top = tuple(nm for nm, t, h, fr in zip(names, theta, hi, free) if fr and t >= h - 1e-6)
        return EvidenceFit(
            amps,
            float(logp),
            float(start),
            hyper(theta)[0],
            top,
            count[0],
            {g: float(np.exp(t)) for g, t in zip(labels, theta[m:])},
        )

    def fit_amplitudes(self, point_ids, targets, noise=None, *, precision=None) -> HierarchicalGP:
        """This model at the amplitudes :meth:`evidence_fit` finds (its result in ``model.last_fit``)."""
        fit = self.evidence_fit(point_ids, targets, noise, precision=precision)
        out = self.with_amplitudes(fit.amplitudes)
        out.last_fit = fit
        return out

    last_fit: EvidenceFit | None = None
