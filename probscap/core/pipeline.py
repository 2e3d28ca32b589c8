"""The reconstruction pipeline: two X-ray images -> contours -> correspondences -> pose and GP posterior.

``reconstruct(images, views, config)`` composes the whole method from the
plugins the config names:

1. every image is checked against its view (shape, calibration) and its
   silhouette found by the ``[contours]`` plugin;
2. the ``[model]`` is placed in the world by an initial pose: a rigid (or
   similarity) alignment of its landmarks to the triangulated 2D landmarks
   when at least three are given, else a translation (and, for
   ``pose = "similarity"``, a scale) that puts the centroid (and area) of
   its projected silhouette on the detected one in every view;
3. rounds of: the ``[correspondence]`` plugin observes the current model
   (the posterior so far) -> the prior at the current pose is conditioned
   on the observations in closed form -> the pose is re-estimated as the
   rigid (Kabsch) or similarity (Umeyama) transform that takes the prior
   mean onto the posterior mean, i.e. the rigid part of what the
   observations asked of the shape, and the prior is conditioned again at
   the new pose; until the posterior mean moves less than ``tolerance_mm``;
4. the result is judged: not converged, a projected silhouette far from the
   detected contour, observations the posterior cannot meet, or a shape
   the prior finds implausible make it *unreliable*, with the reasons in
   its diagnostics and a :class:`UnreliableReconstructionWarning`.

The posterior is exact for the observations of the last round (a
:class:`~probscap.core.shape.LowRankGP`, in the world frame), so its
per-vertex standard deviation is the uncertainty map.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from probscap.core.geometry.view import View
from probscap.core.mesh import Mesh
from probscap.core.observations import Observations
from probscap.errors import DegenerateGeometryError, InputError, ProbscapError, UnreliableReconstructionWarning

__all__ = [
    "Reconstruction",
    "reconstruct",
    "UnreliableReconstructionWarning",
    "check_inputs",
    "initial_pose",
    "pose_step",
]


# UnreliableReconstructionWarning lives in probscap.errors with the other warnings; it stays importable from here.


@dataclass(eq=False)
class Reconstruction:
    """The result of :func:`reconstruct`.

    Attributes
    ----------
    posterior : LowRankGP
        The shape posterior in the world frame (mm).
    prior : LowRankGP
        The prior at the final pose.
    mean_mesh : Mesh
        The posterior mean.
    vertex_std : ndarray of shape (N,), float64, mm
        Posterior standard deviation of each vertex (``√trace`` of its covariance).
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
        ``residual_sd``, ``observations`` (counts).
    timings : dict of str to float, s
    peak_memory_bytes : int or None
        Peak traced memory of the call (None when not measured).
    """

    posterior: object
    prior: object
    mean_mesh: Mesh
    vertex_std: np.ndarray
    observations: Observations
    contours: dict
    views: dict
    pose: np.ndarray
    diagnostics: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    peak_memory_bytes: int | None = None
    config: object = None

    @property
    def reliable(self) -> bool:
        return bool(self.diagnostics.get("reliable", False))

    @property
    def converged(self) -> bool:
        return bool(self.diagnostics.get("converged", False))

    def report(self) -> dict:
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
            "observations": self.observations.summary(),
            "timings_s": dict(self.timings),
            "peak_memory_mb": None if self.peak_memory_bytes is None else self.peak_memory_bytes / 2**20,
            "views": {name: v.to_dict() for name, v in self.views.items()},
            "config": self.config.to_mapping() if self.config is not None else None,
        }


# ---------------------------------------------------------------------- inputs
def check_inputs(images: Mapping, views) -> tuple[dict[str, np.ndarray], dict[str, View]]:
    """Images and views paired by view name, each image checked against its view.

    Raises :class:`InputError` for an image of an unknown view, a view
    without an image, fewer than two views, or an image whose shape is not
    its view's ``image_shape``.
    """
    from probscap.plugins.contours.base import check_image
    from probscap.plugins.correspondence.base import check_views

    views = check_views(views)
    if not isinstance(images, Mapping):
        raise InputError("parameter `images` must be a dict of view name -> image (rows, cols)")
    unknown = [k for k in images if k not in views]
    if unknown:
        raise InputError(
            f"an image was given for view {unknown[0]!r}, but the views are {', '.join(views) or '(none)'}: "
            "name each image after a view of the views file (--image NAME=FILE)"
        )
    missing = [k for k in views if k not in images]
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
    out = {name: check_image(images[name], name=f"image of view {name!r}", view=views[name]) for name in views}
    return out, views


def _landmark_inputs(landmarks2d, landmarks3d, views) -> tuple[dict, dict]:
    from probscap.plugins.correspondence.landmarks import landmark_pixels

    lm2 = {}
    if landmarks2d:
        every = sorted({k for lms in dict(landmarks2d).values() for k in dict(lms)})
        lm2 = landmark_pixels(landmarks2d, views, every)
    lm3 = {str(k): np.asarray(v, dtype=float).reshape(3) for k, v in dict(landmarks3d or {}).items()}
    return lm2, lm3


# ---------------------------------------------------------------------- pose
def _kabsch(source, target, *, scale: bool) -> np.ndarray:
    """The 4x4 rigid (similarity) transform taking points ``source`` (K, 3) onto ``target`` (K, 3), mm."""
    from probscap.core.shape.alignment import rigid_align, similarity_matrix

    R, t, s = rigid_align(source, target, scale=scale)
    return similarity_matrix(R, t, s)


def initial_pose(
    model, views, contours, *, landmarks2d=None, landmarks3d=None, method: str = "auto", scale: bool = False
) -> tuple[np.ndarray, str]:
    """The initial model -> world transform (4, 4) and how it was found.

    ``landmarks``: Kabsch (Umeyama with ``scale``) of the model mean's
    landmarks onto landmarks given in 3D or triangulated from two or more
    views; needs 3 landmarks the model knows. ``silhouettes``: the
    translation (with ``scale``, also the scale about the model's centroid)
    that puts the centroid (area) of the mean's projected silhouette on the
    detected one, least squares over the views. ``auto``: landmarks when
    there are 3, else silhouettes. ``identity``: none.
    """
    if method == "identity":
        return np.eye(4), "identity"
    pts = _landmark_points(model, views, landmarks2d, landmarks3d)
    if method in ("auto", "landmarks") and len(pts) >= 3:
        ids = list(pts)
        src = model.mean[[model.landmark_ids[i] for i in ids]]
        dst = np.stack([pts[i] for i in ids])
        try:
            return _kabsch(src, dst, scale=scale), f"landmarks ({', '.join(ids)})"
        except DegenerateGeometryError as exc:
            raise DegenerateGeometryError(
                f"the landmarks {ids} cannot fix the pose ({exc}); supply at least 3 non-collinear landmarks seen in "
                f"two views"
            ) from exc
    if method == "landmarks":
        raise DegenerateGeometryError(
            f"too few landmarks to fix the pose: {len(pts)} usable ({', '.join(pts) or 'none'}); supply at least 3 "
            f"landmarks "
            "the model knows, each seen in two views (or set [reconstruct] initial_pose = 'silhouettes')"
        )
    return _silhouette_pose(model, views, contours, scale=scale), "silhouettes"


def _landmark_points(model, views, landmarks2d, landmarks3d) -> dict[str, np.ndarray]:
    from probscap.core.geometry.triangulation import triangulate

    known = model.landmark_ids
    out = {k: v for k, v in (landmarks3d or {}).items() if k in known}
    by_id: dict[str, list[str]] = {}
    for vname, lms in (landmarks2d or {}).items():
        for lid in lms:
            if lid in known and lid not in out:
                by_id.setdefault(lid, []).append(vname)
    groups: dict[tuple, list[str]] = {}
    for lid, vs in by_id.items():
        if len(vs) >= 2:
            groups.setdefault(tuple(vs), []).append(lid)
    for vs, lids in groups.items():
        uv = np.stack([np.stack([landmarks2d[v][i] for i in lids]) for v in vs])
        tri = triangulate([views[v] for v in vs], uv)
        out.update({i: p for i, p in zip(lids, tri.points)})
    return out


def _silhouette_pose(model, views, contours, *, scale: bool) -> np.ndarray:
    from probscap.core._silhouette import silhouette_mask
    from probscap.core.geometry.triangulation import projection_jacobians

    mesh = Mesh(np.asarray(model.mean), model.reference.faces)
    c = mesh.vertices.mean(axis=0)
    rows, rhs, ratios = [], [], []
    for name, view in views.items():
        det = contours.get(name)
        if det is None or det.is_empty or not det.mask.any():
            continue
        mask, s = silhouette_mask(mesh, view, supersample=1)
        if not mask.any():
            raise InputError(
                f"the model's mean does not project into view {name!r} at the initial pose; check the "
                f"view's calibration (isocentre, angle)"
            )
        m_c, m_a = _centroid(mask), float(mask.sum())
        d_c, d_a = _centroid(det.mask), float(det.mask.sum())
        _, J, _ = projection_jacobians([view], c[None])
        rows.append(J[0, 0])
        rhs.append(d_c - m_c)
        ratios.append(d_a / m_a)
    if len(rows) < 2:
        raise InputError(
            "the initial pose needs the silhouette in two views or 3 landmarks; found a contour in "
            f"{len(rows)} view(s): supply landmarks, or check the contour detection"
        )
    A, b = np.vstack(rows), np.concatenate(rhs)
    t = np.linalg.lstsq(A, b, rcond=None)[0]
    T = np.eye(4)
    if scale:
        k = float(np.sqrt(np.exp(np.mean(np.log(ratios)))))
        T[:3, :3] *= k
        T[:3, 3] = c - k * c
    T[:3, 3] += t
    return T


def _centroid(mask: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(mask)
    return np.array([u.mean(), v.mean()])


def _rigid_jacobian(x: np.ndarray, c: np.ndarray, *, scale: bool = False) -> np.ndarray:
    """Derivative (K, 3, 6 or 7) of points ``x`` (K, 3) by (translation mm, rotation rad about ``c``[, log-scale])."""
    xc = x - c
    J = np.zeros((len(x), 3, 7 if scale else 6))
    J[:, :, :3] = np.eye(3)
    # d/dω of ω x (x - c) = -[x - c]_x
    J[:, 0, 4], J[:, 0, 5] = xc[:, 2], -xc[:, 1]
    J[:, 1, 3], J[:, 1, 5] = -xc[:, 2], xc[:, 0]
    J[:, 2, 3], J[:, 2, 4] = xc[:, 1], -xc[:, 0]
    if scale:
        J[:, :, 6] = xc
    return J


def _weights(obs: Observations) -> np.ndarray:
    """Inverse variances (K, 3) along the noise axes: 0 where unobserved, exact directions as 1e-6 mm²."""
    with np.errstate(divide="ignore"):
        return np.where(np.isinf(obs.variances), 0.0, 1.0 / np.maximum(obs.variances, 1e-6))


def _check_pose_information(obs: Observations, where: str) -> None:
    """Raise :class:`DegenerateGeometryError` when the observations cannot fix a rigid motion (6 dof)."""
    J = _rigid_jacobian(obs.targets, obs.targets.mean(axis=0))
    Jq = np.einsum("kai,kab->kib", obs.axes, J)
    Fisher = np.einsum("kia,ki,kib->ab", Jq, _weights(obs), Jq)
    ev = np.linalg.eigvalsh(Fisher)
    if not ev[0] > 1e-10 * max(ev[-1], 1e-300):
        raise DegenerateGeometryError(
            f"{where}: too few correspondences to fix the pose ({len(obs)} observation(s): {obs.count()}): "
            "they leave a rotation or translation undetermined; supply at least 3 non-collinear landmarks in two "
            "views, "
            "or use the epipolar correspondence on both views' contours"
        )


# ---------------------------------------------------------------------- diagnostics
def _silhouette_residuals(mesh, views, contours) -> dict:
    from probscap.core._silhouette import silhouette_contours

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


def _shape_probability(prior, posterior_mean) -> float:
    """Chi-square tail probability of the squared norm of the prior coefficients of ``posterior_mean``."""
    from scipy.special import chdtrc

    a = prior.coefficients(posterior_mean)
    return float(chdtrc(prior.rank, float(a @ a)))


# ---------------------------------------------------------------------- the pipeline
def reconstruct(
    images, views, config=None, *, landmarks2d=None, landmarks3d=None, model=None, contours=None, progress: bool = False
) -> Reconstruction:
    """Reconstruct a scapula from calibrated images: the shape posterior, its mean mesh and uncertainty.

    Parameters
    ----------
    images : dict of str to ndarray of shape (rows, cols)
        One grayscale image per view, by view name (any intensity scale).
    views : dict of str to View, or list of View
        The calibrated views (names as the keys of ``images``).
    config : Config, path, dict or None
        ``[model]``, ``[contours]``, ``[correspondence]`` and
        ``[reconstruct]`` are used (defaults when None).
    landmarks2d : dict of str to dict of str to ndarray of shape (2,), optional
        View name -> landmark id -> (u, v) px.
    landmarks3d : dict of str to ndarray of shape (3,), optional
        Landmark id -> mm, when known in 3D directly.
    model : LowRankGP, optional
        The prior (the config's ``[model]`` when not given).
    contours : dict of str to Contours, optional
        Contours already detected (the ``[contours]`` plugin is not run then).
    progress : bool
        Print one line per round to stderr.

    Returns
    -------
    Reconstruction
    """
    from probscap.config import Config, load_config

    t_start = time.perf_counter()
    cfg = config if isinstance(config, Config) else load_config(config)
    settings = cfg.reconstruct
    with _blas_threads(settings.blas_threads):
        return _reconstruct(cfg, settings, images, views, landmarks2d, landmarks3d, model, contours, progress, t_start)


def _blas_threads(n: int):
    """A context limiting BLAS to ``n`` threads (no-op for 0 or without threadpoolctl)."""
    import contextlib

    if n <= 0:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return contextlib.nullcontext()
    import scipy.linalg  # noqa: F401 - load scipy's own BLAS now: a library loaded inside the context is not limited

    return threadpool_limits(limits=int(n), user_api="blas")


def _reconstruct(
    cfg, settings, images, views, landmarks2d, landmarks3d, model, contours, progress, t_start
) -> Reconstruction:
    tracing = _start_memory(settings.measure_memory)
    timings: dict[str, float] = {}
    try:
        imgs, views = check_inputs(images, views)
        lm2, lm3 = _landmark_inputs(landmarks2d, landmarks3d, views)
        plugin = cfg.correspondence.create()

        t = time.perf_counter()
        if model is None:
            from probscap.plugins.models import load_model

            model = load_model(cfg.model.name, rank=cfg.model.rank)
        timings["model"] = time.perf_counter() - t

        t = time.perf_counter()
        contour_errors = {}
        if contours is None:
            contours, contour_errors = _detect(cfg, imgs, views, required=plugin.needs_contours, model=model)
        else:
            contours = dict(contours)
        empty = [n for n in views if n not in contours or contours[n].is_empty]
        if empty and (plugin.needs_contours or not (lm2 or lm3)):
            raise InputError(
                f"no scapula contour was found in view {empty[0]!r} (contour method {cfg.contours.method!r}); "
                "check that image, or choose another [contours] method or its thresholds"
            )
        timings["contours"] = time.perf_counter() - t

        t = time.perf_counter()
        scale = settings.pose == "similarity"
        T, how = initial_pose(
            model, views, contours, landmarks2d=lm2, landmarks3d=lm3, method=settings.initial_pose, scale=scale
        )
        timings["initial_pose"] = time.perf_counter() - t

        result = _iterate(plugin, model, views, contours, lm2, lm3, T, settings, progress, timings)
        prior, post, obs, T, history, converged = result
        t = time.perf_counter()
        mean = Mesh(np.asarray(post.mean), model.reference.faces)
        std = post.vertex_std()
        diag = _diagnose(
            prior,
            post,
            obs,
            mean,
            views,
            contours,
            history,
            converged,
            settings,
            how,
            check_silhouettes=plugin.needs_contours,
        )
        diag["contour_method"] = cfg.contours.method
        if contour_errors:
            diag["contour_errors"] = contour_errors
        checks = {n: c.checks for n, c in contours.items() if getattr(c, "checks", None)}
        if checks:
            diag["contour_checks"] = checks
        diag["correspondence_method"] = cfg.correspondence.method
        timings["diagnostics"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_start
    finally:
        peak = _stop_memory(tracing)
    if not diag["reliable"]:
        warnings.warn(
            "the reconstruction is unreliable: " + "; ".join(diag["reasons"]),
            UnreliableReconstructionWarning,
            stacklevel=3,
        )
    return Reconstruction(post, prior, mean, std, obs, contours, views, T, diag, timings, peak, cfg)


def _detect(cfg, images, views, *, required: bool, model=None) -> tuple[dict, dict]:
    """Contours of every view by the ``[contours]`` plugin, and the errors of views where it failed.

    When the correspondence does not need contours (given landmarks), a
    detector that fails (missing weights, say) leaves that view without
    contours instead of stopping the reconstruction. With a ``model`` the
    detector checks each mask against the mean shape's projection (area and
    shape); a mask that fails a check is warned about here, as the detector
    said it (an empty one is reported by the caller, by view).
    """
    from probscap.core._silhouette import silhouette_contours
    from probscap.errors import SuspectContourWarning
    from probscap.plugins.contours.base import Contours, NoContourWarning

    contours, errors = {}, {}
    try:
        detector = cfg.contours.create()
    except ProbscapError as exc:
        if required:
            raise
        return {n: Contours.empty(v.image_shape) for n, v in views.items()}, {n: str(exc) for n in views}
    mean = Mesh(np.asarray(model.mean), model.reference.faces) if model is not None else None
    suspect = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoContourWarning)
        for name, view in views.items():
            expected = None
            if mean is not None and detector.same_view:
                expected = silhouette_contours(mean, view).mask
                expected = expected if expected.any() else None
            try:
                contours[name] = detector.detect(images[name], view, expected=expected)
            except ProbscapError as exc:
                if required:
                    raise
                contours[name] = Contours.empty(view.image_shape, method=cfg.contours.method)
                errors[name] = str(exc)
    suspect = [w for w in caught if issubclass(w.category, SuspectContourWarning)]
    for w in suspect:
        warnings.warn(str(w.message), SuspectContourWarning, stacklevel=4)
    return contours, errors


def _iterate(plugin, model, views, contours, lm2, lm3, T, settings, progress, timings):
    prior = model.transformed(T)
    current = prior
    prev = np.asarray(prior.mean)
    history = []
    converged = False
    obs = None
    observe_s = pose_s = condition_s = 0.0
    state: dict = {}  # the plugin's scratch space over the rounds
    for it in range(1, settings.max_iterations + 1):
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
            if it == 1:
                _check_pose_information(obs, f"correspondence {plugin.name!r}")
        t = time.perf_counter()
        step = 0.0
        if settings.pose != "fixed":
            dT, step = pose_step(prior, np.asarray(current.mean), obs, scale=settings.pose == "similarity")
            if step > 1e-9:
                T = dT @ T
                prior = model.transformed(T)
        pose_s += time.perf_counter() - t
        t = time.perf_counter()
        post = obs.condition(prior)
        condition_s += time.perf_counter() - t
        change = float(np.sqrt(np.mean(np.sum((post.mean - prev) ** 2, axis=1))))
        prev = np.asarray(post.mean)
        current = post
        history.append({"iteration": it, "change_mm": change, "pose_step_mm": step, "observations": obs.count()})
        if progress:
            import sys

            print(
                f"[reconstruct] round {it}: mean moved {change:.3f} mm (pose step {step:.3f} mm), {len(obs)} "
                f"observations {obs.count()}",
                file=sys.stderr,
                flush=True,
            )
        if change < settings.tolerance_mm or (not plugin.iterative and settings.pose == "fixed"):
            converged = True
            break
    timings["observe"] = observe_s
    timings["pose"] = pose_s
    timings["condition"] = condition_s
    return prior, current, obs, T, history, converged


def pose_step(prior, current_mean, obs: Observations, *, scale: bool = False) -> tuple[np.ndarray, float]:
    """One Gauss-Newton step of the pose, jointly with the shape: the world transform (4, 4) to apply and its size (mm).

    The observations are modelled as ``y_k = mean_k + W_k α + J_k δ + noise``
    with the prior's rows ``W_k`` (``α ~ N(0, I)``) and ``J_k`` the
    derivative of vertex ``k``'s current position by a small rigid motion
    ``δ = (translation mm, rotation rad)`` about the current centroid (and a
    log-scale with ``scale``), under a flat prior on ``δ``. Solving the
    joint linear problem gives the MAP pose increment with the shape
    accounted for: the part of what the observations ask that a rigid
    motion explains better than a deformation. (Shape models built without
    rigid modes cannot absorb any of it, so this is how they move.)

    Parameters
    ----------
    prior : LowRankGP
        The prior at the current pose (world frame).
    current_mean : ndarray of shape (N, 3), mm
        The current posterior mean (where the rigid Jacobian is taken).
    obs : Observations

    Returns
    -------
    T : ndarray of shape (4, 4)
        The increment, to compose on the left of the current pose.
    step : float, mm
        RMS displacement of the current mean by ``T``.
    """
    from scipy.linalg import expm

    ids = obs.point_ids
    r = prior.rank
    c = current_mean.mean(axis=0)
    J = _rigid_jacobian(current_mean[ids], c, scale=scale)
    npose = J.shape[2]
    W = prior.scaled_basis.reshape(prior.n_vertices, 3, r)[ids]
    G = np.concatenate([J, W], axis=2)  # (K, 3, npose + r)
    z = obs.targets - np.asarray(prior.mean)[ids]
    w = _weights(obs)
    n = G.shape[2]
    Gq = (np.swapaxes(obs.axes, 1, 2) @ G).reshape(-1, n)  # rows along the noise axes: (3K, npose + r)
    zq = (np.swapaxes(obs.axes, 1, 2) @ z[:, :, None]).reshape(-1)
    wq = w.reshape(-1)
    A = (Gq * wq[:, None]).T @ Gq
    b = Gq.T @ (wq * zq)
    A[npose:, npose:] += np.eye(r)
    A[:npose, :npose] += 1e-9 * max(float(np.trace(A[:npose, :npose])), 1e-300) * np.eye(npose)
    theta = _solve_spd(A, b)
    d = theta[:npose]
    if not np.all(np.isfinite(d)):
        return np.eye(4), 0.0
    Wx = np.array([[0.0, -d[5], d[4]], [d[5], 0.0, -d[3]], [-d[4], d[3], 0.0]])
    R = expm(Wx)
    s = float(np.exp(d[6])) if scale else 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = c + d[:3] - s * R @ c
    moved = current_mean @ T[:3, :3].T + T[:3, 3] - current_mean
    return T, float(np.sqrt(np.mean(np.sum(moved**2, axis=1))))


def _solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``A x = b`` for symmetric positive (semi-)definite A: Cholesky, a jitter ladder, then eigenvalues."""
    from scipy.linalg import cho_factor, cho_solve, eigh

    A = 0.5 * (A + A.T)
    scale = max(float(np.trace(A)) / len(A), 1e-300)
    for jitter in (0.0, 1e-12, 1e-10, 1e-8, 1e-6):
        try:
            return cho_solve(cho_factor(A + jitter * scale * np.eye(len(A)), check_finite=False), b, check_finite=False)
        except np.linalg.LinAlgError:
            continue
    vals, vecs = eigh(A)
    keep = vals > 1e-12 * vals.max()
    return vecs[:, keep] @ ((vecs[:, keep].T @ b) / vals[keep])


def _diagnose(
    prior, post, obs, mean, views, contours, history, converged, settings, how, *, check_silhouettes: bool
) -> dict:
    """Diagnostics and the reliability verdict; the silhouette distance is judged only when the correspondence used
    the contours."""
    reasons = []
    failed = [h for h in history if "error" in h]
    rounds = [h for h in history if "change_mm" in h]
    if failed:
        reasons.append(
            f"round {failed[0]['iteration']} found no usable correspondences ({failed[0]['error']}); the "
            f"result is that of round {len(rounds)}"
        )
    elif not converged:
        reasons.append(
            f"not converged: the mean still moved {rounds[-1]['change_mm']:.3f} mm in round {len(rounds)} "
            f"(tolerance {settings.tolerance_mm:g} mm); raise [reconstruct] max_iterations or check the correspondences"
        )
    sil = _silhouette_residuals(mean, views, contours)
    for name, d in sil.items():
        if check_silhouettes and not d["mean"] <= settings.max_silhouette_px:
            reasons.append(
                f"the mean's silhouette in view {name!r} lies {d['mean']:.2f} px (mean) from the detected "
                f"contour (limit {settings.max_silhouette_px:g} px)"
            )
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
    return {
        "reliable": not reasons,
        "reasons": reasons,
        "converged": converged,
        "iterations": len(rounds),
        "history": history,
        "initial_pose": how,
        "silhouette_px": sil,
        "residual_sd": {"median": med, "max": float(resid.max()) if len(resid) else 0.0},
        "shape_probability": p,
        "observations": obs.count(),
    }


def _start_memory(enabled: bool) -> bool:
    if not enabled:
        return False
    import tracemalloc

    if tracemalloc.is_tracing():
        tracemalloc.reset_peak()
        return False
    tracemalloc.start()
    return True


def _stop_memory(started: bool) -> int | None:
    import tracemalloc

    if not tracemalloc.is_tracing():
        return None
    _, peak = tracemalloc.get_traced_memory()
    if started:
        tracemalloc.stop()
    return int(peak)
