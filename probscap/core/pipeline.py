"""The reconstruction pipeline: two X-ray images -> contours -> correspondences -> pose and GP posterior.

:func:`fit` runs the whole method on the objects it is handed (a shape
model, a contour detector, a correspondence method, the
``[reconstruct]`` settings); :func:`probscap.workflows.reconstruct.reconstruct`
makes them from a config by name and calls it.

1. every image is checked against its view (shape, calibration) and its
   silhouette found by the detector;
2. the model is placed in the world by an initial pose
   (:func:`probscap.core.geometry.pose.initial_pose`): a rigid (or
   similarity) alignment of its landmarks to the triangulated 2D landmarks
   when at least three are given, else a translation (and, for
   ``pose = "similarity"``, a scale) that puts the centroid (and area) of
   its projected silhouette on the detected one in every view;
3. rounds of: the correspondence observes the current model (the posterior
   so far) -> the pose is re-estimated jointly with the shape
   (:func:`~probscap.core.geometry.pose.pose_step`) -> the prior at the new
   pose is conditioned on the observations in closed form; until the
   posterior mean moves less than ``tolerance_mm``;
4. the result is judged: not converged, a projected silhouette far from the
   detected contour (in every view with a contour, whatever drove the fit),
   observations the posterior cannot meet, a shape the prior finds
   implausible, or hyperparameters the evidence pushed to their limits make
   it *unreliable*, with the reasons in its diagnostics and a
   :class:`~probscap.errors.UnreliableReconstructionWarning`.

The posterior is exact for the observations of the last round (a
:class:`~probscap.core.shape.LowRankGP`, in the world frame), so its
per-vertex standard deviation is the uncertainty map.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from probscap._util.threads import blas_threads
from probscap.core.contours import Contours, check_image
from probscap.core.geometry.pose import (
    StartPose,
    check_pose_information,
    pose_mode,
    pose_step,
    posed_start,
    search_options,
    silhouette_pose,
    start_pose,
)
from probscap.core.geometry.view import View, check_views
from probscap.core.landmarks.image import landmark_pixels
from probscap.core.mesh import Mesh
from probscap.core.observations import Observations
from probscap.core.pipeline_settings import ReconstructSettings
from probscap.errors import (
    InputError,
    NoContourWarning,
    ProbscapError,
    SuspectContourWarning,
    UnknownLandmarkWarning,
    UnreliableReconstructionWarning,
)

if TYPE_CHECKING:
    from probscap.core.shape import LowRankGP

__all__ = [
    "Reconstruction",
    "fit",
    "check_inputs",
    "check_view_names",
    "silhouette_residuals",
    "silhouette_limits",
    "silhouette_verdict",
    "ContourDetectorLike",
    "CorrespondenceLike",
]


class ContourDetectorLike(Protocol):
    """What :func:`fit` asks of a contour detector (a ``probscap.contours`` plugin instance)."""

    name: str

    def detect(self, image: np.ndarray, view: View | None = None) -> Contours: ...


class CorrespondenceLike(Protocol):
    """What :func:`fit` asks of a correspondence method (a ``probscap.correspondence`` plugin instance)."""

    name: str
    iterative: bool
    needs_contours: bool

    def observe(
        self, contours, views, model, *, landmarks2d=None, landmarks3d=None, pose=None, state=None
    ) -> Observations: ...


@dataclass(eq=False)
class Reconstruction:
    """The result of :func:`fit`.

    Attributes
    ----------
    posterior : LowRankGP
        The shape posterior in the world frame (mm).
    prior : LowRankGP
        The prior at the final pose.
    mean_mesh : Mesh
        The posterior mean.
    vertex_std : ndarray of shape (N,), float64, mm
        Posterior standard deviation of each vertex (``√trace`` of its covariance, with the unresolved model error).
    observations : Observations
        What the last round conditioned on.
    contours : dict of str to Contours
        The detected silhouette per view.
    views : dict of str to View
    pose : ndarray of shape (4, 4)
        Model frame -> world (mm).
    diagnostics : dict
        ``converged``, ``iterations``, ``history`` (per round), ``reliable``,
        ``reasons``, ``silhouette_mm`` (per view: mean, rms, p95 mm at the object,
        ``mm_per_px``, the verdict's ``limit_mean`` and ``limit_p95`` mm), ``pyramid``
        (per level: binning factors, rounds), ``shape_probability``,
        ``residual_sd``, ``observations`` (counts), ``contour_method``,
        ``correspondence_method``.
    timings : dict of str to float, s
    peak_memory_bytes : int or None
        Peak traced memory of the call (None when not measured).
    config : dict or None
        The effective configuration as plain tables, when the run was made
        from one (:func:`probscap.workflows.reconstruct.reconstruct` sets it).
    unresolved_sd : float, mm
        The model error along the surface normal that the prior's blocks do
        not resolve (:attr:`HierarchicalGP.unresolved_sd` at the fitted
        amplitudes; 0 for other models): independent at every vertex, not in
        ``posterior`` (whose samples are smooth), in ``vertex_std`` and
        :meth:`vertex_covariance`.
    misfit_sd : ndarray of shape (N,), float64, mm, or None
        The model error the silhouettes show where the mean misses the
        detected contour (:func:`probscap.core.misfit.misfit_sd`; ``[reconstruct]
        misfit_error``), along the normal, independent at every vertex and
        added as ``unresolved_sd`` is; None when not estimated.
    unobserved_sd : ndarray of shape (N,), float64, mm, or None
        The model error where the images do not constrain the surface along
        its normal (:func:`probscap.core.unobserved.unobserved_sd`;
        ``[reconstruct] unobserved_sd_mm``), added as ``unresolved_sd`` is;
        None when off.
    """

    posterior: LowRankGP
    prior: LowRankGP
    mean_mesh: Mesh
    vertex_std: np.ndarray
    observations: Observations
    contours: dict[str, Contours]
    views: dict[str, View]
    pose: np.ndarray
    diagnostics: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    peak_memory_bytes: int | None = None
    config: dict[str, Any] | None = None
    unresolved_sd: float = 0.0
    misfit_sd: np.ndarray | None = None
    unobserved_sd: np.ndarray | None = None

    @property
    def model_error_sd(self) -> np.ndarray:
        """SD (N,) mm along the normal of the model error not in ``posterior``:
        ``√(unresolved_sd² + misfit_sd² + unobserved_sd²)``."""
        var = np.full(self.mean_mesh.n_vertices, float(self.unresolved_sd) ** 2)
        for part in (self.misfit_sd, self.unobserved_sd):
            if part is not None:
                var = var + np.asarray(part, dtype=float) ** 2
        return np.sqrt(var)

    def vertex_covariance(self) -> np.ndarray:
        """Posterior covariance (N, 3, 3) mm² of every vertex: the posterior's plus ``τ_i² n nᵀ``
        (``τ`` = :attr:`model_error_sd`)."""
        cov = self.posterior.vertex_covariance()
        tau = self.model_error_sd
        if np.any(tau > 0):
            n = self.mean_mesh.vertex_normals()
            cov = cov + (tau**2)[:, None, None] * np.einsum("ka,kb->kab", n, n)
        return cov

    @property
    def reliable(self) -> bool:
        return bool(self.diagnostics.get("reliable", False))

    @property
    def converged(self) -> bool:
        return bool(self.diagnostics.get("converged", False))

    def report(self) -> dict[str, Any]:
        """A JSON-able summary: diagnostics, timings, memory, pose and the std map's range."""
        std = self.vertex_std
        return {
            "reliable": self.reliable,
            "converged": self.converged,
            "reasons": list(self.diagnostics.get("reasons", [])),
            "diagnostics": self.diagnostics,
            "pose": self.pose.tolist(),
            "posterior_std_mm": {
                "mean": float(std.mean()),
                "median": float(np.median(std)),
                "max": float(std.max()),
                "min": float(std.min()),
            },
            "unresolved_sd_mm": self.unresolved_sd,
            "model_error_sd_mm": _summary(self.model_error_sd),
            "observations": self.observations.summary(),
            "timings_s": dict(self.timings),
            "peak_memory_mb": None if self.peak_memory_bytes is None else self.peak_memory_bytes / 2**20,
            "views": {name: v.to_dict() for name, v in self.views.items()},
            "config": self.config,
        }


# ---------------------------------------------------------------------- inputs
def check_view_names(names, views) -> dict[str, View]:
    """Views (a name -> View dict) after checking that ``names`` (of images) name every view once and nothing else.

    Raises :class:`InputError` for a name that is not a view, a view without
    a name in ``names``, or fewer than two views.
    """
    views = check_views(views)
    names = list(names)
    unknown = [k for k in names if k not in views]
    if unknown:
        raise InputError(
            f"an image was given for view {unknown[0]!r}, but the views are {', '.join(views) or '(none)'}: "
            "name each image after a view of the views file (--image NAME=FILE)"
        )
    missing = [k for k in views if k not in names]
    if missing:
        raise InputError(
            f"view {missing[0]!r} has no image; supply one (--image {missing[0]}=FILE) or remove the "
            f"view from the views file"
        )
    if len(views) < 2:
        raise InputError(
            f"a reconstruction needs two views (AP and LAT), got {len(views)} ({', '.join(views) or 'none'}); supply "
            f"the second view and its image"
        )
    return views


def check_inputs(images: Mapping, views) -> tuple[dict[str, np.ndarray], dict[str, View]]:
    """Images and views paired by view name (:func:`check_view_names`), each image checked against its view.

    Raises :class:`InputError` for unpaired names or an image whose shape is
    not its view's ``image_shape``.
    """
    if not isinstance(images, Mapping):
        raise InputError("parameter `images` must be a dict of view name -> image (rows, cols)")
    views = check_view_names(images, views)
    out = {name: check_image(images[name], name=f"image of view {name!r}", view=views[name]) for name in views}
    return out, views


def _landmark_inputs(landmarks2d, landmarks3d, views) -> tuple[dict, dict]:
    lm2 = {}
    if landmarks2d:
        if not isinstance(landmarks2d, Mapping):
            raise InputError(
                "parameter `landmarks2d` must map view names to {landmark id: (u, v) px}, got "
                f"{type(landmarks2d).__name__}"
            )
        for vname, lms in landmarks2d.items():
            if not isinstance(lms, Mapping):
                raise InputError(
                    f"parameter `landmarks2d[{vname!r}]` must map landmark ids to (u, v) pixels, "
                    f"e.g. {{'A': (120.0, 88.5)}}, got {type(lms).__name__}"
                )
        every = sorted({k for lms in landmarks2d.values() for k in lms}, key=str)
        lm2 = landmark_pixels(landmarks2d, views, every)
    if landmarks3d is not None and not isinstance(landmarks3d, Mapping):
        raise InputError(
            f"parameter `landmarks3d` must map landmark ids to (x, y, z) mm, got {type(landmarks3d).__name__}"
        )
    lm3 = {}
    for k, v in dict(landmarks3d or {}).items():
        try:
            p = np.asarray(v, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise InputError(f"3D landmark {k!r} must be three coordinates (x, y, z) in mm, got {v!r}") from None
        if not np.all(np.isfinite(p)):
            raise InputError(f"3D landmark {k!r} must be finite, got {v!r}")
        lm3[str(k)] = p
    return lm2, lm3


def _unknown_landmarks(model, landmarks2d, landmarks3d, policy: str) -> tuple[dict, dict, list[str]]:
    """Given landmarks less the ids the model lacks: raise (``policy = 'error'``), or return a warning for them."""
    known = model.landmark_ids
    where: dict = {}
    for vname, lms in (landmarks2d or {}).items():
        for k in lms:
            if str(k) not in known:
                where.setdefault(k, []).append(str(vname))
    for k in landmarks3d or {}:
        if str(k) not in known:
            where.setdefault(k, []).append("3D")
    if not where:
        return landmarks2d, landmarks3d, []
    groups: dict[str, list] = {}
    for k in sorted(where, key=str):
        places = where[k]
        text = "3D" if places == ["3D"] else ("view " if len(places) == 1 else "views ") + ", ".join(places)
        groups.setdefault(text, []).append(k)
    listed = ", ".join(f"{', '.join(repr(k) for k in ids)} ({text})" for text, ids in groups.items())
    one = len(where) == 1
    has = ", ".join(sorted(known)) or "no landmarks"
    what = f"landmark id {listed} is not a landmark" if one else f"landmark ids {listed} are not landmarks"
    head = f"{what} of the model, which has {has}"
    it = "it" if one else "them"
    if policy == "error":
        raise InputError(
            f"{head}: rename {it} to the model's ids or remove {it} (or set [reconstruct] "
            "unknown_landmarks = 'warn' to drop them with a warning in the report)"
        )
    bad = {str(k) for k in where}
    lm2 = {v: {k: p for k, p in lms.items() if k not in bad} for v, lms in (landmarks2d or {}).items()}
    lm3 = {k: p for k, p in (landmarks3d or {}).items() if k not in bad}
    return lm2, lm3, [f"{head}; dropped ([reconstruct] unknown_landmarks = 'warn')"]


# ---------------------------------------------------------------------- diagnostics
def silhouette_residuals(mesh: Mesh, views: dict[str, View], contours: dict[str, Contours]) -> dict:
    """Distances (mm at the object) between the mean's projected silhouette and the detected contour, both ways, per
    view.

    The silhouette is rasterised at pixels of at most 0.5 mm at the object
    (:func:`~probscap.core.geometry.silhouette.supersample_for`: twice the
    resolution of 1 mm pixels), and the distances in each view's pixels are
    multiplied by its pixel size at the isocentre (``mm_per_px``).
    """
    from probscap.core.geometry.silhouette import silhouette_contours, supersample_for

    out = {}
    for name, view in views.items():
        det = contours.get(name)
        if det is None or det.is_empty:
            continue
        mm = view.mm_per_pixel()
        model = silhouette_contours(mesh, view, supersample=supersample_for(view))
        if model.is_empty:
            out[name] = {"rms": float("inf"), "mean": float("inf"), "p95": float("inf"), "mm_per_px": mm}
            continue
        d = np.concatenate([det.distance_to(model.points), model.distance_to(det.points)]) * mm
        out[name] = {
            "rms": float(np.sqrt(np.mean(d**2))),
            "mean": float(d.mean()),
            "p95": float(np.percentile(d, 95)),
            "mm_per_px": mm,
        }
    return out


def silhouette_limits(
    settings: ReconstructSettings, error_sd_px: float | None = None, mm_per_px: float = 1.0
) -> tuple[float, float]:
    """The verdict's limits (mm at the object) on a view's silhouette misfit: its mean and its 95th percentile.

    Each is the model's share (``max_silhouette_mm``, ``max_silhouette_p95_mm``: what a fit leaves with exact
    contours) and the detector's (``max_silhouette_sd`` and ``max_silhouette_p95_sd`` times the contours' error SD
    ``error_sd_px`` times ``mm_per_px``) added in quadrature, as independent errors add; without an error SD, the
    model's share alone.

    Parameters
    ----------
    settings : ReconstructSettings
    error_sd_px : float, optional
        The contours' error SD (:attr:`Contours.error_sd_px`), px of the view.
    mm_per_px : float
        The view's pixel size at the isocentre, mm.

    Returns
    -------
    mean_mm, p95_mm : float
    """
    if error_sd_px is None:
        return settings.max_silhouette_mm, settings.max_silhouette_p95_mm
    e = float(error_sd_px) * float(mm_per_px)
    return (
        float(np.hypot(settings.max_silhouette_mm, settings.max_silhouette_sd * e)),
        float(np.hypot(settings.max_silhouette_p95_mm, settings.max_silhouette_p95_sd * e)),
    )


def silhouette_verdict(
    residuals: Mapping[str, Mapping[str, float]],
    settings: ReconstructSettings,
    error_sd_px: Mapping[str, float] | None = None,
) -> list[str]:
    """Reasons to distrust a fit from its silhouette misfit per view (``mean`` and ``p95`` of the distances, mm at the
    object).

    The mean catches a silhouette that is off all round; the 95th
    percentile catches one that fits on average while a part of it misses
    the contour (mismatched views, a process matched to the wrong edge).
    With ``error_sd_px`` (view -> the contours' error SD, px; the residuals
    then need ``mm_per_px``) the limits grow with the detector's measured
    error (:func:`silhouette_limits`): a fit is flagged when its misfit is
    more than the model and the detector's errors explain.
    """
    reasons = []
    for name, d in residuals.items():
        sd = (error_sd_px or {}).get(name)
        lim, lim95 = silhouette_limits(settings, sd, d["mm_per_px"] if sd is not None else 1.0)
        why = (
            f" with the contours' error SD of {sd:.2g} px: {settings.max_silhouette_sd:g} SD"
            if sd is not None and settings.max_silhouette_sd > 0
            else ""
        )
        why95 = (
            f" with the contours' error SD of {sd:.2g} px: {settings.max_silhouette_p95_sd:g} SD"
            if sd is not None and settings.max_silhouette_p95_sd > 0
            else ""
        )
        if not d["mean"] <= lim:
            reasons.append(
                f"the mean's silhouette in view {name!r} lies {d['mean']:.2f} mm (mean, at the object) from "
                f"the detected contour (limit {lim:.3g} mm{why}), more than the model and the detector's measured "
                "error explain"
            )
        elif not d["p95"] <= lim95:
            reasons.append(
                f"part of the mean's silhouette in view {name!r} misses the detected contour: 95th percentile "
                f"{d['p95']:.2f} mm at the object (limit {lim95:.3g} mm{why95}; mean {d['mean']:.2f} mm): "
                "check that the views show one bone and that its contour was matched all round"
            )
    return reasons


def _shape_probability(prior: LowRankGP, posterior_mean: np.ndarray) -> float:
    """Chi-square tail probability of the squared norm of the prior coefficients of ``posterior_mean``."""
    from scipy.special import chdtrc

    a = prior.coefficients(posterior_mean)
    return float(chdtrc(prior.rank, float(a @ a)))


# ---------------------------------------------------------------------- the pipeline
def fit(
    images: Mapping[str, np.ndarray],
    views,
    model: LowRankGP,
    detector: ContourDetectorLike | None,
    correspondence: CorrespondenceLike,
    settings: ReconstructSettings | None = None,
    *,
    landmarks2d: Mapping | None = None,
    landmarks3d: Mapping | None = None,
    contours: Mapping[str, Contours] | None = None,
    progress: bool = False,
) -> Reconstruction:
    """Reconstruct a bone from calibrated images: the shape posterior, its mean mesh and uncertainty.

    Parameters
    ----------
    images : dict of str to ndarray of shape (rows, cols)
        One grayscale image per view, by view name (any intensity scale).
    views : dict of str to View, or list of View
        The calibrated views (names as the keys of ``images``).
    model : LowRankGP
        The shape prior (model frame).
    detector : contour detector or None
        Finds the silhouette in each image (``detect(image, view) -> Contours``);
        None when ``contours`` are given, or when the correspondence needs
        no contours (landmarks only).
    correspondence : correspondence method
        Turns contours and landmarks into observations of model vertices.
    settings : ReconstructSettings, optional
        Iterations, pose, reliability limits (defaults when None).
    landmarks2d : dict of str to dict of str to ndarray of shape (2,), optional
        View name -> landmark id -> (u, v) px.
    landmarks3d : dict of str to ndarray of shape (3,), optional
        Landmark id -> mm, when known in 3D directly.
    contours : dict of str to Contours, optional
        Contours already detected (the detector is not run then).
    progress : bool
        Print one line per round to stderr.

    Returns
    -------
    Reconstruction
    """
    t_start = time.perf_counter()
    settings = settings if settings is not None else ReconstructSettings()
    if not isinstance(settings, ReconstructSettings):
        raise InputError(f"parameter `settings` must be a ReconstructSettings, got {type(settings).__name__}")
    timings: dict[str, float] = {}
    with blas_threads(settings.blas_threads), _traced_memory(settings.measure_memory) as memory:
        imgs, views = check_inputs(images, views)
        lm2, lm3 = _landmark_inputs(landmarks2d, landmarks3d, views)
        lm2, lm3, notes = _unknown_landmarks(model, lm2, lm3, settings.unknown_landmarks)
        for note in notes:
            warnings.warn(note, UnknownLandmarkWarning, stacklevel=2)

        t = time.perf_counter()
        contour_errors: dict[str, str] = {}
        if contours is not None:
            contours = dict(contours)
        elif detector is not None:
            contours, contour_errors = _detect(detector, imgs, views, required=correspondence.needs_contours)
        elif correspondence.needs_contours:
            raise InputError(
                f"correspondence {correspondence.name!r} needs contours: give a contour detector or the "
                f"contours of every view"
            )
        else:
            contours = {n: Contours.empty(v.image_shape) for n, v in views.items()}
        method = getattr(detector, "name", None) or next((c.method for c in contours.values() if c.method), "given")
        empty = [n for n in views if n not in contours or contours[n].is_empty]
        if empty and (correspondence.needs_contours or not (lm2 or lm3)):
            raise InputError(
                f"no contour of the bone was found in view {empty[0]!r} (contour method {method!r}); "
                "check that image, or choose another [contours] method or its thresholds"
            )
        timings["contours"] = time.perf_counter() - t

        t = time.perf_counter()
        base_model = model
        start = start_pose(model, views, contours, lm2, lm3, settings.initial_pose, search_options(settings))
        search = start.search.to_dict() if start.search is not None else None
        if start.search is not None and start.search.ambiguous and start.search.runner_up_pose is not None:
            start, search["settled"] = _settle(correspondence, model, views, contours, lm2, lm3, start, settings)
            search["ambiguous"] = search["settled"]["ambiguous"]
        begun = _begin(model, start, settings)
        model, T, first, mode = begun
        contours = _check_against_start(contours, model.transformed(T) if first is None else first, views)
        timings["initial_pose"] = time.perf_counter() - t

        levels = _levels(views, contours, lm2, settings.pyramid_mm if correspondence.needs_contours else ())
        rounds = _run_levels(correspondence, begun, levels, lm3, settings, progress=progress, timings=timings)
        centroid = _centroid_candidate(base_model, views, contours, start, settings)
        if centroid is not None:  # the pose search's upright start against the silhouettes' centroids: keep the fit
            other = _begin(base_model, centroid, settings)
            t = time.perf_counter()
            try:
                alt = _run_levels(correspondence, other, levels, lm3, settings, progress=progress, timings={})
            except ProbscapError:
                alt = None
            timings["centroid_start"] = time.perf_counter() - t
            race = _race_result(rounds, alt, model, other[0], views, contours)
            if search is not None:
                search["centroid_start"] = race
            if race["kept"] == "silhouettes":
                start, (model, T, first, mode), rounds = centroid, other, alt
        t = time.perf_counter()
        mean = Mesh(np.asarray(rounds.posterior.mean), model.reference.faces)
        unresolved = float(getattr(rounds.prior, "unresolved_sd", 0.0))
        misfit = None
        if settings.misfit_error and any(not c.is_empty for c in contours.values()):
            from probscap.core.misfit import misfit_sd

            misfit = misfit_sd(
                mean, views, contours, noise_mm=settings.misfit_noise_mm, length_mm=settings.misfit_length_mm
            )
        unobserved = None
        if settings.unobserved_sd_mm > 0:
            unobserved = _unobserved_sd(rounds, mean, settings)
        std = np.sqrt(
            rounds.posterior.vertex_std() ** 2
            + unresolved**2
            + (0.0 if misfit is None else misfit**2)
            + (0.0 if unobserved is None else unobserved**2)
        )
        diag = _diagnose(
            rounds,
            mean,
            views,
            contours,
            settings,
            initial_pose=start.how,
            check_silhouettes=True,
            search=search,
            pose_mode=mode,
        )
        if len(levels) > 1:
            diag["pyramid"] = [
                {"binning": f, "rounds": sum(1 for h in rounds.history if h.get("level") == k)}
                for k, (f, *_rest) in enumerate(levels)
            ]
        diag["contour_method"] = method
        if contour_errors:
            diag["contour_errors"] = contour_errors
        checked = {n: c.checks for n, c in contours.items() if getattr(c, "checks", None)}
        if checked:
            diag["contour_checks"] = checked
        diag["correspondence_method"] = correspondence.name
        diag["warnings"] = notes
        timings["diagnostics"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_start
    rec = Reconstruction(
        rounds.posterior,
        rounds.prior,
        mean,
        std,
        rounds.observations,
        contours,
        views,
        rounds.pose,
        diag,
        timings,
        memory.peak,
        unresolved_sd=unresolved,
        misfit_sd=misfit,
        unobserved_sd=unobserved,
    )
    if misfit is not None:
        diag["misfit_sd_mm"] = {"mean": float(misfit.mean()), "max": float(misfit.max())}
    if unobserved is not None:
        diag["unobserved_sd_mm"] = {"mean": float(unobserved.mean()), "max": float(unobserved.max())}
    if not rec.reliable:
        warnings.warn(
            "the reconstruction is unreliable: " + "; ".join(diag["reasons"]),
            UnreliableReconstructionWarning,
            stacklevel=2,
        )
    return rec


def _summary(values: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "max": float(np.max(values)), "min": float(np.min(values))}


def _unobserved_sd(rounds, mean: Mesh, settings: ReconstructSettings) -> np.ndarray:
    """The model error (N,) mm along ``mean``'s normals where the last round's observations, with the noise the
    evidence fitted, leave the local error field's variance (:func:`probscap.core.unobserved.unobserved_sd`)."""
    from probscap.core.unobserved import error_field, normal_variance, unobserved_sd

    obs = rounds.observations
    if rounds.evidence is not None and not obs.exact.any():
        kappa2 = np.array([rounds.evidence.noise_scales[g] ** 2 for g in _noise_groups(obs)])
        obs = dataclasses.replace(obs, variances=obs.variances * kappa2[:, None])
    field = error_field(rounds.prior)
    n = mean.vertex_normals()
    return unobserved_sd(
        mean.vertices,
        normal_variance(field.vertex_covariance(), n),
        normal_variance(obs.condition(field).vertex_covariance(), n),
        amplitude_mm=settings.unobserved_sd_mm,
        length_mm=settings.unobserved_length_mm,
        power=settings.unobserved_power,
    )


# ---------------------------------------------------------------------- the start
def _run_levels(correspondence, begun, levels, lm3, settings, *, progress: bool, timings: dict) -> _Rounds:
    """The rounds of every pyramid level from one start (``begun``: what :func:`_begin` returned)."""
    model, T, first, mode = begun
    rounds = None
    state: dict = {}  # the plugin's scratch space over the rounds of every level
    for k, (factors, lv_views, lv_contours, lv_lm2) in enumerate(levels):
        rounds = _iterate(
            correspondence,
            model,
            lv_views,
            lv_contours,
            landmarks2d=lv_lm2,
            landmarks3d=lm3,
            pose=T,
            settings=settings,
            progress=progress,
            timings=timings,
            state=state,
            resume=rounds,
            level=(k, factors) if len(levels) > 1 else None,
            mode=mode["used"],
            start=first,
        )
        if rounds.history and "error" in rounds.history[-1]:
            break  # a round lost its correspondences: the finer levels would start from the same place
    return rounds


#: The pose search's pose is raced against the silhouettes' centroid start when it lies within this angle of the
#: model's own orientation, degrees (the search's own separation of distinct optima).
CENTROID_RACE_DEG = 30.0


def _centroid_candidate(model, views, contours, start: StartPose, settings) -> StartPose | None:
    """The silhouettes' centroid start, when the pose search chose a pose near the model's own orientation.

    The search scores poses by the IoU of coarse silhouettes, so an imperfect
    mask (a notch filled, a process cut) can tilt an upright bone by a few
    degrees; the rounds from the model's own orientation, translated onto
    the detected centroids, are then the other candidate, and the result
    that fits the silhouettes better is kept (:func:`_race_result`). Far
    from that orientation (a rotated bone) the centroid start is an optimum
    the search already rejected, and it is not run; nor where the contours'
    own error SD (mm at the object) is below ``search_centroid_race_mm``.
    """
    found = start.search
    if not settings.search_centroid_start or found is None or start.mirrored:
        return None
    if not found.rotation_deg < CENTROID_RACE_DEG:
        return None
    error_mm = max(
        (c.error_sd_px * views[name].mm_per_pixel() for name, c in contours.items() if name in views), default=0.0
    )
    if error_mm < settings.search_centroid_race_mm:  # masks this exact do not tilt the search: no race
        return None
    try:
        return StartPose(*silhouette_pose(model, views, contours), "silhouettes (raced against the pose search)")
    except ProbscapError:
        return None


def _race_result(rounds: _Rounds, alt: _Rounds | None, model, alt_model, views, contours) -> dict:
    """Which of two finished fits matches the detected silhouettes better: mean distance (mm) over the views."""

    def fit_mm(r: _Rounds | None, m) -> float:
        if r is None or not r.history or "error" in r.history[-1]:
            return float("inf")
        sil = silhouette_residuals(Mesh(np.asarray(r.posterior.mean), m.reference.faces), views, contours)
        return float(np.mean([d["mean"] for d in sil.values()])) if sil else float("inf")

    search_mm, centroid_mm = fit_mm(rounds, model), fit_mm(alt, alt_model)
    return {
        "search_mm": search_mm,
        "centroid_mm": centroid_mm,
        "kept": "silhouettes" if centroid_mm < search_mm else "pose search",
    }


def _begin(model, start: StartPose, settings):
    """The model (mirrored when the start says so), the rounds' pose, the model round 1 observes, the pose mode."""
    if start.mirrored:
        model = model.mirrored()
    mode, info = pose_mode(model, start, settings)
    T = start.scaled if mode == "similarity" else start.rigid
    return model, T, (model.transformed(start.scaled) if start.sized else None), info


ROUNDS_TO_SETTLE = 3


def _settle(plugin, model, views, contours, lm2, lm3, start: StartPose, settings) -> tuple[StartPose, dict]:
    """A close call of the pose search settled by a few rounds from the winner and from the runner-up.

    Each start runs ``ROUNDS_TO_SETTLE`` rounds; the one whose mean then
    fits the silhouettes better (mean distance, mm at the object, over the views) is kept.
    The pose stays ambiguous only when the two end apart (at least half the
    search's separation) and the worse fit is within 25 % of the better or
    within the verdict's mean limit (:func:`silhouette_limits`: ``max_silhouette_mm``
    and the contours' own error in quadrature, mean over the views): two
    different results the silhouettes accept.
    """

    found = start.search
    other = posed_start(
        model, found.runner_up_pose, found, mirrored=found.runner_up_mirrored, what="pose search runner-up"
    )
    short = dataclasses.replace(settings, max_iterations=ROUNDS_TO_SETTLE)
    ends, limits = [], [settings.max_silhouette_mm]
    for s in (start, other):
        m, T, first, info = _begin(model, s, settings)
        try:
            rounds = _iterate(
                plugin,
                m,
                views,
                contours,
                landmarks2d=lm2,
                landmarks3d=lm3,
                pose=T,
                settings=short,
                progress=False,
                timings={},
                mode=info["used"],
                start=first,
            )
            post, T_end = rounds.posterior, rounds.pose
        except ProbscapError:  # no usable correspondences from this start: it loses
            ends.append((float("inf"), T[:3, :3]))
            continue
        sil = silhouette_residuals(Mesh(np.asarray(post.mean), m.reference.faces), views, contours)
        R_end = T_end[:3, :3] / np.cbrt(np.linalg.det(T_end[:3, :3]))
        ends.append((float(np.mean([d["mean"] for d in sil.values()])), R_end))
        lims = [silhouette_limits(settings, contours[n].error_sd_px, d["mm_per_px"])[0] for n, d in sil.items()]
        limits.append(float(np.mean(lims)))
    (d_w, R_w), (d_r, R_r) = ends
    apart = (
        start.mirrored != other.mirrored
        or np.degrees(np.arccos(np.clip((np.trace(R_w.T @ R_r) - 1.0) / 2.0, -1.0, 1.0))) >= 15.0
    )
    better, worse = min(d_w, d_r), max(d_w, d_r)
    accepted = max(limits)  # the verdict's mean limit; the mm share alone when neither start gave a fit
    ambiguous = bool(apart and worse <= max(1.25 * better, accepted))
    kept = start if d_w <= d_r else other
    check = {
        "rounds": ROUNDS_TO_SETTLE,
        "winner_mm": d_w,
        "runner_up_mm": d_r,
        "ended_apart": bool(apart),
        "kept": "winner" if kept is start else "runner-up",
        "accepted_mm": accepted,
        "ambiguous": ambiguous,
    }
    return kept, check


def _detect(detector, images, views, *, required: bool) -> tuple[dict, dict]:
    """Contours of every view by ``detector``, and the errors of views where it failed.

    When the correspondence does not need contours (given landmarks), a
    detector that fails (missing weights, say) leaves that view without
    contours instead of stopping the reconstruction. An empty contour is
    reported by the caller, by view; the detector's other warnings (a
    fragmented or cropped mask) go on.
    """
    contours, errors = {}, {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoContourWarning)
        for name, view in views.items():
            try:
                contours[name] = detector.detect(images[name], view)
            except ProbscapError as exc:
                if required:
                    raise
                contours[name] = Contours.empty(view.image_shape, method=detector.name)
                errors[name] = str(exc)
    for w in caught:
        if w.category is not NoContourWarning:
            warnings.warn(w.message, w.category, stacklevel=4)
    return contours, errors


def _check_against_start(contours: dict, start: LowRankGP, views: Mapping[str, View]) -> dict:
    """The detector-checked contours checked again against the start pose's mean: area and shape.

    A detector that checks its masks (``Contours.checks`` set, as
    :class:`~probscap.plugins.contours.base.ContourDetector` does) knows
    fragments and the image border, not what the bone should look like; here,
    once the pose search has placed the model, each mask is compared with the
    mean's projection at that pose (:func:`~probscap.core.contour_checks.check_silhouette`),
    so a rotated or resized bone is judged at its own pose. New problems raise a
    :class:`~probscap.errors.SuspectContourWarning` naming the view.
    """
    from probscap.core.contour_checks import ExpectedSilhouette, check_silhouette
    from probscap.core.geometry.silhouette import silhouette_contours, supersample_for

    mean = Mesh(np.asarray(start.mean), start.reference.faces)
    out = dict(contours)
    for name, c in contours.items():
        if c.is_empty or c.checks is None:
            continue
        view = views[name]
        expected = silhouette_contours(mean, view, supersample=supersample_for(view)).mask
        if not expected.any():
            continue
        result = check_silhouette(c.mask, expected=ExpectedSilhouette(expected))
        new = [p for p in result.problems if p not in c.checks.get("problems", [])]
        if new:
            warnings.warn(
                f"{c.method or 'contours'}: the contour found in view {name!r} is suspect against the model at its "
                "start pose: " + "; ".join(new),
                SuspectContourWarning,
                stacklevel=4,
            )
        out[name] = dataclasses.replace(c, checks=result.to_dict())
    return out


def _noise_groups(obs: Observations) -> list[str]:
    """The group of each observation whose noise scale the evidence fits: the view of a rim match, else its kind."""
    return [
        label.split(":", 1)[0] if kind == "rim" and ":" in label else kind for kind, label in zip(obs.kinds, obs.labels)
    ]


@dataclass
class _Rounds:
    """Where the rounds of observe -> pose -> condition ended."""

    prior: LowRankGP
    posterior: LowRankGP
    observations: Observations
    pose: np.ndarray
    history: list[dict]
    converged: bool
    evidence: Any = None  # the last round's EvidenceFit, for a model with amplitudes


def _levels(views: dict, contours: dict, landmarks2d: dict, levels_mm) -> list[tuple]:
    """The pyramid of the rounds: ``(binning factor per view, views, contours, 2D landmarks)``, coarsest first, full
    resolution last.

    A level of ``L`` mm bins each view by the largest whole factor that keeps
    its pixels at most ``L`` at the isocentre; levels that bin no view, or
    bin every view as the level before, are dropped.
    """
    from probscap.core.geometry.pyramid import binning_factor

    mm = {n: v.mm_per_pixel() for n, v in views.items()}
    out, prev = [], None
    for L in sorted({float(x) for x in levels_mm}, reverse=True):
        f = {n: binning_factor(mm[n], L) for n in views}
        if all(x == 1 for x in f.values()) or f == prev:
            continue
        prev = f
        lv_views = {n: v.binned(f[n]) for n, v in views.items()}
        lv_contours = {n: c.binned(f[n]) if n in f else c for n, c in contours.items()}
        lv_lm2 = {
            n: {k: (np.asarray(uv, dtype=float) - 0.5 * (f[n] - 1)) / f[n] for k, uv in lms.items()}
            for n, lms in landmarks2d.items()
        }
        out.append((f, lv_views, lv_contours, lv_lm2))
    out.append((dict.fromkeys(views, 1), views, contours, landmarks2d))
    return out


def _iterate(
    plugin,
    model,
    views,
    contours,
    *,
    landmarks2d,
    landmarks3d,
    pose,
    settings,
    progress,
    timings,
    state: dict | None = None,
    resume: _Rounds | None = None,
    level: tuple | None = None,
    mode: str | None = None,
    start=None,
) -> _Rounds:
    """Rounds of observe -> pose -> condition at one level, from the model at ``pose`` or where ``resume`` ended.

    ``mode``: the pose estimated (``settings.pose`` by default); ``start``: the model round 1 observes (the prior at
    ``pose`` by default).
    """
    lm2, lm3, T = landmarks2d, landmarks3d, pose
    mode = settings.pose if mode is None else mode
    if resume is None:
        prior = model.transformed(T)
        current, history, obs = (prior if start is None else start), [], None
    else:
        prior, current, history, obs, T = (
            resume.prior,
            resume.posterior,
            list(resume.history),
            resume.observations,
            resume.pose,
        )
    prev = np.asarray(current.mean)
    first = obs is None
    converged = False
    observe_s, pose_s, condition_s, evidence_s = (
        timings.get(k, 0.0) for k in ("observe", "pose", "condition", "evidence")
    )
    state = {} if state is None else state
    refit = settings.hyperparameters == "evidence" and callable(getattr(model, "evidence_fit", None))
    fit = None if resume is None else resume.evidence
    n_before = len(history)
    for it in range(n_before + 1, n_before + settings.max_iterations + 1):
        if obs is None or plugin.iterative:
            t = time.perf_counter()
            try:
                new = plugin.observe(
                    contours, views, current, landmarks2d=lm2 or None, landmarks3d=lm3 or None, pose=T, state=state
                )
            except ProbscapError as exc:
                if obs is None:
                    raise
                # a later round lost its correspondences: keep the last posterior, and say so
                history.append({"iteration": it, "error": str(exc)})
                break
            finally:
                observe_s += time.perf_counter() - t
            obs = new
            if first:
                check_pose_information(obs, f"correspondence {plugin.name!r}")
                first = False
        t = time.perf_counter()
        step = 0.0
        if mode != "fixed":
            dT, step = pose_step(prior, np.asarray(current.mean), obs, scale=mode == "similarity")
            if step > 1e-9:
                T = dT @ T
                prior = prior.transformed(dT) if refit else model.transformed(T)  # (a refit prior keeps its amplitudes)
        pose_s += time.perf_counter() - t
        t = time.perf_counter()
        used = obs
        # amplitudes and noise scales by the evidence of this round's observations, at the new pose
        if refit and not obs.exact.any():
            noise = {"precision": obs.precision} if obs.ray_degenerate.any() else {"noise": obs.covariance}
            groups = _noise_groups(obs)
            fit = prior.evidence_fit(
                obs.point_ids,
                obs.targets,
                **noise,
                noise_groups=groups,
                noise_scale_bounds=(1.0, settings.max_noise_scale),
            )
            if max(abs(np.log(fit.amplitudes[k] / a)) for k, a in prior.amplitudes.items()) > 0.01:
                prior = prior.with_amplitudes(fit.amplitudes)
            else:  # within 1 % of the last round's: keep those (and skip rebuilding the model)
                fit = dataclasses.replace(fit, amplitudes=prior.amplitudes)
            kappa2 = np.array([fit.noise_scales[g] ** 2 for g in groups])
            used = dataclasses.replace(obs, variances=obs.variances * kappa2[:, None])
        evidence_s += time.perf_counter() - t
        t = time.perf_counter()
        post = used.condition(prior)
        condition_s += time.perf_counter() - t
        change = float(np.sqrt(np.mean(np.sum((post.mean - prev) ** 2, axis=1))))
        prev = np.asarray(post.mean)
        current = post
        entry = {"iteration": it, "change_mm": change, "pose_step_mm": step, "observations": obs.count()}
        if level is not None:
            entry["level"] = level[0]
        if fit is not None:
            entry["amplitudes"] = fit.amplitudes
        history.append(entry)
        if progress:
            where = (
                ""
                if level is None
                else (f" (level {level[0]}: binned {', '.join(f'{n} x{f}' for n, f in level[1].items())})")
            )
            print(
                f"[reconstruct] round {it}{where}: mean moved {change:.3f} mm (pose step {step:.3f} mm), {len(obs)} "
                f"observations {obs.count()}",
                file=sys.stderr,
                flush=True,
            )
        if change < settings.tolerance_mm or (not plugin.iterative and mode == "fixed"):
            converged = True
            break
    if fit is not None:
        obs = used
    timings["observe"] = observe_s
    timings["pose"] = pose_s
    timings["condition"] = condition_s
    if refit:
        timings["evidence"] = evidence_s
    return _Rounds(prior, current, obs, T, history, converged, fit)


def _diagnose(
    rounds: _Rounds,
    mean: Mesh,
    views,
    contours,
    settings: ReconstructSettings,
    *,
    initial_pose: str,
    check_silhouettes: bool,
    search: dict | None = None,
    pose_mode: dict | None = None,
) -> dict:
    """Diagnostics and the reliability verdict.

    The silhouette distance is judged in every view with a detected contour, also when landmarks drove the fit: a
    reliable result means a good fit of what the images show, not only of the observations it was conditioned on.
    """
    prior, post, obs, history, converged = (
        rounds.prior,
        rounds.posterior,
        rounds.observations,
        rounds.history,
        rounds.converged,
    )
    evidence = rounds.evidence
    reasons = []
    failed = [h for h in history if "error" in h]
    rounds = [h for h in history if "change_mm" in h]
    sil = silhouette_residuals(mean, views, contours)
    error_sd = {n: contours[n].error_sd_px for n in sil}
    for n, d in sil.items():  # the verdict's limits, in the report
        d["limit_mean"], d["limit_p95"] = silhouette_limits(settings, error_sd[n], d["mm_per_px"])
    if failed:
        reasons.append(
            f"round {failed[0]['iteration']} found no usable correspondences ({failed[0]['error']}); the "
            f"result is that of round {len(rounds)}"
        )
    elif not converged:
        reasons.append(_not_converged(rounds, sil, settings, initial_pose, check_silhouettes=check_silhouettes))
    if search is not None and search["ambiguous"]:
        reasons.append(_ambiguous(search))
    if check_silhouettes:
        reasons += silhouette_verdict(sil, settings, error_sd)
    resid = obs.mahalanobis(post.mean[obs.point_ids])
    med = float(np.median(resid)) if len(resid) else 0.0
    if med > settings.max_residual_sd:
        reasons.append(
            f"the posterior misses its observations by a median {med:.2f} noise SDs (limit "
            f"{settings.max_residual_sd:g}): the observations and the model disagree"
        )
    p = _shape_probability(prior, post.mean)
    if p < settings.min_shape_probability:
        reasons.append(
            f"the shape is implausible under the prior (chi-square tail probability {p:.2g} < "
            f"{settings.min_shape_probability:g}): the fit forced the model far from its training shapes"
        )
    if evidence is not None and evidence.at_upper_bound:
        # blocks' amplitudes, and ``noise:GROUP`` for a noise scale
        limits = ", ".join(
            f"the noise scale of {b[6:]} = {evidence.noise_scales[b[6:]]:.3g}"
            if b.startswith("noise:")
            else f"{b} = {evidence.amplitudes[b]:.3g}"
            for b in evidence.at_upper_bound
        )
        reasons.append(
            f"the evidence pushed {limits} to the upper bound: the observations disagree with anything "
            "the model can express (the bone lies outside it, or the contours are not the bone's), so "
            "neither the shape nor its SD can be trusted"
        )
    out = {
        "reliable": not reasons,
        "reasons": reasons,
        "converged": converged,
        "iterations": len(rounds),
        "history": history,
        "initial_pose": initial_pose,
        **({"pose_search": search} if search is not None else {}),
        **({"pose_mode": pose_mode} if pose_mode is not None else {}),
        "silhouette_mm": sil,
        "residual_sd": {"median": med, "max": float(resid.max()) if len(resid) else 0.0},
        "shape_probability": p,
        "observations": obs.count(),
    }
    if evidence is not None:
        out["hyperparameters"] = evidence.to_dict()
    return out


def _not_converged(rounds, sil, settings, how, *, check_silhouettes: bool) -> str:
    """Why the rounds did not converge: a start pose the silhouettes do not fit (still far off), or too few rounds."""
    far = {n: d["mean"] for n, d in sil.items() if not d["mean"] <= 2.0 * d["limit_mean"]}
    moved = (
        f"the mean still moved {rounds[-1]['change_mm']:.3f} mm in round {len(rounds)} "
        f"(tolerance {settings.tolerance_mm:g} mm)"
    )
    if not (check_silhouettes and far):
        return f"not converged: {moved}; raise [reconstruct] max_iterations or check the correspondences"
    if how.startswith("pose search"):
        fix = (
            "widen or narrow the pose search ([reconstruct] search_max_rotation_deg, search_rotations, "
            "search_mirror), give 3 landmarks, or check the views' calibration"
        )
    elif how.startswith("landmarks"):
        fix = "check the landmarks (ids, views) or the views' calibration"
    else:
        fix = "start from the pose search ([reconstruct] initial_pose = 'auto' or 'search'), or give 3 landmarks"
    worst = max(far, key=far.get)
    return (
        f"not converged, the silhouettes fit no pose near the start: {moved}, and the mean's silhouette lies "
        f"{far[worst]:.1f} mm (mean, at the object) from the detected contour in view {worst!r}; the start pose "
        f"({how}) is likely "
        f"wrong: {fix}"
    )


def _ambiguous(search: dict) -> str:
    """The reason for an ambiguous pose search."""
    settled = search.get("settled") or {}
    after = (
        (
            f", also after {settled['rounds']} rounds from each (mean silhouette distance {settled['winner_mm']:.2f} "
            f"against {settled['runner_up_mm']:.2f} mm)"
        )
        if settled
        else ""
    )
    other = (
        "the mirrored model"
        if search.get("runner_up_mirrored") != search.get("mirrored")
        else f"a pose {search['separation_deg']:.0f} deg from the chosen one"
    )
    return (
        f"the pose is ambiguous: {other} fits the silhouettes nearly as well (IoU {search['runner_up_score']:.3f} "
        f"against {search['score']:.3f}{after}), so the orientation may be wrong although the silhouettes fit; give 3 "
        "landmarks, or narrow [reconstruct] search_max_rotation_deg around the bone's known orientation"
    )


class _traced_memory:
    """Trace the peak memory of a block (tracemalloc) when ``enabled``; ``peak`` (bytes) after it, None when not traced.

    A trace someone else started is kept running (its peak reset first).
    """

    def __init__(self, enabled: bool):
        self.enabled, self.started, self.peak = enabled, False, None

    def __enter__(self) -> _traced_memory:
        import tracemalloc

        if self.enabled:
            if tracemalloc.is_tracing():
                tracemalloc.reset_peak()
            else:
                tracemalloc.start()
                self.started = True
        return self

    def __exit__(self, *exc) -> None:
        import tracemalloc

        if tracemalloc.is_tracing():
            self.peak = int(tracemalloc.get_traced_memory()[1])
            if self.started:
                tracemalloc.stop()
