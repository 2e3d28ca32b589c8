"""The files of a reconstruction: mean mesh, uncertainty map, contour overlays and the report.

Used by ``probscap reconstruct`` and ``probscap demo``. The folder is
written as a set (:func:`probscap._util.out.result_folder`): every file goes
into a fresh hidden folder beside ``out``, a ``manifest.json`` with each
file's size and SHA-256 comes last, and the folder then takes the place of
``out`` in one step, so a failure or a kill while writing leaves the earlier
result whole. :func:`load_reconstruction` reads a result back and checks it
against its manifest, so it never pairs files of two runs. A reconstruction
that did not pass its checks still gets its files, but its report opens with
the verdict and the reasons, and ``reliable`` is false in the JSON, so no
consumer takes it for a confident mesh.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from probscap._util.atomic import json_safe

if TYPE_CHECKING:
    from probscap._util.out import StagedFolder
    from probscap.core.mesh import Mesh
    from probscap.core.pipeline import Reconstruction

__all__ = [
    "write_reconstruction",
    "add_sampling",
    "load_reconstruction",
    "SavedReconstruction",
    "report_markdown",
    "truth_errors",
]

#: Most matches of one kind marked on an overlay.
OVERLAY_POINTS = 40


def truth_errors(rec: Reconstruction, truth: Mesh) -> dict:
    """Errors of the mean mesh against a ground-truth mesh in correspondence: surface metrics and vertex distances
    (mm)."""
    from probscap.core.mesh import surface_metrics

    m = surface_metrics(rec.mean_mesh, truth)
    err = np.linalg.norm(rec.mean_mesh.vertices - truth.vertices, axis=1)
    out = {
        "surface": m.to_dict(),
        "vertex_mean": float(err.mean()),
        "vertex_rms": float(np.sqrt(np.mean(err**2))),
        "vertex_max": float(err.max()),
    }
    return out


def write_reconstruction(
    rec: Reconstruction,
    out: str | os.PathLike | StagedFolder,
    *,
    images: dict | None = None,
    truth: Mesh | None = None,
    extra: dict | None = None,
    title: str = "Reconstruction",
) -> dict:
    """Write every file of ``rec`` (a Reconstruction) into folder ``out``; returns the report (also in report.json).

    Parameters
    ----------
    rec : Reconstruction
    out : path or StagedFolder
        The result folder; it is replaced as a whole when this returns. A
        :class:`~probscap._util.out.StagedFolder` (a bigger result being
        written, e.g. with sampled maps) is written into and left to its owner
        to commit.
    images : dict of str to ndarray of shape (rows, cols), optional
        The input images, for the contour overlays.
    truth : Mesh, optional
        The ground truth (in correspondence with the model): adds the error
        map and the errors to the report.
    extra : dict, optional
        More report entries (inputs, seeds).
    """
    from probscap._util.out import result_folder

    with result_folder(out, kind="reconstruction") as stage:
        return _write_reconstruction(rec, stage, images=images, truth=truth, extra=extra, title=title)


def _write_reconstruction(
    rec: Reconstruction,
    stage: StagedFolder,
    *,
    images: dict | None,
    truth: Mesh | None,
    extra: dict | None,
    title: str,
) -> dict:
    from probscap._util.atomic import write_json, write_text
    from probscap.core.mesh import write_mesh
    from probscap.workflows.reports.pictures import colorize, save_vertex_map

    out = stage.path
    mesh, std = rec.mean_mesh, rec.vertex_std
    verdict = "" if rec.reliable else " — UNRELIABLE, see report"
    files = {
        "mean_mesh_ply": write_mesh(mesh, out / "mean_mesh.ply"),
        "mean_mesh_stl": write_mesh(mesh, out / "mean_mesh.stl"),
        "uncertainty_ply": write_mesh(
            mesh, out / "uncertainty.ply", colors=colorize(std, vmin=0.0), scalars={"std_mm": std}
        ),
    }
    scalars = {"std_mm": std}
    errors = None
    if truth is not None:
        errors = truth_errors(rec, truth)
        err = np.linalg.norm(mesh.vertices - truth.vertices, axis=1)
        scalars["error_mm"] = err
        files["truth_mesh"] = write_mesh(truth, out / "truth_mesh.ply")
    files["uncertainty_vtk"] = write_mesh(mesh, out / "uncertainty.vtk", scalars=scalars)
    files["uncertainty_png"] = save_vertex_map(
        out / "uncertainty.png",
        mesh,
        std,
        label="posterior std (mm)",
        vmin=0.0,
        title=f"Posterior standard deviation per vertex{verdict}",
    )
    if truth is not None:
        files["error_png"] = save_vertex_map(
            out / "error_map.png",
            mesh,
            scalars["error_mm"],
            label="|mean - truth| (mm)",
            vmin=0.0,
            cmap="magma",
            title="Distance of the posterior mean from the ground truth (corresponding vertices)",
        )
    for name, path in _overlays(rec, images or {}, out).items():
        files[f"overlay_{name}"] = path
    report = rec.report()
    report["title"] = title
    report["run_id"] = stage.run_id
    if errors is not None:
        report["errors_mm"] = errors
    report.update(extra or {})
    report["files"] = {k: str(stage.shown(v)) for k, v in files.items()}
    report["files"]["report_json"] = str(stage.final / "report.json")
    report["files"]["report_md"] = str(stage.final / "report.md")
    report = json_safe(report)
    write_json(out / "report.json", report)
    write_text(out / "report.md", report_markdown(report))
    return report


def add_sampling(report: dict, sampled: dict, stage: StagedFolder) -> dict:
    """Put the emcee chain's own verdict into ``report`` and rewrite report.json/.md in ``stage``; returns the report.

    A chain that stopped at its budget (``max_steps`` or ``max_seconds``)
    before the autocorrelation rule said it converged makes the result
    unreliable: its samples, and the sampled maps made of them, do not yet
    represent the posterior.

    Parameters
    ----------
    report : dict
        What :func:`write_reconstruction` returned.
    sampled : dict
        The report of :func:`~probscap.workflows.sample.sample_and_write`.
    stage : StagedFolder
        The result folder being written.
    """
    from probscap._util.atomic import write_json, write_text

    chain = sampled["chain"]
    report = dict(report)
    report["sampling"] = {k: chain.get(k) for k in ("converged", "stopped_by", "reason", "steps", "walkers")}
    report["sampling"]["report_json"] = sampled.get("files", {}).get("report_json")
    if not chain.get("converged"):
        report["reliable"] = False
        report["reasons"] = list(report["reasons"]) + [
            f"the emcee chain did not converge: it stopped at {chain.get('stopped_by')} after {chain.get('steps')} "
            f"steps ({chain.get('reason')}); its samples and the sampled_* maps do not yet represent the posterior: "
            "raise [inference] max_steps or max_seconds (--sample-seconds)"
        ]
    report = json_safe(report)
    write_json(stage.path / "report.json", report)
    write_text(stage.path / "report.md", report_markdown(report))
    return report


@dataclass(frozen=True)
class SavedReconstruction:
    """A result folder read back by :func:`load_reconstruction`.

    Attributes
    ----------
    folder : Path
    report : dict
        ``report.json``.
    manifest : dict
        ``manifest.json``: ``run_id`` and every file with its size and SHA-256.
    """

    folder: Path
    report: dict
    manifest: dict

    @property
    def reliable(self) -> bool:
        return bool(self.report.get("reliable", False))

    @property
    def files(self) -> dict[str, Path]:
        """Every file of the result (relative name -> path), as its manifest lists them."""
        return {name: self.folder / name for name in self.manifest.get("files", {})}

    def mean_mesh(self) -> Mesh:
        """The posterior mean mesh (``mean_mesh.ply``, mm)."""
        from probscap.core.mesh import read_mesh

        return read_mesh(self.files["mean_mesh.ply"])


def load_reconstruction(folder: str | os.PathLike) -> SavedReconstruction:
    """Read the result folder of ``probscap reconstruct`` or ``probscap demo``, checked against its manifest.

    Raises
    ------
    InputError
        The folder has no manifest (cut short, or written before manifests),
        a file it lists is missing or changed, or report.json belongs to
        another run.
    """
    from probscap._util.out import verify_result_folder
    from probscap.errors import InputError

    folder = Path(folder)
    manifest = verify_result_folder(folder)
    if "report.json" not in manifest.get("files", {}):
        raise InputError(f"{folder}: its manifest lists no report.json; not a reconstruction result")
    report = json.loads((folder / "report.json").read_text(encoding="utf-8"))
    if report.get("run_id") != manifest.get("run_id"):
        raise InputError(
            f"{folder / 'report.json'}: of run {report.get('run_id')}, not of run "
            f"{manifest.get('run_id')} of its manifest; run the command again"
        )
    return SavedReconstruction(folder, report, manifest)


def _overlays(rec: Reconstruction, images: dict, out: Path) -> dict:
    from probscap.core.geometry.silhouette import silhouette_contours
    from probscap.workflows.reports.pictures import save_contour_overlay

    files = {}
    obs = rec.observations
    for name, view in rec.views.items():
        image = images.get(name)
        if image is None:
            image = rec.contours[name].mask.astype(float) if name in rec.contours else np.zeros(view.image_shape)
        lines = {}
        det = rec.contours.get(name)
        if det is not None and not det.is_empty:
            lines[f"detected ({det.method or 'contours'})"] = list(det.polylines)
        model = silhouette_contours(rec.mean_mesh, view)
        if not model.is_empty:
            lines["posterior mean"] = list(model.polylines)
        points = {}
        uv = obs.pixels.get(name)
        if uv is not None:
            for kind in ("landmark", "frontier", "rim"):
                sel = np.flatnonzero(
                    np.array([k == kind for k in obs.kinds], dtype=bool) & np.all(np.isfinite(uv), axis=1)
                )
                if len(sel) > OVERLAY_POINTS:  # a few, spread along the contour, so the contours stay visible
                    if det is not None and not det.is_empty:
                        from probscap.plugins.correspondence._rim import spread_subset

                        shown = sel[spread_subset(uv[sel], det.polylines, OVERLAY_POINTS)]
                    else:
                        shown = sel[:: int(np.ceil(len(sel) / OVERLAY_POINTS))]
                    points[f"{kind} ({len(sel)}, {len(shown)} shown)"] = uv[shown]
                elif len(sel):
                    points[f"{kind} ({len(sel)})"] = uv[sel]
        status = "" if rec.reliable else " — UNRELIABLE"
        files[name] = save_contour_overlay(
            out / f"overlay_{name}.png", image, lines, points=points, title=f"{name}: contours and matches{status}"
        )
    return files


def _fmt(v: object, digits: int = 2) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _start_rows(d: dict) -> list[str]:
    """Rows of the pose search (its fit and the runner-up's) and of the pose mode (which, and why)."""
    rows = []
    s = d.get("pose_search")
    if s is not None:
        runner = (
            "none distinct"
            if s.get("runner_up_score") is None
            else (f"{_fmt(s['runner_up_score'], 3)} at {_fmt(s['separation_deg'], 0)} deg")
        )
        rows.append(
            f"| pose search | IoU {_fmt(s['score'], 3)}, runner-up {runner}; scale {_fmt(s['scale'], 3)}"
            f"{', mirrored' if s.get('mirrored') else ''}; {s['candidates']} poses in {_fmt(s['seconds'], 2)} s"
            f"{' (ambiguous)' if s.get('ambiguous') else ''} |"
        )
    m = d.get("pose_mode")
    if m is not None:
        rows.append(f"| pose | {m['used']}: {m['why']} |")
    return rows


def report_markdown(report: dict) -> str:
    """The report as a markdown page."""
    d = report["diagnostics"]
    lines = [f"# {report.get('title', 'Reconstruction')}", ""]
    sampling = report.get("sampling")
    if report["reliable"]:
        chain = f"; the emcee chain converged ({sampling.get('steps')} steps)" if sampling else ""
        lines += [f"**Verdict: reliable** — the rounds converged{chain}, and the result passed every check.", ""]
    else:
        lines += ["**Verdict: UNRELIABLE — do not use this mesh as it is.**", "", "Reasons:", ""]
        lines += [f"- {r}" for r in report["reasons"]]
        lines.append("")
    if d.get("warnings"):
        lines += ["Warnings:", ""] + [f"- {w}" for w in d["warnings"]] + [""]
    lines += [
        "| | |",
        "|---|---|",
        f"| contours | `{d.get('contour_method', '?')}` |",
        f"| correspondence | `{d.get('correspondence_method', '?')}` |",
        f"| initial pose | {d.get('initial_pose', '?')} |",
        *_start_rows(d),
        f"| rounds | {d['iterations']} ({'converged' if d['converged'] else 'not converged'}) |",
        *(
            [
                f"| emcee chain | {sampling.get('steps')} steps x {sampling.get('walkers')} walkers, "
                f"{'converged' if sampling.get('converged') else 'NOT converged'} ({sampling.get('reason')}) |"
            ]
            if sampling
            else []
        ),
        f"| observations | {', '.join(f'{k}: {v}' for k, v in d['observations'].items())} |",
        f"| median residual | {_fmt(d['residual_sd']['median'])} noise SDs |",
        f"| shape probability | {d['shape_probability']:.3g} |",
        f"| posterior std | mean {_fmt(report['posterior_std_mm']['mean'])} mm, max "
        f"{_fmt(report['posterior_std_mm']['max'])} mm |",
        f"| peak memory | {_fmt(report.get('peak_memory_mb'), 1)} MiB |",
        f"| time | {_fmt(report['timings_s'].get('total'), 1)} s |",
        "",
        "## Silhouette fit",
        "",
        "Distances between the mean's projected silhouette and the detected contour, both ways, in mm at the object "
        "(each view's pixels times its pixel size at the isocentre).",
        "",
        "| view | RMS mm | mean mm (limit) | 95th percentile mm (limit) | mm per px |",
        "|---|---|---|---|---|",
    ]
    for name, s in d["silhouette_mm"].items():
        lim = f" ({_fmt(s['limit_mean'])})" if "limit_mean" in s else ""
        lim95 = f" ({_fmt(s['limit_p95'])})" if "limit_p95" in s else ""
        lines.append(
            f"| {name} | {_fmt(s['rms'])} | {_fmt(s['mean'])}{lim} | {_fmt(s['p95'])}{lim95} | "
            f"{_fmt(s['mm_per_px'], 3)} |"
        )
    if "errors_mm" in report:
        e = report["errors_mm"]
        s = e["surface"]
        lines += [
            "",
            "## Against the ground truth",
            "",
            "| Hausdorff | average Hausdorff | average surface distance | mean vertex error | max vertex error |",
            "|---|---|---|---|---|",
            f"| {_fmt(s['hausdorff'])} mm | {_fmt(s['average_hausdorff'])} mm | {_fmt(s['average_surface_distance'])} "
            f"mm | {_fmt(e['vertex_mean'])} mm | {_fmt(e['vertex_max'])} mm |",
        ]
    lines += ["", "## Time", "", "| stage | s |", "|---|---|"]
    lines += [f"| {k} | {_fmt(v, 2)} |" for k, v in report["timings_s"].items()]
    lines += ["", "## Files", ""]
    lines += [f"- `{k}`: {Path(v).name}" for k, v in report.get("files", {}).items()]
    lines += [
        "",
        "<details><summary>rounds</summary>",
        "",
        "```json",
        json.dumps(d["history"], indent=1),
        "```",
        "</details>",
        "",
    ]
    return "\n".join(lines)
