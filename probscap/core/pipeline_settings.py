"""The ``[reconstruct]`` config table: how the pipeline iterates, estimates the pose and judges its result.

The config module imports this one, so it loads nothing heavier than numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from probscap.params import Params, option

__all__ = ["ReconstructSettings"]


def _positive(v):
    return None if v > 0 else "must be > 0"


@dataclass(frozen=True)
class ReconstructSettings(Params):
    """The ``[reconstruct]`` table."""

    max_iterations: int = option(20, help="most rounds of observe -> condition -> pose update (a correspondence that does not depend on the model needs one, plus pose updates)", check=lambda v: None if v >= 1 else "must be >= 1")
    tolerance_mm: float = option(0.1, help="stop when the RMS change of the posterior mean between rounds falls below this, mm", check=_positive)
    pose: Literal["fixed", "rigid", "similarity"] = option("rigid", help="pose re-estimated every round, jointly with the shape (a Gauss-Newton step of the MAP pose): 'rigid', 'similarity' (with scale) or 'fixed' (the initial pose only)")
    hyperparameters: Literal["evidence", "fixed"] = option(
        "evidence", help="a model with amplitude hyperparameters (the default scapula model's shape, regions and "
        "model-error blocks): 'evidence' refits them every round to the evidence of that round's observations; "
        "'fixed' keeps the model's")
    max_noise_scale: float = option(
        5.0, help="largest factor by which the evidence may inflate the observations' noise SDs of a view (its "
        "silhouette misfit) with hyperparameters = 'evidence'; a fit that needs it is flagged unreliable",
        check=lambda v: None if v >= 1 else "must be >= 1")
    initial_pose: Literal["auto", "landmarks", "silhouettes", "identity"] = option("auto", help="initial alignment of the model: from triangulated landmarks, from the silhouettes' centroids (and areas with pose = 'similarity'), or none; 'auto': landmarks when at least 3 are given, else silhouettes")
    max_silhouette_px: float = option(1.5, help="a result whose projected silhouette lies farther than this from the detected contour (mean distance both ways, px) in any view is flagged unreliable", check=_positive)
    max_residual_sd: float = option(4.0, help="a result whose median noise-whitened observation residual exceeds this is flagged unreliable (the observations and the model disagree)", check=_positive)
    min_shape_probability: float = option(1e-6, help="a result whose shape coefficients are less likely than this under the prior (chi-square tail) is flagged unreliable", check=lambda v: None if 0 <= v < 1 else "must lie in [0, 1)")
    blas_threads: int = option(1, help="BLAS threads while reconstructing (threadpoolctl); its matrices are small, so more threads mostly wait on each other, badly on a busy machine; 0 leaves the setting alone", check=lambda v: None if v >= 0 else "must be >= 0")
    measure_memory: bool = option(True, help="trace the peak memory of the reconstruction (tracemalloc; slows it by a few per cent)")
