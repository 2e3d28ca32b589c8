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

    max_iterations: int = option(
        20,
        help="most rounds of observe -> condition -> pose update (a correspondence that "
        "does not depend on the model needs one, plus pose updates)",
        check=lambda v: None if v >= 1 else "must be >= 1",
    )
    tolerance_mm: float = option(
        0.1, help="stop when the RMS change of the posterior mean between rounds falls below this, mm", check=_positive
    )
    pose: Literal["auto", "fixed", "rigid", "similarity"] = option(
        "auto",
        help="pose re-estimated every round, jointly with the shape (a Gauss-Newton step of the MAP pose): 'rigid', "
        "'similarity' (with scale) or 'fixed' (the initial pose only); 'auto': rigid, or similarity when the start "
        "size (silhouette areas, or Umeyama on the landmarks) lies more than max_size_sd model size SDs from the "
        "mean's",
    )
    initial_pose: Literal["auto", "landmarks", "search", "silhouettes", "identity"] = option(
        "auto",
        help="initial alignment of the model: 'landmarks' (Kabsch, Umeyama with scale, on the triangulated landmarks); "
        "'search': a global search over rotations, translation and scale for the pose whose silhouettes best overlap "
        "the detected ones; 'silhouettes': only the translation (and with pose = 'similarity' the scale) that puts "
        "the mean's silhouette centroids (areas) on the detected ones; 'identity': none; 'auto': landmarks when at "
        "least 3 are given, else search",
    )
    max_size_sd: float = option(
        3.0,
        help="pose = 'auto': a start size more than this many of the model's size SDs from the mean's switches the "
        "rounds to similarity; nearer, the pose stays rigid and the rounds start from the mean at that size",
        check=_positive,
    )
    search_rotations: int = option(
        1500,
        help="pose search: coarse rotation candidates over all of SO(3) (their density within "
        "search_max_rotation_deg); neighbours are about 12 degrees apart at 1500",
        check=lambda v: None if v >= 24 else "must be >= 24",
    )
    search_max_rotation_deg: float = option(
        180.0,
        help="pose search: only rotations within this angle of the model's own orientation, degrees (180: any); "
        "narrow it when the bone's orientation is roughly known",
        check=lambda v: None if 0 < v <= 180 else "must lie in (0, 180]",
    )
    search_mirror: bool = option(
        False,
        help="pose search: also try the model mirrored left-right (a model of one side, a bone of the other); the "
        "report says which was used",
    )
    search_centroid_start: bool = option(
        True,
        help="pose search: when the searched pose lies within 30 degrees of the model's own orientation, also run the "
        "rounds from the silhouettes' centroids at that orientation (initial_pose = 'silhouettes') and keep the "
        "result whose mean fits the detected silhouettes better (mean distance over the views): the search's coarse "
        "IoU can tilt an upright bone a few degrees toward an imperfect mask; twice the rounds",
    )
    search_centroid_race_mm: float = option(
        1.0,
        help="the upright race (search_centroid_start) runs only where the contours' own error SD (their detector's "
        "error model, mm at the object, the largest over the views) is at least this: imperfect masks (a learnt "
        "detector on realistic images, 1.87 px for the shipped U-Net) tilt the coarse IoU search, clean edges "
        "(canny, sobel: 0.5 px) do not, and the race doubles the rounds; 0 races always",
        check=lambda v: None if v >= 0 else "must be >= 0 (mm)",
    )
    search_ambiguity: float = option(
        0.02,
        help="pose search: another optimum (at least 30 degrees away, or mirrored) within this much of the best "
        "(1 - IoU, mean over views) is a close call, settled by 3 rounds from each; the result is flagged unreliable "
        "when both still fit the silhouettes (they cannot tell the two apart)",
        check=lambda v: None if 0 <= v < 1 else "must lie in [0, 1)",
    )
    max_silhouette_mm: float = option(
        1.5,
        check=_positive,
        help="a result whose projected silhouette lies farther than this from the detected contour (mean distance both "
        "ways, mm at the object: each view's pixels times its pixel size at the isocentre) in any view is flagged "
        "unreliable; the part of the misfit the model leaves with exact contours: the limit is this and "
        "max_silhouette_sd of the contours' own error SD added in quadrature",
    )
    max_silhouette_p95_mm: float = option(
        3.0,
        check=_positive,
        help="... and one whose 95th percentile of that distance exceeds this in any view (mm at the object): part of "
        "the silhouette misses the contour, as when the views do not show one bone (binary scenes at 1 mm pixels: "
        "matched pairs stay below 1.2 mm, cluttered below 1.8); added in quadrature to max_silhouette_p95_sd of the "
        "contours' error SD",
    )
    max_silhouette_sd: float = option(
        1.25,
        check=lambda v: None if v >= 0 else "must be >= 0",
        help="the detector's share of the mean silhouette limit, in its contours' error SDs (Contours.error_sd_px, "
        "the detector's measured RMS contour error, times the view's mm per px), added in quadrature to "
        "max_silhouette_mm: at the true shape, the shipped U-Net's contours of 95 % of unseen phantom images "
        "(examples/scene_phantom_check.toml, seed 5) stay within 1.25 SDs (the mean of |N(0, SD²)| is 0.80 SD; "
        "benchmarks/contour_error.py); 0: the mm limit alone",
    )
    max_silhouette_p95_sd: float = option(
        3.5,
        check=lambda v: None if v >= 0 else "must be >= 0",
        help="the same for the 95th percentile limit, added in quadrature to max_silhouette_p95_mm: at the true "
        "shape, 95 % of those images stay within 3.5 SDs (1.96 SD for N(0, SD²)); 0: the mm limit alone",
    )
    pyramid_mm: tuple[float, ...] = option(
        (),
        check=lambda v: None if all(x > 0 for x in v) else "every level must be > 0 mm",
        help="resolution pyramid of the rounds: pixel sizes at the object (mm) of coarser levels, each run until it "
        "converges (the views binned by whole factors, the contours with them) before the rounds at the views' "
        "own pixels; a level not coarser than a view's pixels is skipped; [] (default): full resolution only, "
        "since with every size in mm a round costs about the same at any pixel size (docs/benchmarks.md)",
    )
    hyperparameters: Literal["evidence", "fixed"] = option(
        "evidence",
        help="a model with amplitude hyperparameters (the default scapula model's shape, regions and "
        "model-error blocks): 'evidence' refits them every round to the evidence of that round's observations; "
        "'fixed' keeps the model's",
    )
    max_noise_scale: float = option(
        5.0,
        help="largest factor by which the evidence may inflate the observations' noise SDs of a view (its "
        "silhouette misfit) with hyperparameters = 'evidence'; a fit that needs it is flagged unreliable",
        check=lambda v: None if v >= 1 else "must be >= 1",
    )
    misfit_error: bool = option(
        True,
        help="widen the band where the fitted mean's silhouette misses the detected contour: a model error along the "
        "normal whose variance at each vertex is the excess squared silhouette distance (over misfit_noise_mm²) "
        "around it, Gaussian-weighted over misfit_length_mm (docs/shape_model.md); the mean is not changed",
    )
    misfit_noise_mm: float = option(
        1.0,
        help="misfit_error: the silhouette distance a fit that meets the contour leaves (contour noise, rim "
        "discretisation), mm at the object; only what exceeds it counts as model error",
        check=lambda v: None if v >= 0 else "must be >= 0",
    )
    misfit_length_mm: float = option(
        20.0,
        help="misfit_error: the length scale over which a silhouette misfit widens the band, mm (the default model's "
        "model-error block's)",
        check=_positive,
    )
    unobserved_sd_mm: float = option(
        3.0,
        help="widen the band where the images do not constrain the surface along its normal: a model error along "
        "the normal of SD unobserved_sd_mm x rho^(unobserved_power/2) at each vertex, rho the share of a local error "
        "field's variance along the normal (the model's model_error block, else the prior) that the observations "
        "leave (1: no view observes it; smoothed over unobserved_length_mm); chosen with unobserved_power on the "
        "synthetic out-of-model families (docs/shape_model.md); the mean is not changed; 0: off",
        check=lambda v: None if v >= 0 else "must be >= 0",
    )
    unobserved_length_mm: float = option(
        0.0,
        help="unobserved_sd_mm: the length scale over which the posterior's share of the prior variance is averaged "
        "over the surface, mm (0: each vertex its own)",
        check=lambda v: None if v >= 0 else "must be >= 0",
    )
    unobserved_power: float = option(
        6.0,
        help="unobserved_sd_mm: the power p of rho in the added variance (1: an error field with the prior's "
        "correlations; larger: only what is nearly unobserved)",
        check=lambda v: None if v >= 1 else "must be >= 1",
    )
    max_residual_sd: float = option(
        4.0,
        help="a result whose median noise-whitened observation residual exceeds this "
        "is flagged unreliable (the observations and the model disagree)",
        check=_positive,
    )
    min_shape_probability: float = option(
        1e-6,
        help="a result whose shape coefficients are less likely than this "
        "under the prior (chi-square tail) is flagged unreliable",
        check=lambda v: None if 0 <= v < 1 else "must lie in [0, 1)",
    )
    blas_threads: int = option(
        1,
        help="BLAS threads while reconstructing (threadpoolctl); its matrices are small, so "
        "more threads mostly wait on each other, badly on a busy machine; 0 leaves the setting alone",
        check=lambda v: None if v >= 0 else "must be >= 0",
    )
    unknown_landmarks: Literal["error", "warn"] = option(
        "error",
        help="given landmark ids the model does not have: 'error' names them and the model's ids; 'warn' "
        "drops them with a warning recorded in the report",
    )
    measure_memory: bool = option(
        True, help="trace the peak memory of the reconstruction (tracemalloc; slows it by a few per cent)"
    )
