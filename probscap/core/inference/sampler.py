"""emcee's EnsembleSampler around the pose-and-shape posterior: MAP start, adaptation, moves, HDF resume, stopping rule.

:func:`run_ensemble` is the generic loop: an :class:`emcee.EnsembleSampler`
with ``vectorize=True`` (the log-posterior sees all walkers at once), the
moves given (emcee's own and :mod:`~probscap.core.inference.moves`'), an
optional :class:`emcee.backends.HDFBackend`, and the stopping rule of
:mod:`~probscap.core.inference.diagnostics` checked every ``check_every``
steps: it stops when the chain is long enough relative to the integrated
autocorrelation time, that time is stable and the effective sample size
reaches its target, or at its budget (steps, seconds), and says which.
emcee's random state is seeded explicitly (never numpy's global one) and
saved by the backend with every step, so a run continued from its file
draws what the uninterrupted run would have.

With an :class:`Adaptation` the chain first *fits its own proposal*, and
only what follows is kept: ``pilot_steps`` of the pilot moves (emcee's
ensemble moves and the Laplace move, started from the Laplace
approximation), whose second half gives the mean and covariance of a
:class:`~probscap.core.inference.moves.FittedMove`; then ``rounds`` of
``round_steps`` with the production moves built on the latest fit, each
refitted to its own draws (near-independent, so the fit sharpens fast).
The production chain then runs with the last fit *frozen*: a fixed
Markov kernel whose stationary law is the posterior, whatever the fit
(the fit only sets how fast it mixes). Every fit is a function of stored
steps, so a resumed run refits the same proposal from its file.

:func:`sample_posterior` is the whole method for a shape model and its
likelihood terms: rounds of (derive the terms at the base shape ->
linearise them into the reference Gaussian of all coefficients -> MAP by
nlopt -> move the base to the MAP), the Laplace approximation at the MAP,
walkers drawn from it, the adaptation, the chain, and
:class:`PosteriorSamples`. With a backend file the setup (final base pose,
reference Gaussian, rim vertices, MAP, Laplace covariance) is stored beside
the chain, and a later call with the same inputs resumes the chain instead
of starting again.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap.core.inference.diagnostics import (
    ChainDiagnostics,
    autocorrelation_time,
    burn_in_and_thin,
    converged,
    effective_sample_size,
)
from probscap.errors import InputError

if TYPE_CHECKING:
    import emcee

    from probscap.core.inference.likelihoods import Term
    from probscap.core.inference.map import MapResult
    from probscap.core.inference.parameters import Parameterization
    from probscap.core.inference.posterior import LogPosterior
    from probscap.core.inference.samples import PosteriorSamples
    from probscap.core.inference.settings import InferenceSettings
    from probscap.core.shape.gp import LowRankGP

__all__ = [
    "ChainResult",
    "Adaptation",
    "fit_moments",
    "run_ensemble",
    "SamplingResult",
    "sample_posterior",
    "sampler_adaptation",
    "default_walkers",
]

_SETUP = "probscap_setup"


@dataclass
class ChainResult:
    """A finished (or budget-stopped) chain.

    Attributes
    ----------
    chain : ndarray of shape (T, W, D)
        Every step of every walker (the whole chain, resumed part included).
    log_prob : ndarray of shape (T, W)
    diagnostics : ChainDiagnostics
    """

    chain: np.ndarray
    log_prob: np.ndarray
    diagnostics: ChainDiagnostics

    def flat(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Samples after burn-in and thinning, flattened over walkers: ``theta (S, D)``, ``log_prob (S,)``.

        With ``n``, at most ``n`` of them: every walker at ``ceil(n / W)``
        evenly spaced steps (so no walker is left out), trimmed evenly to ``n``.
        """
        d = self.diagnostics
        x, lp = self.chain[d.burn_in :: d.thin], self.log_prob[d.burn_in :: d.thin]
        T, W = lp.shape
        if n is not None and T * W > n:
            steps = np.unique(np.linspace(0, T - 1, min(T, -(-int(n) // W))).round().astype(int))
            x, lp = x[steps], lp[steps]
        x, lp = x.reshape(-1, self.chain.shape[2]), lp.reshape(-1)
        if n is not None and len(x) > n:
            idx = np.unique(np.linspace(0, len(x) - 1, int(n)).round().astype(int))
            x, lp = x[idx], lp[idx]
        return x, lp


def default_walkers(dim: int) -> int:
    """``max(32, 4 D)`` rounded up to an even number."""
    w = max(32, 4 * int(dim))
    return w + (w % 2)


def _backend(path: str | os.PathLike | None, walkers: int, dim: int) -> tuple[emcee.backends.Backend, bool]:
    import emcee

    if path is None:
        be = emcee.backends.Backend()
        be.reset(walkers, dim)
        return be, False
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    be = emcee.backends.HDFBackend(str(p))
    try:
        resume = be.initialized and be.iteration > 0
        if resume and tuple(be.shape) != (walkers, dim):
            raise InputError(
                f"{p}: the backend holds {be.shape[0]} walkers x {be.shape[1]} parameters, this run has "
                f"{walkers} x {dim}; use another file or delete it"
            )
    except (OSError, KeyError) as exc:
        raise InputError(
            f"{p}: the chain file cannot be read ({exc}); it was probably cut short while being written: "
            f"delete it to start over"
        ) from exc
    if not resume:
        be.reset(walkers, dim)
    return be, resume


@dataclass(frozen=True)
class Adaptation:
    """The burn-in that fits the production proposal, discarded from the kept chain (module docstring).

    Attributes
    ----------
    fitted_moves : callable
        ``(mean (D,), covariance (D, D)) -> [(Move, weight), ...]``: the
        moves of the rounds and of the production chain, built on a fit.
    start : tuple of (ndarray (D,), ndarray (D, D))
        The fit before any draw (the MAP and Laplace covariance).
    pilot_moves : list of (Move, float), optional
        Moves of the pilot (needed when ``pilot_steps > 0``).
    pilot_steps : int
        Steps of the pilot; its second half gives the first fit.
    rounds, round_steps : int
        Refits, each on the draws of ``round_steps`` with the latest fit.
    """

    fitted_moves: Callable
    start: tuple
    pilot_moves: list | None = None
    pilot_steps: int = 0
    rounds: int = 0
    round_steps: int = 0

    def __post_init__(self) -> None:
        if self.pilot_steps < 0 or self.rounds < 0 or self.round_steps < 0:
            raise InputError("the adaptation's `pilot_steps`, `rounds` and `round_steps` must be >= 0")
        if self.pilot_steps and not self.pilot_moves:
            raise InputError("an adaptation with pilot steps needs `pilot_moves`")
        if self.pilot_steps == 1:
            raise InputError("an adaptation needs at least 2 pilot steps (its second half is fitted), or none")
        if self.rounds and self.round_steps < 1:
            raise InputError("adaptation rounds need `round_steps` >= 1")

    @property
    def steps(self) -> int:
        """Steps before the kept chain: ``pilot_steps + rounds x round_steps``."""
        return int(self.pilot_steps + self.rounds * self.round_steps)


def fit_moments(draws: npt.ArrayLike, fallback: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and positive-definite covariance (D, D) of draws (..., D) for a proposal; else ``fallback``.

    The covariance's correlation matrix gets an eigenvalue floor of
    ``1e-10`` of its largest (numerically singular directions stay
    proposable); draws that are not finite, too few (fewer than ``2 D``) or
    that did not move in some parameter (zero variance) give ``fallback``,
    a (mean, covariance) pair.
    """
    x = np.asarray(draws, dtype=np.float64)
    D = x.shape[-1]
    x = x.reshape(-1, D)
    x = x[np.all(np.isfinite(x), axis=1)]
    if len(x) < 2 * D:
        return fallback
    mean = x.mean(axis=0)
    C = np.atleast_2d(np.cov(x.T))
    d = np.sqrt(np.diag(C))
    if not (np.all(np.isfinite(C)) and np.all(d > 0)):
        return fallback
    ev, V = np.linalg.eigh(C / np.outer(d, d))
    ev = np.maximum(ev, 1e-10 * ev.max())
    C = (d[:, None] * (V * ev) @ V.T) * d[None, :]
    return mean, 0.5 * (C + C.T)


def run_ensemble(
    log_prob: Callable[[np.ndarray], np.ndarray],
    initial: npt.ArrayLike,
    *,
    moves: list | None = None,
    seed: int = 0,
    backend: str | os.PathLike | None = None,
    max_steps: int = 4000,
    max_seconds: float | None = None,
    check_every: int = 100,
    autocorr_factor: float = 50.0,
    autocorr_rtol: float = 0.01,
    min_ess: float = 0.0,
    adaptation: Adaptation | None = None,
    names: Sequence[str] | None = None,
    progress: bool = False,
    blas_threads: int = 1,
) -> ChainResult:
    """Run emcee's ensemble sampler, after an optional adaptation, until the stopping rule or the budget.

    Parameters
    ----------
    log_prob : callable
        Vectorised log-density ``(W, D) -> (W,)``.
    initial : ndarray of shape (W, D)
        Starting walkers (ignored when the backend resumes a chain).
    moves : list of (Move, float), optional
        emcee's move schedule (the stretch move when absent); not with ``adaptation``,
        whose ``fitted_moves`` make the schedule.
    seed : int
        Seed of emcee's random state (the moves' draws).
    backend : path, optional
        HDF5 file: the chain is stored there step by step (the adaptation's
        steps first), and a file that already holds steps of the same shape is continued.
    max_steps : int
        Budget in steps per walker of the kept chain (after the adaptation), the resumed ones included.
    max_seconds : float, optional
        Budget in seconds of this call (checked after the adaptation, which always runs to its end).
    check_every : int
        Steps between autocorrelation checks.
    autocorr_factor, autocorr_rtol, min_ess : float
        The stopping rule (:func:`~probscap.core.inference.diagnostics.converged`).
    adaptation : Adaptation, optional
        Fit the proposal first (module docstring).
    names : sequence of str, optional
        Parameter names for the diagnostics.
    progress : bool
        One line per check on stderr.
    blas_threads : int
        BLAS threads while sampling (threadpoolctl; 0 leaves the setting
        alone): the walkers' matrices are small, and more threads mostly
        wait on each other.

    Returns
    -------
    ChainResult
        The kept chain (after the adaptation) and its diagnostics.
    """
    from probscap._util.threads import blas_threads as limit_blas

    if adaptation is not None and moves is not None:
        raise InputError("give either `moves` or an `adaptation` (whose fitted moves make the schedule), not both")
    with limit_blas(blas_threads):
        return _run_ensemble(
            log_prob,
            initial,
            moves=moves,
            seed=seed,
            backend=backend,
            max_steps=max_steps,
            max_seconds=max_seconds,
            check_every=check_every,
            autocorr_factor=autocorr_factor,
            autocorr_rtol=autocorr_rtol,
            min_ess=min_ess,
            adaptation=adaptation,
            names=names,
            progress=progress,
        )


def _advance(
    log_prob: Callable[[np.ndarray], np.ndarray],
    backend: emcee.backends.Backend,
    moves: list | None,
    state: emcee.State,
    steps: int,
    check: bool,
) -> emcee.State:
    """``steps`` steps of ``moves`` from ``state`` (an emcee State carrying the random state), saved to ``backend``."""
    import emcee

    W, D = backend.shape
    sampler = emcee.EnsembleSampler(W, D, log_prob, moves=moves, backend=backend, vectorize=True)
    return sampler.run_mcmc(state, steps, progress=False, skip_initial_state_check=not check)


def _run_ensemble(
    log_prob: Callable[[np.ndarray], np.ndarray],
    initial: npt.ArrayLike,
    *,
    moves: list | None,
    seed: int,
    backend: str | os.PathLike | None,
    max_steps: int,
    max_seconds: float | None,
    check_every: int,
    autocorr_factor: float,
    autocorr_rtol: float,
    min_ess: float,
    adaptation: Adaptation | None,
    names: Sequence[str] | None,
    progress: bool,
) -> ChainResult:
    import sys

    import emcee

    x0 = np.asarray(initial, dtype=np.float64)
    if x0.ndim != 2:
        raise InputError(f"parameter `initial` must have shape (walkers, parameters), got {x0.shape}")
    W, D = x0.shape
    if W < 2 * D or W % 2:
        raise InputError(
            f"emcee needs an even number of walkers, at least twice the {D} parameters; got {W} (use "
            f"{default_walkers(D)})"
        )
    if max_steps < 1 or check_every < 1:
        raise InputError("parameters `max_steps` and `check_every` must be >= 1")
    names = tuple(names) if names is not None else tuple(f"p{i}" for i in range(D))
    be, resume = _backend(backend, W, D)
    if resume:
        state = be.get_last_sample()
        start = int(be.iteration)
    else:
        state = emcee.State(x0, random_state=np.random.RandomState(int(seed) % 2**32).get_state())
        start = 0
    t0 = time.perf_counter()
    it = start
    # ---- the adaptation: its steps come first in the backend; every fit is recomputed from them on resume
    B = adaptation.steps if adaptation is not None else 0
    phases = []
    if adaptation is not None:
        fit = adaptation.start
        P = adaptation.pilot_steps
        if P:
            if it < P:
                state = _advance(log_prob, be, adaptation.pilot_moves, state, P - it, check=it == 0)
                it = P
            phases.append({"phase": "pilot", "steps": P, "acceptance": _moved_fraction(be.get_chain(), 0, P)})
            fit = fit_moments(be.get_chain()[P // 2 : P], fit)
        for r in range(adaptation.rounds):
            lo, hi = P + r * adaptation.round_steps, P + (r + 1) * adaptation.round_steps
            if it < hi:
                state = _advance(log_prob, be, adaptation.fitted_moves(*fit), state, hi - it, check=it == 0)
                it = hi
            phases.append(
                {"phase": f"round {r + 1}", "steps": hi - lo, "acceptance": _moved_fraction(be.get_chain(), lo, hi)}
            )
            fit = fit_moments(be.get_chain()[lo:hi], fit)
        if progress and start < B:
            acc = ", ".join(f"{p['phase']} {p['acceptance']:.2f}" for p in phases)
            print(
                f"[sample] adaptation: {B} steps (acceptance {acc}); the proposal is fitted and frozen",
                file=sys.stderr,
                flush=True,
            )
        moves = adaptation.fitted_moves(*fit)
    # ---- the kept chain
    history: list[dict] = []
    tau_prev = None
    done_prod = it - B
    if resume and done_prod >= check_every:
        last_check = (done_prod // check_every) * check_every
        tau_prev = autocorrelation_time(be.get_chain()[B : B + last_check])
    stopped_by, reason = "max_steps", f"reached the budget of {max_steps} steps"
    sampler_moves = moves
    while it - B < max_steps:
        n = min(check_every - (it - B) % check_every, max_steps - (it - B))
        state = _advance(log_prob, be, sampler_moves, state, n, check=it == 0)
        it = int(be.iteration)
        if (it - B) % check_every == 0:
            chain = be.get_chain()[B:]
            tau = autocorrelation_time(chain)
            burn, _ = burn_in_and_thin(tau, len(chain))
            ess = effective_sample_size(chain[burn:], tau)
            ok, reason = converged(
                it - B, tau, tau_prev, factor=autocorr_factor, rtol=autocorr_rtol, ess=ess, min_ess=min_ess
            )
            history.append(
                {
                    "steps": it - B,
                    "tau_max": float(np.nanmax(tau)),
                    "tau_min": float(np.nanmin(tau)),
                    "ess_min": float(np.min(ess)),
                }
            )
            if progress:
                print(
                    f"[sample] {it - B} steps, acceptance {_moved_fraction(be.get_chain(), B, it):.2f}, "
                    f"max τ {np.nanmax(tau):.1f}, min ESS {np.min(ess):.0f}: {reason}",
                    file=sys.stderr,
                    flush=True,
                )
            tau_prev = tau
            if ok:
                stopped_by = "converged"
                break
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds and it - B < max_steps:
            stopped_by = "max_seconds"
            reason = f"reached the budget of {max_seconds:g} s after {it - B} steps ({reason})"
            break
    if stopped_by == "max_steps":
        reason = f"reached the budget of {max_steps} steps ({reason})"
    chain = be.get_chain()[B:]
    lp = be.get_log_prob()[B:]
    tau = autocorrelation_time(chain)
    burn, thin = burn_in_and_thin(tau, len(chain))
    ess = effective_sample_size(chain[burn:], tau)
    if B == 0:
        acceptance = be.accepted / max(len(chain), 1)
    else:
        acceptance = _moved_fraction(be.get_chain(), B, B + len(chain), per_walker=True)
    diag = ChainDiagnostics(
        len(chain),
        W,
        names,
        acceptance,
        tau,
        ess,
        stopped_by,
        reason,
        burn,
        thin,
        time.perf_counter() - t0,
        max(start - B, 0),
        history,
        B,
        phases,
    )
    return ChainResult(chain, lp, diag)


def _moved_fraction(chain: np.ndarray, lo: int, hi: int, *, per_walker: bool = False) -> float | np.ndarray:
    """Acceptance of steps ``lo .. hi - 1`` read off the chain (T, W, D): the fraction of steps that moved each walker.

    A proposal from a continuous distribution that is accepted moves the
    walker (with probability one), a rejected one leaves it where it was.
    Step 0 has no stored predecessor and is left out.
    """
    lo = max(int(lo), 1)
    if hi <= lo:
        return np.full(chain.shape[1], np.nan) if per_walker else float("nan")
    moved = np.any(chain[lo:hi] != chain[lo - 1 : hi - 1], axis=2).mean(axis=0)
    return moved if per_walker else float(moved.mean())


# ---------------------------------------------------------------------- the posterior of a model and its terms
@dataclass
class SamplingResult:
    """What :func:`sample_posterior` found.

    Attributes
    ----------
    samples : PosteriorSamples
    chain : ChainResult
    map : MapResult
        The last round's MAP (``None`` when resumed from a backend's setup).
    map_theta : ndarray of shape (D,)
    laplace_covariance : ndarray of shape (D, D)
    log_posterior : LogPosterior
    base_pose : ndarray of shape (4, 4)
        The world-frame move from the starting base (the model at the given
        ``pose``) to the sampler's base (the MAP's pose); the samples' poses
        act on that base.
    timings : dict of str to float, s
    settings : InferenceSettings
    """

    samples: PosteriorSamples
    chain: ChainResult
    map: MapResult | None
    map_theta: np.ndarray
    laplace_covariance: np.ndarray
    log_posterior: LogPosterior
    base_pose: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    settings: InferenceSettings | None = None

    @property
    def parameterization(self) -> Parameterization:
        return self.samples.parameterization

    def report(self) -> dict:
        """A JSON-able summary: diagnostics, MAP, timings, terms and the std map's range."""
        std = self.samples.vertex_std()
        p = self.parameterization
        lap_sd = np.sqrt(np.diag(self.laplace_covariance))
        return {
            "parameters": list(p.names),
            "k": p.k,
            "rest": p.rest.mode,
            "pose": "sampled" if p.sample_pose else "fixed",
            "samples": len(self.samples),
            "chain": self.chain.diagnostics.to_dict(),
            "map": None if self.map is None else self.map.to_dict(),
            "laplace_sd": {n: float(s) for n, s in zip(p.names, lap_sd)},
            "posterior_sd": {n: float(s) for n, s in zip(p.names, self.samples.theta.std(axis=0, ddof=1))},
            "terms": [t.summary() for t in self.log_posterior.terms],
            "posterior_std_mm": {
                "mean": float(std.mean()),
                "median": float(np.median(std)),
                "max": float(std.max()),
                "min": float(std.min()),
            },
            "timings_s": dict(self.timings),
        }


def _fingerprint(
    model: LowRankGP, pose: np.ndarray, coefficients: np.ndarray, terms: Sequence[Term], settings: InferenceSettings
) -> str:
    from probscap.params import to_mapping

    h = hashlib.sha256()
    for a in (model.mean, model.basis, model.eigenvalues, pose, coefficients):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    for t in terms:
        h.update(t.name.encode())
        for attr in ("targets", "pixels", "covariance"):
            if hasattr(t, attr):
                h.update(np.ascontiguousarray(getattr(t, attr), dtype=np.float64).tobytes())
        if hasattr(t, "view"):
            h.update(np.ascontiguousarray(t.view.P).tobytes())
        if getattr(t, "contours", None) is not None:
            for poly in t.contours.polylines:
                h.update(np.ascontiguousarray(poly).tobytes())
        h.update(repr({k: v for k, v in vars(t).items() if isinstance(v, (int, float, str))}).encode())
    budget = {
        "max_steps",
        "max_seconds",
        "check_every",
        "autocorr_factor",
        "autocorr_rtol",
        "min_ess",
        "n_samples",
        "backend",
    }
    conf = {k: v for k, v in to_mapping(settings).items() if k not in budget}
    h.update(json.dumps(conf, sort_keys=True).encode())
    return h.hexdigest()


def _save_setup(path: str | os.PathLike, fingerprint: str, setup: dict) -> None:
    import h5py

    with h5py.File(path, "a") as f:
        if _SETUP in f:
            del f[_SETUP]
        g = f.create_group(_SETUP)
        g.attrs["fingerprint"] = fingerprint
        for k, v in setup.items():
            if isinstance(v, (list, tuple)):
                for i, a in enumerate(v):
                    g.create_dataset(f"{k}_{i}", data=np.asarray(a))
                g.attrs[f"{k}_count"] = len(v)
            elif isinstance(v, str):
                g.attrs[k] = v
            else:
                g.create_dataset(k, data=np.asarray(v))


def _load_setup(path: str | os.PathLike, fingerprint: str) -> dict | None:
    import h5py

    p = Path(path)
    if not p.exists():
        return None
    try:
        with h5py.File(p, "r") as f:
            if _SETUP not in f:
                return None
            g = f[_SETUP]
            if g.attrs.get("fingerprint") != fingerprint:
                raise InputError(
                    f"{p}: the chain file holds a run of other inputs (model, images, terms or [inference] settings); "
                    "delete it or choose another backend file"
                )
            out: dict = {}
            listed = set()
            for k, v in g.attrs.items():
                if k.endswith("_count"):
                    name = k[: -len("_count")]
                    keys = [f"{name}_{i}" for i in range(int(v))]
                    out[name] = [g[key][()] for key in keys]
                    listed.update(keys)
                elif k != "fingerprint":
                    out[k] = v
            for k, ds in g.items():
                if k not in listed:
                    out[k] = ds[()]
            return out
    except OSError as exc:
        raise InputError(f"{p}: the chain file cannot be read ({exc}); delete it to start over") from exc


def _lead_scales(param: Parameterization, factor: np.ndarray) -> np.ndarray:
    """A step per parameter for the MAP search and the Hessian: the reference Gaussian's SDs, within [1e-3, 1] x
    typical."""
    sd = np.sqrt(np.einsum("ij,ij->i", factor, factor))[: param.dim]
    typical = param.typical_scales()
    return np.clip(sd, 1e-3 * typical, typical)


def sampler_adaptation(settings: InferenceSettings, theta_map: npt.ArrayLike, covariance: npt.ArrayLike) -> Adaptation:
    """The :class:`Adaptation` of ``[inference]`` settings, started from the MAP (D,) and Laplace covariance (D, D)."""
    from probscap.core.inference.moves import make_moves

    s = settings
    laplace = (np.asarray(theta_map, dtype=np.float64), np.asarray(covariance, dtype=np.float64))

    def fitted_moves(mean: np.ndarray, cov: np.ndarray) -> list:
        return make_moves(s.moves, laplace=laplace, fitted=(mean, cov), df=s.laplace_df, heavy=s.fitted_heavy)

    pilot = make_moves(s.pilot_moves, laplace=laplace, df=s.laplace_df, heavy=s.fitted_heavy) if s.pilot_steps else None
    return Adaptation(fitted_moves, laplace, pilot, int(s.pilot_steps), int(s.adapt_rounds), int(s.adapt_steps))


def sample_posterior(
    model: LowRankGP,
    terms: Sequence[Term],
    *,
    pose: npt.ArrayLike | None = None,
    coefficients: npt.ArrayLike | None = None,
    settings: InferenceSettings | Mapping | None = None,
    progress: bool = False,
) -> SamplingResult:
    """Sample the posterior of pose and shape of ``model`` under likelihood ``terms``.

    Parameters
    ----------
    model : LowRankGP
        The shape prior (in any frame; ``pose`` moves it into the world).
    terms : sequence of Term
        Likelihood terms in the world frame (not yet derived at a shape).
    pose : ndarray of shape (4, 4), optional
        Model frame -> world, the starting pose (identity when absent).
    coefficients : ndarray of shape (r,), optional
        Starting shape (the mean when absent), e.g. the analytic posterior mean's.
    settings : InferenceSettings or mapping, optional
        The ``[inference]`` table (defaults when absent).
    progress : bool
        One line per round and per check on stderr.

    Returns
    -------
    SamplingResult
    """
    from probscap._util.threads import blas_threads
    from probscap.core.inference.settings import InferenceSettings
    from probscap.params import build

    s = (
        settings
        if isinstance(settings, InferenceSettings)
        else build(InferenceSettings, settings or {}, where="inference")
    )
    with blas_threads(s.blas_threads):
        return _sample_posterior(model, terms, pose, coefficients, s, progress)


def _sample_posterior(
    model: LowRankGP,
    terms: Sequence[Term],
    pose: npt.ArrayLike | None,
    coefficients: npt.ArrayLike | None,
    s: InferenceSettings,
    progress: bool,
) -> SamplingResult:
    import sys

    from probscap.core.inference.map import find_map, laplace_covariance
    from probscap.core.inference.parameters import Parameterization, RestConditional
    from probscap.core.inference.posterior import LogPosterior, linearized_reference
    from probscap.core.inference.samples import PosteriorSamples
    from probscap.core.mesh import Mesh

    timings: dict[str, float] = {}
    T_in = np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4)
    alpha = (
        np.zeros(model.rank) if coefficients is None else np.asarray(coefficients, dtype=np.float64).reshape(model.rank)
    )
    terms = list(terms)
    if not terms:
        raise InputError("no likelihood term: give landmarks (2D or 3D) or contours to the sampler")
    base = model if np.array_equal(T_in, np.eye(4)) else model.transformed(T_in)
    k = min(int(s.k), model.rank)
    common = dict(
        k=k,
        sample_pose=s.pose == "sampled",
        scale=s.scale,
        rotation_sd=np.deg2rad(s.rotation_sd_deg),
        translation_sd=s.translation_sd_mm,
        log_scale_sd=s.log_scale_sd,
    )
    param = Parameterization(base, **common)
    fp = _fingerprint(model, T_in, alpha, terms, s) if s.backend else None
    setup = _load_setup(s.backend, fp) if s.backend else None
    map_result = None
    t = time.perf_counter()
    if setup is not None:
        T_total = setup["base_pose"]
        acc = (setup["acc_R"], setup["acc_t"], float(setup["acc_log_s"]))
        param = Parameterization(model.transformed(T_total @ T_in), center=setup["center"], _accumulated=acc, **common)
        rest = RestConditional.from_gaussian(setup["reference_mean"], setup["reference_factor"], param.dim, mode=s.rest)
        param = param.with_rest(rest.shifted(setup["rest_origin"]))
        terms = [
            term.restored(ids, float(dens)) for term, ids, dens in zip(terms, setup["term_ids"], setup["term_density"])
        ]
        theta_map, cov = setup["theta_map"], setup["laplace_covariance"]
        lp = LogPosterior(param, terms)
        timings["setup_from_backend"] = time.perf_counter() - t
    else:
        T_total = np.eye(4)
        ref = None
        for round_ in range(int(s.relinearize) + 1):
            mesh = Mesh(param.model.instance_points(alpha), param.model.reference.faces)
            terms = [term.at(mesh) for term in terms]
            ref = linearized_reference(param, terms, alpha)
            param = param.with_rest(RestConditional.from_gaussian(ref[0], ref[1], param.dim, mode=s.rest))
            lp = LogPosterior(param, terms)
            scales = _lead_scales(param, ref[1])
            map_result = find_map(lp, param.theta_for(alpha), scales=scales, max_evaluations=s.map_max_evaluations)
            rest_origin = np.concatenate([map_result.theta[: param.n_pose], np.zeros(param.k)])
            param, theta_map, T = param.rebased(map_result.theta)
            T_total = T @ T_total
            alpha = param.coefficients(theta_map[None])[0]
            if progress:
                print(
                    f"[sample] round {round_ + 1}: MAP log-posterior {map_result.start_log_prob:.1f} -> "
                    f"{map_result.log_prob:.1f} "
                    f"({map_result.evaluations} evaluations, {map_result.message})",
                    file=sys.stderr,
                    flush=True,
                )
        lp = LogPosterior(param, terms)
        timings["map"] = time.perf_counter() - t
        t = time.perf_counter()
        cov = laplace_covariance(lp, theta_map, scales=_lead_scales(param, ref[1]), prior_sd=param.prior_sds())
        timings["laplace"] = time.perf_counter() - t
        if s.backend:
            acc = param.accumulated_pose
            _save_setup(
                s.backend,
                fp,
                {
                    "base_pose": T_total,
                    "acc_R": acc[0],
                    "acc_t": acc[1],
                    "acc_log_s": acc[2],
                    "center": param.center,
                    "reference_mean": ref[0],
                    "reference_factor": ref[1],
                    "rest_origin": rest_origin,
                    "theta_map": theta_map,
                    "laplace_covariance": cov,
                    "term_ids": [term.vertex_ids for term in terms],
                    "term_density": [getattr(term, "density", 1.0) for term in terms],
                },
            )
    D = param.dim
    W = int(s.walkers) or default_walkers(D)
    rng = np.random.default_rng([int(s.seed), 1])
    initial = rng.multivariate_normal(theta_map, cov, size=W, method="cholesky")
    adaptation = sampler_adaptation(s, theta_map, cov)
    t = time.perf_counter()
    chain = run_ensemble(
        lp,
        initial,
        adaptation=adaptation,
        seed=s.seed,
        backend=s.backend,
        max_steps=s.max_steps,
        max_seconds=s.max_seconds,
        check_every=s.check_every,
        autocorr_factor=s.autocorr_factor,
        autocorr_rtol=s.autocorr_rtol,
        min_ess=s.min_ess,
        names=param.names,
        progress=progress,
        blas_threads=0,
    )
    timings["sampling"] = time.perf_counter() - t
    theta_s, lp_s = chain.flat(s.n_samples)
    z = np.random.default_rng([int(s.seed), 2]).standard_normal((len(theta_s), param.rest.n_rest))
    unresolved = float(getattr(model, "unresolved_sd", 0.0))  # a HierarchicalGP's model error no block resolves
    samples = PosteriorSamples(param, theta_s, rest_noise=z, log_prob=lp_s, unresolved_sd=unresolved, seed=s.seed)
    return SamplingResult(samples, chain, map_result, np.asarray(theta_map), np.asarray(cov), lp, T_total, timings, s)
