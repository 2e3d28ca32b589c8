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
from probscap.core.geometry.pose import check_pose_information, initial_pose, pose_step
from probscap.core.geometry.view import View, check_views
from probscap.core.landmarks.image import landmark_pixels
from probscap.core.mesh import Mesh
from probscap.core.observations import Observations
from probscap.core.pipeline_settings import ReconstructSettings
from probscap.errors import InputError, NoContourWarning, ProbscapError, UnreliableReconstructionWarning

if TYPE_CHECKING:
    from probscap.core.shape import LowRankGP

__all__ = ["Reconstruction", "fit", "check_inputs", "check_view_names", "ContourDetectorLike", "CorrespondenceLike"]


class ContourDetectorLike(Protocol):
    """What :func:`fit` asks of a contour detector (a ``probscap.contours`` plugin instance)."""

    name: str

    def detect(self, image: np.ndarray, view: View | None = None) -> Contours: ...


class CorrespondenceLike(Protocol):
    """What :func:`fit` asks of a correspondence method (a ``probscap.correspondence`` plugin instance)."""

    name: str
    iterative: bool
    needs_contours: bool

    def observe(self, contours, views, model, *, landmarks2d=None, landmarks3d=None, pose=None, state=None) -> Observations: ...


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
        ``reasons``, ``silhouette_px`` (per view), ``shape_probability``,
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

    def vertex_covariance(self) -> np.ndarray:
        """Posterior covariance (N, 3, 3) mm² of every vertex: the posterior's plus ``unresolved_sd² n nᵀ``."""
        cov = self.posterior.vertex_covariance()
        if self.unresolved_sd > 0:
            n = self.mean_mesh.vertex_normals()
            cov = cov + self.unresolved_sd**2 * np.einsum("ka,kb->kab", n, n)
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
            "posterior_std_mm": {"mean": float(std.mean()), "median": float(np.median(std)), "max": float(std.max()), "min": float(std.min())},
            "unresolved_sd_mm": self.unresolved_sd,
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
        raise InputError(f"view {missing[0]!r} has no image; supply one (--image {missing[0]}=FILE) or remove the view from the views file")
    if len(views) < 2:
        raise InputError(
            f"a reconstruction needs two views (AP and LAT), got {len(views)} ({', '.join(views) or 'none'}); supply the second view and its image"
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
        every = sorted({k for lms in dict(landmarks2d).values() for k in dict(lms)})
        lm2 = landmark_pixels(landmarks2d, views, every)
    lm3 = {str(k): np.asarray(v, dtype=float).reshape(3) for k, v in dict(landmarks3d or {}).items()}
    return lm2, lm3


# ---------------------------------------------------------------------- diagnostics
def _silhouette_residuals(mesh: Mesh, views: dict[str, View], contours: dict[str, Contours]) -> dict:
    from probscap.core.geometry.silhouette import silhouette_contours

    out = {}
    for name, view in views.items():
        det = contours.get(name)
        if det is None or det.is_empty:
            continue
        model = silhouette_contours(mesh, view)
        if model.is_empty:
            out[name] = {"rms": float("inf"), "mean": float("inf"), "p95": float("inf")}
            continue
        d = np.concatenate([det.distance_to(model.points), model.distance_to(det.points)])
        out[name] = {"rms": float(np.sqrt(np.mean(d**2))), "mean": float(d.mean()), "p95": float(np.percentile(d, 95))}
    return out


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

        t = time.perf_counter()
        contour_errors: dict[str, str] = {}
        if contours is not None:
            contours = dict(contours)
        elif detector is not None:
            contours, contour_errors = _detect(detector, imgs, views, required=correspondence.needs_contours)
        elif correspondence.needs_contours:
            raise InputError(f"correspondence {correspondence.name!r} needs contours: give a contour detector or the contours of every view")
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
        T, how = initial_pose(model, views, contours, landmarks2d=lm2, landmarks3d=lm3, method=settings.initial_pose,
                              scale=settings.pose == "similarity")
        timings["initial_pose"] = time.perf_counter() - t

        rounds = _iterate(correspondence, model, views, contours, landmarks2d=lm2, landmarks3d=lm3, pose=T, settings=settings,
                          progress=progress, timings=timings)
        t = time.perf_counter()
        mean = Mesh(np.asarray(rounds.posterior.mean), model.reference.faces)
        unresolved = float(getattr(rounds.prior, "unresolved_sd", 0.0))
        std = np.sqrt(rounds.posterior.vertex_std() ** 2 + unresolved**2)
        diag = _diagnose(rounds, mean, views, contours, settings, initial_pose=how, check_silhouettes=True)
        diag["contour_method"] = method
        if contour_errors:
            diag["contour_errors"] = contour_errors
        diag["correspondence_method"] = correspondence.name
        timings["diagnostics"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_start
    rec = Reconstruction(rounds.posterior, rounds.prior, mean, std, rounds.observations, contours, views, rounds.pose, diag, timings,
                         memory.peak, unresolved_sd=unresolved)
    if not rec.reliable:
        warnings.warn("the reconstruction is unreliable: " + "; ".join(diag["reasons"]), UnreliableReconstructionWarning, stacklevel=2)
    return rec


def _detect(detector, images, views, *, required: bool) -> tuple[dict, dict]:
    """Contours of every view by ``detector``, and the errors of views where it failed.

    When the correspondence does not need contours (given landmarks), a
    detector that fails (missing weights, say) leaves that view without
    contours instead of stopping the reconstruction.
    """
    contours, errors = {}, {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoContourWarning)  # an empty contour is reported by the caller, by view
        for name, view in views.items():
            try:
                contours[name] = detector.detect(images[name], view)
            except ProbscapError as exc:
                if required:
                    raise
                contours[name] = Contours.empty(view.image_shape, method=detector.name)
                errors[name] = str(exc)
    return contours, errors


def _noise_groups(obs: Observations) -> list[str]:
    """The group of each observation whose noise scale the evidence fits: the view of a rim match, else its kind."""
    return [label.split(":", 1)[0] if kind == "rim" and ":" in label else kind
            for kind, label in zip(obs.kinds, obs.labels)]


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


def _iterate(plugin, model, views, contours, *, landmarks2d, landmarks3d, pose, settings, progress, timings) -> _Rounds:
    lm2, lm3, T = landmarks2d, landmarks3d, pose
    prior = model.transformed(T)
    current = prior
    prev = np.asarray(prior.mean)
    history = []
    converged = False
    obs = None
    observe_s = pose_s = condition_s = evidence_s = 0.0
    state: dict = {}  # the plugin's scratch space over the rounds
    refit = settings.hyperparameters == "evidence" and callable(getattr(model, "evidence_fit", None))
    fit = None
    for it in range(1, settings.max_iterations + 1):
        if obs is None or plugin.iterative:
            t = time.perf_counter()
            try:
                new = plugin.observe(contours, views, current, landmarks2d=lm2 or None, landmarks3d=lm3 or None, pose=T, state=state)
            except ProbscapError as exc:
                if obs is None:
                    raise
                # a later round lost its correspondences: keep the last posterior, and say so
                history.append({"iteration": it, "error": str(exc)})
                break
            finally:
                observe_s += time.perf_counter() - t
            obs = new
            if it == 1:
                check_pose_information(obs, f"correspondence {plugin.name!r}")
        t = time.perf_counter()
        step = 0.0
        if settings.pose != "fixed":
            dT, step = pose_step(prior, np.asarray(current.mean), obs, scale=settings.pose == "similarity")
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
            fit = prior.evidence_fit(obs.point_ids, obs.targets, **noise, noise_groups=groups,
                                     noise_scale_bounds=(1.0, settings.max_noise_scale))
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
        history.append({"iteration": it, "change_mm": change, "pose_step_mm": step, "observations": obs.count()})
        if fit is not None:
            history[-1]["amplitudes"] = fit.amplitudes
        if progress:
            print(f"[reconstruct] round {it}: mean moved {change:.3f} mm (pose step {step:.3f} mm), {len(obs)} observations {obs.count()}", file=sys.stderr, flush=True)
        if change < settings.tolerance_mm or (not plugin.iterative and settings.pose == "fixed"):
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


def _diagnose(rounds: _Rounds, mean: Mesh, views, contours, settings: ReconstructSettings, *, initial_pose: str,
              check_silhouettes: bool) -> dict:
    """Diagnostics and the reliability verdict.

    The silhouette distance is judged in every view with a detected contour, also when landmarks drove the fit: a
    reliable result means a good fit of what the images show, not only of the observations it was conditioned on.
    """
    prior, post, obs, history, converged = rounds.prior, rounds.posterior, rounds.observations, rounds.history, rounds.converged
    evidence = rounds.evidence
    reasons = []
    failed = [h for h in history if "error" in h]
    rounds = [h for h in history if "change_mm" in h]
    if failed:
        reasons.append(f"round {failed[0]['iteration']} found no usable correspondences ({failed[0]['error']}); the result is that of round {len(rounds)}")
    elif not converged:
        reasons.append(
            f"not converged: the mean still moved {rounds[-1]['change_mm']:.3f} mm in round {len(rounds)} "
            f"(tolerance {settings.tolerance_mm:g} mm); raise [reconstruct] max_iterations or check the correspondences"
        )
    sil = _silhouette_residuals(mean, views, contours)
    for name, d in sil.items():
        if check_silhouettes and not d["mean"] <= settings.max_silhouette_px:
            reasons.append(f"the mean's silhouette in view {name!r} lies {d['mean']:.2f} px (mean) from the detected contour (limit {settings.max_silhouette_px:g} px)")
    resid = obs.mahalanobis(post.mean[obs.point_ids])
    med = float(np.median(resid)) if len(resid) else 0.0
    if med > settings.max_residual_sd:
        reasons.append(f"the posterior misses its observations by a median {med:.2f} noise SDs (limit {settings.max_residual_sd:g}): the observations and the model disagree")
    p = _shape_probability(prior, post.mean)
    if p < settings.min_shape_probability:
        reasons.append(f"the shape is implausible under the prior (chi-square tail probability {p:.2g} < {settings.min_shape_probability:g}): the fit forced the model far from its training shapes")
    if evidence is not None and evidence.at_upper_bound:
        limits = ", ".join(f"{b} = {evidence.amplitudes[b]:.3g}" for b in evidence.at_upper_bound)
        reasons.append(f"the evidence pushed {limits} to the upper bound: the observations disagree with anything "
                       "the model can express (the bone lies outside it, or the contours are not the bone's), so "
                       "neither the shape nor its SD can be trusted")
    out = {
        "reliable": not reasons,
        "reasons": reasons,
        "converged": converged,
        "iterations": len(rounds),
        "history": history,
        "initial_pose": initial_pose,
        "silhouette_px": sil,
        "residual_sd": {"median": med, "max": float(resid.max()) if len(resid) else 0.0},
        "shape_probability": p,
        "observations": obs.count(),
    }
    if evidence is not None:
        out["hyperparameters"] = evidence.to_dict()
    return out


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
