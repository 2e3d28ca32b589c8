"""Chain diagnostics: acceptance, integrated autocorrelation time, effective sample size, the stopping rule.

The integrated autocorrelation time ``τ`` of each parameter is emcee's
estimator (:func:`emcee.autocorr.integrated_time`: the autocorrelation
function averaged over walkers, summed up to Sokal's automatic window
``M >= c τ`` with ``c = 5``). The effective sample size is
``steps x walkers / τ``: how many independent draws the chain is worth for
the mean of that parameter.

Stopping rule: the chain has converged when it is longer than ``factor x τ``
for every parameter (50 by default, emcee's recommendation, so the estimate
of ``τ`` itself is reliable), no ``τ`` changed by more than ``rtol`` since
the previous check, and, with ``min_ess``, every parameter's effective
sample size after burn-in reaches it: the Monte-Carlo error of a posterior
mean is then at most ``sd / sqrt(min_ess)``, and the ``n_samples`` kept
draws are nearly independent once ``min_ess >= 2 n_samples``. Otherwise it
runs until its budget (steps or seconds) and says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = ["ChainDiagnostics", "autocorrelation_time", "effective_sample_size", "converged", "burn_in_and_thin"]


def autocorrelation_time(chain: npt.ArrayLike, *, c: float = 5.0) -> np.ndarray:
    """Integrated autocorrelation time (D,) in steps of a chain (T, W, D) (no reliability check)."""
    from emcee.autocorr import integrated_time

    x = np.asarray(chain, dtype=np.float64)
    if x.ndim != 3 or x.shape[0] < 2:
        return np.full(x.shape[-1] if x.ndim else 1, np.nan)
    return integrated_time(x, c=c, tol=0, quiet=True)


def effective_sample_size(chain: npt.ArrayLike, tau: npt.ArrayLike | None = None) -> np.ndarray:
    """Effective sample size (D,) of a chain (T, W, D): ``T W / τ``."""
    x = np.asarray(chain)
    t = autocorrelation_time(x) if tau is None else np.asarray(tau, dtype=np.float64)
    return x.shape[0] * x.shape[1] / np.maximum(t, 1.0)


def converged(
    steps: int,
    tau: npt.ArrayLike,
    tau_previous: npt.ArrayLike | None,
    *,
    factor: float = 50.0,
    rtol: float = 0.01,
    ess: npt.ArrayLike | None = None,
    min_ess: float = 0.0,
) -> tuple[bool, str]:
    """The stopping rule and why not: ``steps > factor x τ``, ``|Δτ| / τ < rtol``, ``ESS >= min_ess`` (each parameter).

    ``ess`` (D,) is needed only with ``min_ess > 0``.
    """
    t = np.asarray(tau, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        return False, "autocorrelation time not yet estimable"
    long_enough = bool(np.all(steps > factor * t))
    if tau_previous is None:
        return False, f"chain of {steps} steps; max τ = {t.max():.1f} (first estimate)"
    prev = np.asarray(tau_previous, dtype=np.float64)
    change = float(np.max(np.abs(t - prev) / t))
    stable = change < rtol
    e = float(np.min(ess)) if ess is not None else np.inf
    enough = min_ess <= 0 or e >= min_ess
    if long_enough and stable and enough:
        tail = f"; min ESS {e:.0f} >= {min_ess:g}" if min_ess > 0 else ""
        return True, (
            f"chain of {steps} steps > {factor:g} x max τ = {factor * t.max():.0f}; "
            f"τ changed {100 * change:.2f} % < {100 * rtol:g} %{tail}"
        )
    why = []
    if not long_enough:
        why.append(f"{steps} steps <= {factor:g} x max τ = {factor * t.max():.0f}")
    if not stable:
        why.append(f"τ changed {100 * change:.1f} % >= {100 * rtol:g} %")
    if not enough:
        why.append(f"min ESS {e:.0f} < {min_ess:g}")
    return False, "; ".join(why)


def burn_in_and_thin(tau: npt.ArrayLike, steps: int) -> tuple[int, int]:
    """Steps to discard (``2 max τ``, at most half the chain) and thinning (``max(1, min τ / 2)``)."""
    t = np.asarray(tau, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        return steps // 2, 1
    burn = int(min(np.ceil(2 * t.max()), steps // 2))
    thin = max(1, int(0.5 * t.min()))
    return burn, thin


@dataclass
class ChainDiagnostics:
    """How a chain went and why it stopped.

    Attributes
    ----------
    steps, walkers : int
    names : tuple of str
        Parameter names.
    acceptance : ndarray of shape (W,)
        Acceptance fraction of each walker.
    tau : ndarray of shape (D,)
        Integrated autocorrelation time of each parameter, steps.
    ess : ndarray of shape (D,)
        Effective sample size of each parameter (after burn-in).
    stopped_by : {"converged", "max_steps", "max_seconds"}
    reason : str
        The stopping rule's last verdict.
    burn_in, thin : int
    seconds : float
        Sampling time of this call (a resumed run counts only its own).
    resumed_from : int
        Steps of the chain (after the adaptation) already in the backend when this call started.
    history : list of dict
        ``{"steps", "tau_max", "tau_min", "ess_min"}`` at every check.
    adaptation_steps : int
        Steps of the adaptation before the chain (not part of it).
    adaptation : list of dict
        ``{"phase", "steps", "acceptance"}`` of each phase of the adaptation.
    """

    steps: int
    walkers: int
    names: tuple
    acceptance: np.ndarray
    tau: np.ndarray
    ess: np.ndarray
    stopped_by: str
    reason: str
    burn_in: int
    thin: int
    seconds: float
    resumed_from: int = 0
    history: list = field(default_factory=list)
    adaptation_steps: int = 0
    adaptation: list = field(default_factory=list)

    @property
    def converged(self) -> bool:
        return self.stopped_by == "converged"

    @property
    def acceptance_fraction(self) -> float:
        return float(np.mean(self.acceptance))

    def to_dict(self) -> dict:
        return {
            "steps": int(self.steps),
            "walkers": int(self.walkers),
            "stopped_by": self.stopped_by,
            "converged": self.converged,
            "reason": self.reason,
            "acceptance_fraction": self.acceptance_fraction,
            "acceptance_range": [float(np.min(self.acceptance)), float(np.max(self.acceptance))],
            "tau": {n: float(t) for n, t in zip(self.names, self.tau)},
            "tau_max": float(np.max(self.tau)),
            "ess": {n: float(e) for n, e in zip(self.names, self.ess)},
            "ess_min": float(np.min(self.ess)),
            "burn_in": int(self.burn_in),
            "thin": int(self.thin),
            "seconds": float(self.seconds),
            "resumed_from": int(self.resumed_from),
            "history": list(self.history),
            "adaptation_steps": int(self.adaptation_steps),
            "adaptation": list(self.adaptation),
        }
