"""The ``[inference]`` config table: what the posterior sampler samples, how it scores a shape, when it stops.

The config module imports this one, so it loads nothing heavier than numpy.
Every key has its meaning and unit here; docs/inference.md explains them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from probscap.params import Params, option

__all__ = ["InferenceSettings", "TERMS", "MOVES", "EMCEE_MOVES", "LOSSES"]

#: Likelihood terms the sampler knows, in the order they are listed.
TERMS = ("silhouette", "landmarks2d", "landmarks3d")
#: emcee's moves by the name ``moves`` gives them -> their class in :mod:`emcee.moves` (made by
#: :func:`~probscap.core.inference.moves.make_moves`; kept here so the config can check names without importing emcee).
EMCEE_MOVES = {
    "stretch": "StretchMove",
    "de": "DEMove",
    "desnooker": "DESnookerMove",
    "walk": "WalkMove",
    "kde": "KDEMove",
}
#: Moves that may be named in ``moves`` and ``pilot_moves``: emcee's own and probscap's ``laplace`` and ``fitted``.
MOVES = (*EMCEE_MOVES, "laplace", "fitted")
#: Robust losses of the silhouette term.
LOSSES = ("student_t", "huber", "gaussian")


def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def _terms(v: Sequence[str]) -> str | None:
    unknown = [t for t in v if t not in TERMS]
    if unknown:
        return f"unknown term(s) {unknown}; known terms: {', '.join(TERMS)}"
    if len(set(v)) != len(v):
        return "lists a term twice"
    return None if v else f"list at least one term ({', '.join(TERMS)})"


def _weights(v: Mapping[str, float]) -> str | None:
    unknown = [t for t in v if t not in TERMS]
    if unknown:
        return f"weights for unknown term(s) {unknown}; known terms: {', '.join(TERMS)}"
    bad = [t for t, w in v.items() if not w > 0]
    return f"weights must be > 0, got {bad[0]} = {v[bad[0]]!r}" if bad else None


def _moves(v: Mapping[str, float]) -> str | None:
    unknown = [m for m in v if m not in MOVES]
    if unknown:
        return f"unknown move(s) {unknown}; known moves: {', '.join(MOVES)}"
    if not v or any(not w > 0 for w in v.values()):
        return "give at least one move, each with a weight > 0 (e.g. {stretch = 0.5, laplace = 0.5})"
    return None


@dataclass(frozen=True)
class InferenceSettings(Params):
    """The ``[inference]`` table (``probscap reconstruct --sample``, ``probscap calibrate-uncertainty``)."""

    k: int = option(
        10,
        help="leading shape coefficients sampled by emcee; the others follow their Gaussian "
        "conditional given those (`rest`)",
        check=_non_negative,
    )
    pose: Literal["sampled", "fixed"] = option(
        "sampled",
        help="'sampled': rotation (3, about the model centroid) and "
        "translation (3) are parameters; 'fixed': the pose of the reconstruction is kept",
    )
    scale: bool = option(
        False, help="also sample an isotropic log-scale about the centroid (the model has a size mode already)"
    )
    rest: Literal["conditional", "held"] = option(
        "conditional",
        help="coefficients beyond `k`: 'conditional' draws "
        "them from the Gaussian of the linearised likelihood given the sampled ones; 'held' keeps them at that "
        "Gaussian's mean (no variance)",
    )
    relinearize: int = option(
        1,
        help="rounds of MAP search -> relinearisation of the terms (rim vertices, the "
        "Gaussian of the rest) before sampling",
        check=_non_negative,
    )
    terms: tuple[str, ...] = option(
        TERMS, help=f"likelihood terms, each used when its data is there: {', '.join(TERMS)}", check=_terms
    )
    weights: dict[str, float] = option(
        default_factory=dict,
        help="weight (tempering factor) of a term's log-likelihood, e.g. {silhouette = 0.5}; 1 when absent",
        check=_weights,
    )
    silhouette_sd_mm: float | None = option(
        None,
        check=lambda v: None if v is None or v > 0 else "must be > 0 (mm), or absent for the detector's own",
        help="SD of the detected contour about the model's projected silhouette, mm at the object (converted per view "
        "by its pixel size at the isocentre: a given SD says how well the model can meet the bone's outline); "
        "default: the error model the contours carry, in the detector's pixels (its measured `error_sd_px`, "
        "sub-pixel edge localisation; `probscap plugins` shows each detector's)",
    )
    silhouette_loss: Literal["student_t", "huber", "gaussian"] = option(
        "student_t", help="loss on the signed distance (in SDs) of each projected rim vertex from the detected contour"
    )
    student_df: float = option(5.0, help="degrees of freedom of the Student-t loss", check=_positive)
    huber_threshold: float = option(
        2.0, help="Huber loss: quadratic below this many SDs, linear beyond", check=_positive
    )
    silhouette_correlation_mm: float | None = option(
        None,
        check=lambda v: None if v is None or v >= 0 else "must be >= 0 (mm), or absent for the detector's own",
        help="contour errors are independent over this arc length, mm at the object; denser rim vertices weigh "
        "proportionally less; default: the error model the contours carry (their detector's measured "
        "`error_correlation_px`, in its pixels)",
    )
    landmark_sd_mm: float = option(
        1.0,
        check=_positive,
        help="SD of each 2D landmark's u and v, mm at the object (converted per view by its "
        "pixel size at the isocentre): where a landmark lies on the bone is uncertain "
        "by about a mm, whatever the pixel",
    )
    landmark3d_sd_mm: float = option(1.0, help="SD of each coordinate of a 3D landmark, mm", check=_positive)
    rotation_sd_deg: float = option(
        5.0, help="prior SD of each rotation-vector component about the starting pose, degrees", check=_positive
    )
    translation_sd_mm: float = option(
        10.0, help="prior SD of each translation component about the starting pose, mm", check=_positive
    )
    log_scale_sd: float = option(0.05, help="prior SD of the log-scale (with scale = true)", check=_positive)
    walkers: int = option(
        0, help="emcee walkers (even, >= 2 x parameters); 0: max(32, 4 x parameters)", check=_non_negative
    )
    pilot_steps: int = option(
        100,
        check=lambda v: None if v == 0 or v >= 2 else "must be 0 or >= 2",
        help="adaptation: steps of `pilot_moves` from the Laplace approximation; their second half gives the first fit "
        "of the 'fitted' proposal (0: none, the first fit is the Laplace approximation)",
    )
    pilot_moves: dict[str, float] = option(
        default_factory=lambda: {"stretch": 0.4, "de": 0.2, "laplace": 0.4},
        check=_moves,
        help=f"moves and weights of the pilot ({', '.join(MOVES)})",
    )
    adapt_rounds: int = option(
        2,
        check=_non_negative,
        help="adaptation: rounds of `adapt_steps` with `moves` on the latest fit, each refitted to its own draws",
    )
    adapt_steps: int = option(
        50, help="adaptation: steps per round", check=lambda v: None if v >= 1 else "must be >= 1"
    )
    max_steps: int = option(
        4000,
        check=lambda v: None if v >= 1 else "must be >= 1",
        help="budget: most steps per walker of the kept chain, after the adaptation (a resumed run counts the steps "
        "already made)",
    )
    max_seconds: float | None = option(
        None,
        check=lambda v: None if v is None or v > 0 else "must be > 0 (or absent)",
        help="budget: stop after this many seconds of sampling, checked after the adaptation (absent: no time limit)",
    )
    check_every: int = option(
        50, help="steps between autocorrelation checks", check=lambda v: None if v >= 10 else "must be >= 10"
    )
    autocorr_factor: float = option(
        50.0,
        check=_positive,
        help="converged when the chain is longer than this many integrated autocorrelation times ...",
    )
    autocorr_rtol: float = option(
        0.05,
        check=_positive,
        help="... every parameter's autocorrelation time changed by less than this fraction since the last check ...",
    )
    min_ess: float = option(
        2000.0,
        check=_non_negative,
        help="... and every parameter's effective sample size reaches this (0: no target); 2 x n_samples makes the "
        "kept samples nearly independent",
    )
    n_samples: int = option(
        1000,
        help="posterior samples kept (evenly from the chain after burn-in) for the mean, std, band and maps",
        check=lambda v: None if v >= 10 else "must be >= 10",
    )
    moves: dict[str, float] = option(
        default_factory=lambda: {"fitted": 1.0},
        check=_moves,
        help=f"moves and weights of the adaptation's rounds and the kept chain: {', '.join(MOVES)} ('laplace': an "
        "independence proposal from the Laplace approximation at the MAP; 'fitted': one from the adaptation's "
        "fit, a Gaussian with a `fitted_heavy` share of multivariate t)",
    )
    laplace_df: float = option(
        5.0,
        check=_positive,
        help="degrees of freedom of the multivariate-t proposal of the 'laplace' move and of the 'fitted' move's "
        "t share",
    )
    fitted_heavy: float = option(
        0.1,
        check=lambda v: None if 0 < v <= 1 else "must lie in (0, 1]",
        help="share of the 'fitted' move's proposals drawn from the multivariate t instead of the Gaussian (bounds "
        "the importance ratio in the tails)",
    )
    map_max_evaluations: int = option(
        300,
        help="most gradient evaluations of the MAP search (nlopt L-BFGS) per round",
        check=lambda v: None if v >= 1 else "must be >= 1",
    )
    blas_threads: int = option(
        1,
        help="BLAS threads while sampling (threadpoolctl): the walkers' matrices are small, "
        "so more threads mostly wait on each other; 0 leaves the setting alone",
        check=_non_negative,
    )
    seed: int = option(0, help="seed of the walkers' start, the moves and the rest coefficients", check=_non_negative)
    backend: str | None = option(
        None,
        help="HDF5 file of the chain (emcee HDFBackend): a run with the same file and inputs resumes where it stopped",
    )
