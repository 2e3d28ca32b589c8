"""Sampling from a finished reconstruction: its contours, views, pose and posterior mean are the start.

:func:`sample_reconstruction` builds the likelihood terms of the ``[inference]``
table from what :func:`probscap.core.pipeline.reconstruct` found (the
detected contours of every view -> silhouette terms; the 2D landmarks and
3D landmarks the caller gave -> landmark terms), starts at the analytic
reconstruction (its pose, and its posterior mean as coefficients of the
prior at that pose) and samples (:func:`~probscap.core.inference.sampler.sample_posterior`).
:func:`write_sampling` writes the sampled maps beside the analytic ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from probscap.errors import InputError

__all__ = ["build_terms", "silhouette_error", "sample_reconstruction", "write_sampling", "sample_and_write", "inference_settings"]


def inference_settings(config=None):
    """The ``[inference]`` settings from a Config, an InferenceSettings, a mapping of its keys, or None (defaults)."""
    from probscap._schema import build
    from probscap.core.inference.settings import InferenceSettings

    if config is None:
        return InferenceSettings()
    if isinstance(config, InferenceSettings):
        return config
    if isinstance(config, dict):
        return build(InferenceSettings, config, where="inference")
    tables = getattr(config, "tables", None)
    if tables is not None and "inference" in tables:
        return tables["inference"]
    raise InputError(f"cannot read [inference] settings from {type(config).__name__}; pass a Config, InferenceSettings or a dict")


def silhouette_error(method: str, settings) -> tuple[float, float]:
    """The contour error model (SD px, correlation length px) of the silhouette term for contours of ``method``.

    ``[inference] silhouette_sd_px`` and ``silhouette_correlation_px`` when
    given; else the contour plugin's own measured ``error_sd_px`` and
    ``error_correlation_px`` (:class:`~probscap.plugins.contours.base.ContourDetector`),
    or the generous 0.5 px / 3 px when the method is not an installed plugin.
    """
    from probscap.errors import ProbscapError
    from probscap.plugins import registry
    from probscap.plugins.contours.base import ContourDetector

    try:
        cls = registry.load("contours", method)
    except ProbscapError:  # not an installed plugin, or one that fails to load: the generous defaults
        cls = ContourDetector
    sd = settings.silhouette_sd_px if settings.silhouette_sd_px is not None else float(getattr(cls, "error_sd_px", ContourDetector.error_sd_px))
    corr = settings.silhouette_correlation_px if settings.silhouette_correlation_px is not None else float(getattr(cls, "error_correlation_px", ContourDetector.error_correlation_px))
    return float(sd), float(corr)


def build_terms(model, views, contours=None, *, landmarks2d=None, landmarks3d=None, settings=None) -> list:
    """The likelihood terms ``settings.terms`` asks for, for which there is data.

    Parameters
    ----------
    model : LowRankGP
        Supplies the landmark ids (names -> vertices).
    views : dict of str to View
    contours : dict of str to Contours, optional
        Detected silhouettes -> one :class:`Silhouette` per non-empty view.
    landmarks2d : dict of str to dict of str to ndarray of shape (2,), optional
        View -> landmark id -> (u, v) px -> one :class:`Landmarks2D` per view.
    landmarks3d : dict of str to ndarray of shape (3,), optional
        Landmark id -> mm -> one :class:`Landmarks3D`.
    settings : InferenceSettings, optional
    """
    from probscap.core.inference.likelihoods import Landmarks2D, Landmarks3D, Silhouette

    s = inference_settings(settings)
    known = model.landmark_ids
    weight = {t: float(s.weights.get(t, 1.0)) for t in ("silhouette", "landmarks2d", "landmarks3d")}
    terms = []
    if "silhouette" in s.terms:
        for name, view in views.items():
            c = (contours or {}).get(name)
            if c is not None and not c.is_empty:
                sd, corr = silhouette_error(c.method, s)
                terms.append(Silhouette(view, c, sd, loss=s.silhouette_loss, df=s.student_df, threshold=s.huber_threshold,
                                        correlation_px=corr, weight=weight["silhouette"]))
    if "landmarks2d" in s.terms:
        for name, lms in dict(landmarks2d or {}).items():
            if name not in views:
                raise InputError(f"2D landmarks were given for view {name!r}, which is not among the views ({', '.join(views)})")
            ids = [k for k in lms if k in known]
            if ids:
                terms.append(Landmarks2D(views[name], [known[k] for k in ids], np.stack([np.asarray(lms[k], float) for k in ids]),
                                         s.landmark_sd_px, weight=weight["landmarks2d"], labels=ids))
    if "landmarks3d" in s.terms and landmarks3d:
        ids = [k for k in landmarks3d if k in known]
        if ids:
            terms.append(Landmarks3D([known[k] for k in ids], np.stack([np.asarray(landmarks3d[k], float) for k in ids]),
                                     s.landmark3d_sd_mm, weight=weight["landmarks3d"], labels=ids))
    if not terms:
        raise InputError(f"no likelihood term has data: terms {list(s.terms)} need contours (silhouette) or landmarks the model knows "
                         f"({', '.join(sorted(known)) or 'none'}); supply them or list other [inference] terms")
    return terms


def sample_reconstruction(rec, config=None, *, landmarks2d=None, landmarks3d=None, progress: bool = False):
    """Sample pose and shape starting from an analytic :class:`~probscap.core.pipeline.Reconstruction`.

    Parameters
    ----------
    rec : Reconstruction
    config : Config, InferenceSettings or dict, optional
        Its ``[inference]`` table (the reconstruction's own config when None).
    landmarks2d, landmarks3d : optional
        The landmarks given to :func:`reconstruct` (the reconstruction does not keep them).
    progress : bool

    Returns
    -------
    SamplingResult
        Its samples are in the world frame of the reconstruction.
    """
    import time

    from probscap.core.inference.sampler import sample_posterior

    s = inference_settings(config if config is not None else rec.config)
    prior = rec.prior
    alpha0 = prior.coefficients(np.asarray(rec.posterior.mean), noise_variance=0.0)
    t = time.perf_counter()
    terms = build_terms(prior, rec.views, rec.contours, landmarks2d=landmarks2d, landmarks3d=landmarks3d, settings=s)
    t_terms = time.perf_counter() - t
    result = sample_posterior(prior, terms, coefficients=alpha0, settings=s, progress=progress)
    result.timings = {"terms": t_terms, **result.timings}  # the contours' distance fields
    return result


def write_sampling(result, out, *, truth=None, n_meshes: int = 5, prefix: str = "sampled", vmax: float | None = None) -> dict:
    """Write the sampled posterior's maps, a few sample meshes and its report into folder ``out``; returns the report.

    Files (beside the analytic ``uncertainty.*`` of ``probscap reconstruct``):
    ``{prefix}_mean_mesh.ply``, ``{prefix}_uncertainty.png/.ply/.vtk`` (std,
    95 % band radius), ``{prefix}_error_map.png`` with a ground truth,
    ``{prefix}_samples/sample_NNNN.ply``, ``{prefix}_samples.npz`` and
    ``{prefix}_report.json``. ``vmax`` fixes the top of the colour scale (mm).
    """
    from probscap._atomic import write_json
    from probscap.core.inference.maps import write_uncertainty_maps
    from probscap.core.mesh import write_mesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    S = result.samples
    mesh = S.mean_mesh()
    files = {"mean_mesh": write_mesh(mesh, out / f"{prefix}_mean_mesh.ply")}
    files.update(write_uncertainty_maps(out, mesh, S.vertex_std(), band=S.radius(0.95), truth=truth, prefix=prefix,
                                        title=f"emcee posterior ({len(S)} samples, {result.chain.diagnostics.stopped_by})", vmax=vmax))
    for i, p in enumerate(S.write_meshes(out / f"{prefix}_samples", n_meshes)):
        files[f"sample_{i}"] = p
    files["samples_npz"] = S.save(out / f"{prefix}_samples.npz")
    report = result.report()
    if truth is not None:
        err = S.errors(truth)
        report["errors_mm"] = {"vertex_mean": float(err.mean()), "vertex_max": float(err.max())}
        report["coverage"] = {str(k): v for k, v in S.coverage(truth).items()}
    report["files"] = {k: str(v) for k, v in files.items()}
    from probscap._reconstruction_files import json_safe

    write_json(out / f"{prefix}_report.json", json_safe(report))
    return report


def sample_and_write(rec, out, config=None, *, landmarks2d=None, landmarks3d=None, truth=None, progress: bool = False,
                     max_seconds: float | None = None) -> dict:
    """``probscap reconstruct --sample``: sample from ``rec`` and write the sampled maps into ``out``; the report, with a one-line ``summary``."""
    import dataclasses

    s = inference_settings(config if config is not None else rec.config)
    if max_seconds is not None:
        from probscap._validation import check_positive

        s = dataclasses.replace(s, max_seconds=check_positive(max_seconds, "max_seconds"))
    result = sample_reconstruction(rec, s, landmarks2d=landmarks2d, landmarks3d=landmarks3d, progress=progress)
    report = write_sampling(result, out, truth=truth)
    d = result.chain.diagnostics
    std = report["posterior_std_mm"]
    report["summary"] = (f"emcee: {d.steps} steps x {d.walkers} walkers after {d.adaptation_steps} of adaptation "
                         f"({d.stopped_by}: {d.reason}); acceptance {d.acceptance_fraction:.2f}, "
                         f"max τ {float(np.max(d.tau)):.1f}, min ESS {float(np.min(d.ess)):.0f}; sampled std mean {std['mean']:.2f} mm, "
                         f"max {std['max']:.2f} mm -> {Path(out) / 'sampled_uncertainty.png'} ({sum(result.timings.values()):.1f} s)")
    return report
