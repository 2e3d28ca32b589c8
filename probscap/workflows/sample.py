"""``probscap reconstruct --sample``: sample from a finished reconstruction and write the sampled maps.

The sampling itself is :func:`probscap.core.inference.terms.sample_reconstruction`;
:func:`write_sampling` writes the sampled maps beside the analytic ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from probscap.core.inference.terms import inference_settings, sample_reconstruction

__all__ = ["write_sampling", "sample_and_write"]


def write_sampling(
    result, out, *, truth=None, n_meshes: int = 5, prefix: str = "sampled", vmax: float | None = None
) -> dict:
    """Write the sampled posterior's maps, a few sample meshes and its report into folder ``out``; returns the report.

    Files (beside the analytic ``uncertainty.*`` of ``probscap reconstruct``):
    ``{prefix}_mean_mesh.ply``, ``{prefix}_uncertainty.png/.ply/.vtk`` (std,
    95 % band radius), ``{prefix}_error_map.png`` with a ground truth,
    ``{prefix}_samples/sample_NNNN.ply``, ``{prefix}_samples.npz`` and
    ``{prefix}_report.json``. ``vmax`` fixes the top of the colour scale (mm).
    ``out`` may be a :class:`~probscap._util.out.StagedFolder` (a result
    folder being written): the files go into it and the report names them
    where they will be.
    """
    from probscap._util.atomic import write_json
    from probscap._util.out import StagedFolder
    from probscap.core.mesh import write_mesh
    from probscap.workflows.reports.maps import write_uncertainty_maps

    shown = out.shown if isinstance(out, StagedFolder) else Path
    out = out.path if isinstance(out, StagedFolder) else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    S = result.samples
    mesh = S.mean_mesh()
    files = {"mean_mesh": write_mesh(mesh, out / f"{prefix}_mean_mesh.ply")}
    files.update(
        write_uncertainty_maps(
            out,
            mesh,
            S.vertex_std(),
            band=S.radius(0.95),
            truth=truth,
            prefix=prefix,
            title=f"emcee posterior ({len(S)} samples, {result.chain.diagnostics.stopped_by})",
            vmax=vmax,
        )
    )
    for i, p in enumerate(S.write_meshes(out / f"{prefix}_samples", n_meshes)):
        files[f"sample_{i}"] = p
    files["samples_npz"] = S.save(out / f"{prefix}_samples.npz")
    report = result.report()
    if truth is not None:
        err = S.errors(truth)
        report["errors_mm"] = {"vertex_mean": float(err.mean()), "vertex_max": float(err.max())}
        report["coverage"] = {str(k): v for k, v in S.coverage(truth).items()}
    report["files"] = {k: str(shown(v)) for k, v in files.items()}
    report["files"]["report_json"] = str(shown(out / f"{prefix}_report.json"))
    from probscap._util.atomic import json_safe

    write_json(out / f"{prefix}_report.json", json_safe(report))
    return report


def sample_and_write(
    rec,
    out,
    config=None,
    *,
    landmarks2d=None,
    landmarks3d=None,
    truth=None,
    progress: bool = False,
    max_seconds: float | None = None,
) -> dict:
    """``probscap reconstruct --sample``: sample from ``rec`` and write the sampled maps into ``out``; the report,
    with a one-line ``summary``."""
    import dataclasses

    s = inference_settings(config if config is not None else rec.config)
    if max_seconds is not None:
        from probscap._util.validation import check_positive

        s = dataclasses.replace(s, max_seconds=check_positive(max_seconds, "max_seconds"))
    result = sample_reconstruction(rec, s, landmarks2d=landmarks2d, landmarks3d=landmarks3d, progress=progress)
    report = write_sampling(result, out, truth=truth)
    d = result.chain.diagnostics
    std = report["posterior_std_mm"]
    report["summary"] = (
        f"emcee: {d.steps} steps x {d.walkers} walkers after {d.adaptation_steps} of adaptation "
        f"({d.stopped_by}: {d.reason}); acceptance {d.acceptance_fraction:.2f}, "
        f"max τ {float(np.max(d.tau)):.1f}, min ESS {float(np.min(d.ess)):.0f}; sampled std mean "
        f"{std['mean']:.2f} mm, "
        f"max {std['max']:.2f} mm -> {report['files']['uncertainty_png']} "
        f"({sum(result.timings.values()):.1f} s)"
    )
    return report
