"""The maximum a posteriori start (nlopt) and the Laplace approximation around it.

The search runs in scaled coordinates ``z = (θ - θ0) / scales`` (one
typical step per parameter: 0.01 rad, 1 mm, one prior SD per coefficient)
with nlopt's L-BFGS and central-difference gradients, all ``2D`` points of
one gradient evaluated in a single vectorised call of the log-posterior.
When L-BFGS stops on a roundoff or fails, the best point seen is kept and a
derivative-free BOBYQA polish follows.

The Laplace covariance is the inverse of the negative Hessian of the
log-posterior at the MAP, by central differences in the scaled
coordinates, in two passes: the second with steps of 0.1 of the first
pass's standard deviations, so the steps fit the posterior's width.
Non-positive curvatures (a flat or non-concave direction) are replaced by
the prior's, through an eigen-decomposition.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from probscap.errors import InputError

__all__ = ["MapResult", "find_map", "laplace_covariance", "finite_difference_gradient"]


@dataclass(frozen=True)
class MapResult:
    """The outcome of :func:`find_map`.

    Attributes
    ----------
    theta : ndarray of shape (D,)
    log_prob : float
    start_log_prob : float
    evaluations : int
        Log-posterior evaluations (single points).
    message : str
        nlopt's result code, or what went wrong.
    converged : bool
        nlopt stopped on a tolerance (not on the evaluation budget or an error).
    """

    theta: np.ndarray
    log_prob: float
    start_log_prob: float
    evaluations: int
    message: str
    converged: bool

    def to_dict(self) -> dict:
        return {
            "theta": self.theta.tolist(),
            "log_prob": self.log_prob,
            "start_log_prob": self.start_log_prob,
            "evaluations": self.evaluations,
            "message": self.message,
            "converged": self.converged,
        }


def finite_difference_gradient(
    log_prob: Callable[[np.ndarray], np.ndarray], theta: npt.ArrayLike, scales: npt.ArrayLike, *, step: float = 1e-4
) -> tuple[float, np.ndarray]:
    """Value and central-difference gradient (D,) of a vectorised ``log_prob`` at ``theta`` (D,), steps ``step x
    scales``."""
    th = np.asarray(theta, dtype=np.float64)
    D = len(th)
    h = step * np.asarray(scales, dtype=np.float64)
    pts = np.tile(th, (2 * D + 1, 1))
    pts[1 : D + 1] += np.diag(h)
    pts[D + 1 :] -= np.diag(h)
    v = np.asarray(log_prob(pts), dtype=np.float64)
    return float(v[0]), (v[1 : D + 1] - v[D + 1 :]) / (2 * h)


_CODES = {
    1: "success",
    2: "stopval reached",
    3: "ftol reached",
    4: "xtol reached",
    5: "maxeval reached",
    6: "maxtime reached",
}


def find_map(
    log_prob: Callable[[np.ndarray], np.ndarray],
    theta0: npt.ArrayLike,
    *,
    scales: npt.ArrayLike | None = None,
    max_evaluations: int = 300,
    ftol_abs: float = 1e-6,
    xtol_rel: float = 1e-7,
) -> MapResult:
    """Maximise a vectorised log-posterior from ``theta0`` with nlopt (L-BFGS, central differences; BOBYQA polish).

    Parameters
    ----------
    log_prob : callable
        ``(W, D) -> (W,)``, e.g. a :class:`~probscap.core.inference.posterior.LogPosterior`.
    theta0 : ndarray of shape (D,)
    scales : ndarray of shape (D,), optional
        Typical size of a step of each parameter (ones by default).
    max_evaluations : int
        Most gradient evaluations of L-BFGS (each ``2D + 1`` points).
    ftol_abs : float
        Stop when the log-posterior improves by less than this (nats).
    xtol_rel : float
        Stop when the scaled step is below this relative size.

    Returns
    -------
    MapResult
    """
    import nlopt

    th0 = np.asarray(theta0, dtype=np.float64).reshape(-1)
    D = len(th0)
    s = np.ones(D) if scales is None else np.asarray(scales, dtype=np.float64).reshape(D)
    if np.any(~(s > 0)):
        raise InputError("parameter `scales` must be > 0 for every parameter")
    start = float(np.atleast_1d(log_prob(th0[None]))[0])
    if not np.isfinite(start):
        raise InputError(
            "the log-posterior is not finite at the starting point; start from a shape and pose that "
            "project into the images"
        )
    best = {"z": np.zeros(D), "f": -start, "n": 1}

    def objective(z: np.ndarray, grad: np.ndarray) -> float:
        th = th0 + s * z
        if grad.size > 0:
            f, g = finite_difference_gradient(log_prob, th, s)
            best["n"] += 2 * D + 1
            grad[:] = -g * s if np.isfinite(f) and np.all(np.isfinite(g)) else 0.0
        else:
            f = float(np.atleast_1d(log_prob(th[None]))[0])
            best["n"] += 1
        val = -f if np.isfinite(f) else 1e300
        if val < best["f"]:
            best["z"], best["f"] = np.array(z, copy=True), val
        return val

    message, converged = "", False
    for algorithm, budget in ((nlopt.LD_LBFGS, max_evaluations), (nlopt.LN_BOBYQA, 20 * D + 40)):
        opt = nlopt.opt(algorithm, D)
        opt.set_min_objective(objective)
        opt.set_maxeval(int(budget))
        opt.set_ftol_abs(ftol_abs)
        opt.set_xtol_rel(xtol_rel)
        if algorithm == nlopt.LN_BOBYQA:
            opt.set_initial_step(0.05)
        try:
            opt.optimize(best["z"].copy())
            code = opt.last_optimize_result()
            message = _CODES.get(code, f"nlopt code {code}")
            if algorithm == nlopt.LD_LBFGS and code in (1, 3, 4):
                converged = True
                break
            converged = code in (1, 3, 4)

        except Exception as exc:
            message = f"{type(exc).__name__}: {exc}".rstrip(": ")
    z = best["z"]
    return MapResult(th0 + s * z, -best["f"], start, best["n"], message, converged)


def _hessian(
    log_prob: Callable[[np.ndarray], np.ndarray], theta: np.ndarray, scales: np.ndarray, step: float
) -> np.ndarray:
    """Central-difference Hessian (D, D) of ``log_prob`` at ``theta`` in coordinates ``θ / scales``, one vectorised
    call."""
    th = np.asarray(theta, dtype=np.float64)
    D = len(th)
    h = step
    E = np.eye(D) * h
    pts = [th]
    pairs = [(i, j) for i in range(D) for j in range(i + 1, D)]
    for i in range(D):
        pts += [th + E[i] * scales, th - E[i] * scales]
    for i, j in pairs:
        d = (E[i] + E[j]) * scales
        e = (E[i] - E[j]) * scales
        pts += [th + d, th - d, th + e, th - e]
    v = np.asarray(log_prob(np.array(pts)), dtype=np.float64)
    f0 = v[0]
    H = np.zeros((D, D))
    for i in range(D):
        H[i, i] = (v[1 + 2 * i] - 2 * f0 + v[2 + 2 * i]) / h**2
    base = 1 + 2 * D
    for n, (i, j) in enumerate(pairs):
        a, b, c, d = v[base + 4 * n : base + 4 * n + 4]
        H[i, j] = H[j, i] = (a + b - c - d) / (4 * h * h)
    return H


def laplace_covariance(
    log_prob: Callable[[np.ndarray], np.ndarray],
    theta: npt.ArrayLike,
    *,
    scales: npt.ArrayLike | None = None,
    prior_sd: npt.ArrayLike | None = None,
) -> np.ndarray:
    """The Laplace covariance (D, D) at a mode: ``(-∇² log π)⁻¹`` by central differences, in two passes.

    Parameters
    ----------
    log_prob : callable ``(W, D) -> (W,)``
    theta : ndarray of shape (D,)
        The mode (MAP).
    scales : ndarray of shape (D,), optional
        Typical parameter scales for the first pass (ones by default).
    prior_sd : ndarray of shape (D,), optional
        Replaces the curvature of directions that are flat or not concave
        (``1 / prior_sd²``); ``scales`` when absent.
    """
    th = np.asarray(theta, dtype=np.float64).reshape(-1)
    D = len(th)
    s = np.ones(D) if scales is None else np.asarray(scales, dtype=np.float64).reshape(D)
    fallback = s if prior_sd is None else np.asarray(prior_sd, dtype=np.float64).reshape(D)
    cov = None
    for step_scales in (s * 0.05, None):
        if step_scales is None:
            step_scales = 0.1 * np.sqrt(np.clip(np.diag(cov), 1e-300, None))
        H = _hessian(log_prob, th, step_scales, 1.0)  # in units of step_scales
        A = -(H / step_scales[:, None]) / step_scales[None, :]
        A = 0.5 * (A + A.T)
        if not np.all(np.isfinite(A)):
            raise InputError(
                "the log-posterior is not finite around the MAP; the Laplace approximation is undefined there"
            )
        # Jacobi-scaled eigen-decomposition: non-positive curvature -> the fallback's
        d = 1.0 / np.sqrt(np.clip(np.abs(np.diag(A)), 1e-300, None))
        ev, V = np.linalg.eigh(d[:, None] * A * d[None, :])
        floor = 1e-10 * max(float(ev.max()), 1e-300)
        if np.any(ev <= floor):
            fb = np.diag(d * d / fallback**2)
            fb_ev = np.einsum("ij,jk,ki->i", V.T, fb, V)
            ev = np.where(ev > floor, ev, np.maximum(fb_ev, floor))
        cov = (d[:, None] * (V / ev) @ V.T) * d[None, :]
        cov = 0.5 * (cov + cov.T)
    return cov
