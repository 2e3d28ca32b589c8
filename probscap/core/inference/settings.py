"""The ``[inference]`` config table: what the posterior sampler samples, how it scores a shape, when it stops.

The config module imports this one, so it loads nothing heavier than numpy.
Every key has its meaning and unit here; docs/inference.md explains them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from probscap.params import Params, option

__all__ = ["InferenceSettings", "TERMS", "MOVES", "EMCEE_MOVES", "LOSSES"]

#: Likelihood terms the sampler knows, in the order they are listed.
TERMS = ("silhouette", "landmarks2d", "landmarks3d")
#: emcee's moves by the name ``moves`` gives them -> their class in :mod:`emcee.moves` (made by
#: :func:`~probscap.core.inference.moves.make_moves`; kept here so the config can check names without importing emcee).
EMCEE_MOVES = {"stretch": "StretchMove", "de": "DEMove", "desnooker": "DESnookerMove", "walk": "WalkMove", "kde": "KDEMove"}
#: Moves that may be named in ``moves``: emcee's own and probscap's ``laplace``.
MOVES = (*EMCEE_MOVES, "laplace")
#: Robust losses of the silhouette term.
LOSSES = ("student_t", "huber", "gaussian")


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _terms(v):
    unknown = [t for t in v if t not in TERMS]
    if unknown:
        return f"unknown term(s) {unknown}; known terms: {', '.join(TERMS)}"
    if len(set(v)) != len(v):
        return "lists a term twice"
    return None if v else f"list at least one term ({', '.join(TERMS)})"


def _weights(v):
    unknown = [t for t in v if t not in TERMS]
    if unknown:
        return f"weights for unknown term(s) {unknown}; known terms: {', '.join(TERMS)}"
    bad = [t for t, w in v.items() if not w > 0]
    return f"weights must be > 0, got {bad[0]} = {v[bad[0]]!r}" if bad else None


def _moves(v):
    unknown = [m for m in v if m not in MOVES]
    if unknown:
        return f"unknown move(s) {unknown}; known moves: {', '.join(MOVES)}"
    if not v or any(not w > 0 for w in v.values()):
        return "give at least one move, each with a weight > 0 (e.g. {stretch = 0.5, laplace = 0.5})"
    return None


@dataclass(frozen=True)
class InferenceSettings(Params):
    """The ``[inference]`` table (``probscap reconstruct --sample``, ``probscap calibrate-uncertainty``)."""

    k: int = option(10, help="leading shape coefficients sampled by emcee; the others follow their Gaussian conditional given those (`rest`)", check=_non_negative)
    pose: Literal["sampled", "fixed"] = option("sampled", help="'sampled': rotation (3, about the model centroid) and translation (3) are parameters; 'fixed': the pose of the reconstruction is kept")
    scale: bool = option(False, help="also sample an isotropic log-scale about the centroid (the model has a size mode already)")
    rest: Literal["conditional", "held"] = option("conditional", help="coefficients beyond `k`: 'conditional' draws them from the Gaussian of the linearised likelihood given the sampled ones; 'held' keeps them at that Gaussian's mean (no variance)")
    relinearize: int = option(1, help="rounds of MAP search -> relinearisation of the terms (rim vertices, the Gaussian of the rest) before sampling", check=_non_negative)
    terms: tuple[str, ...] = option(TERMS, help=f"likelihood terms, each used when its data is there: {', '.join(TERMS)}", check=_terms)
    weights: dict[str, float] = option(default_factory=dict, help="weight (tempering factor) of a term's log-likelihood, e.g. {silhouette = 0.5}; 1 when absent", check=_weights)
    silhouette_sd_px: float | None = option(None, help="SD of the detected contour about the model's projected silhouette, px; default: the error model the contours carry (their detector's measured `error_sd_px`; `probscap plugins` shows each detector's)", check=lambda v: None if v is None or v > 0 else "must be > 0 (px), or absent for the detector's own")
    silhouette_loss: Literal["student_t", "huber", "gaussian"] = option("student_t", help="loss on the signed distance (in SDs) of each projected rim vertex from the detected contour")
    student_df: float = option(5.0, help="degrees of freedom of the Student-t loss", check=_positive)
    huber_threshold: float = option(2.0, help="Huber loss: quadratic below this many SDs, linear beyond", check=_positive)
    silhouette_correlation_px: float | None = option(None, help="contour errors are independent over this arc length, px; denser rim vertices weigh proportionally less; default: the error model the contours carry (their detector's measured `error_correlation_px`)", check=lambda v: None if v is None or v >= 0 else "must be >= 0 (px), or absent for the detector's own")
    landmark_sd_px: float = option(1.0, help="SD of each 2D landmark's u and v, px", check=_positive)
    landmark3d_sd_mm: float = option(1.0, help="SD of each coordinate of a 3D landmark, mm", check=_positive)
    rotation_sd_deg: float = option(5.0, help="prior SD of each rotation-vector component about the starting pose, degrees", check=_positive)
    translation_sd_mm: float = option(10.0, help="prior SD of each translation component about the starting pose, mm", check=_positive)
    log_scale_sd: float = option(0.05, help="prior SD of the log-scale (with scale = true)", check=_positive)
    walkers: int = option(0, help="emcee walkers (even, >= 2 x parameters); 0: max(32, 4 x parameters)", check=_non_negative)
    max_steps: int = option(4000, help="budget: most steps per walker (a resumed run counts the steps already made)", check=lambda v: None if v >= 1 else "must be >= 1")
    max_seconds: float | None = option(None, help="budget: stop after this many seconds of sampling (absent: no time limit)", check=lambda v: None if v is None or v > 0 else "must be > 0 (or absent)")
    check_every: int = option(100, help="steps between autocorrelation checks", check=lambda v: None if v >= 10 else "must be >= 10")
    autocorr_factor: float = option(50.0, help="converged when the chain is longer than this many integrated autocorrelation times ...", check=_positive)
    autocorr_rtol: float = option(0.01, help="... and every parameter's autocorrelation time changed by less than this fraction since the last check", check=_positive)
    n_samples: int = option(1000, help="posterior samples kept (evenly from the chain after burn-in) for the mean, std, band and maps", check=lambda v: None if v >= 10 else "must be >= 10")
    moves: dict[str, float] = option(default_factory=lambda: {"stretch": 0.4, "de": 0.2, "laplace": 0.4}, help=f"moves and their weights: {', '.join(MOVES)} ('laplace': probscap's independence proposal from the Laplace approximation at the MAP)", check=_moves)
    laplace_df: float = option(5.0, help="degrees of freedom of the multivariate-t proposal of the 'laplace' move", check=_positive)
    map_max_evaluations: int = option(300, help="most gradient evaluations of the MAP search (nlopt L-BFGS) per round", check=lambda v: None if v >= 1 else "must be >= 1")
    blas_threads: int = option(1, help="BLAS threads while sampling (threadpoolctl): the walkers' matrices are small, so more threads mostly wait on each other; 0 leaves the setting alone", check=_non_negative)
    seed: int = option(0, help="seed of the walkers' start, the moves and the rest coefficients", check=_non_negative)
    backend: str | None = option(None, help="HDF5 file of the chain (emcee HDFBackend): a run with the same file and inputs resumes where it stopped")
