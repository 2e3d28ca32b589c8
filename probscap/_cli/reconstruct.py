"""``probscap reconstruct``: two calibrated X-ray images -> mean mesh, uncertainty map, overlays and report."""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence

HELP = (
    "reconstruct a bone (the [model]; the scapula by default) from AP and LAT images (PNG, TIFF, .npy, DICOM) "
    "and their views (mesh, uncertainty map, overlays, report)"
)
DESCRIPTION = (
    "Detect the bone's silhouette in each image ([contours]), find correspondences ([correspondence]: "
    "automatic contour matching by default, or landmarks), estimate the pose and condition the shape model "
    "([model]) on them, and write into --out: the posterior mean mesh (mean_mesh.ply, mean_mesh.stl), the "
    "per-vertex posterior standard deviation (uncertainty.ply with colours, uncertainty.vtk with a scalar "
    "field, uncertainty.png with a colour bar in mm), the contours and matches over each image "
    "(overlay_VIEW.png) and a report (report.json, report.md). DICOM radiographs without --views get nominal "
    "views from their geometry tags, and the report says so and what that costs in 3D (docs/inputs.md). A result "
    "that fails its own checks is written with its report saying why and the command exits with status 3."
)

#: Exit status of a reconstruction that finished but is unreliable.
UNRELIABLE_STATUS = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML config ([model], [contours], [correspondence], [reconstruct]); defaults when absent",
    )
    parser.add_argument(
        "--image",
        action="append",
        default=[],
        metavar="VIEW=FILE",
        required=True,
        help="the image of one view (PNG, TIFF, .npy or a DICOM radiograph; grayscale), named after a "
        "view of --views; repeat per view",
    )
    parser.add_argument(
        "--views",
        metavar="FILE",
        help="the views' calibration, JSON {\"views\": [...]} as written "
        "by probscap (each with its 3x4 P; "
        "probscap calibrate writes one); without it every image must be DICOM and the views are "
        "built, nominally, from its tags",
    )
    parser.add_argument(
        "--angle",
        action="append",
        default=[],
        metavar="VIEW=DEG",
        help="without --views: the view's angle about the superior axis (AP 0, LAT 90), overriding "
        "the DICOM positioner angle and ViewPosition",
    )
    parser.add_argument(
        "--landmarks",
        action="append",
        default=[],
        metavar="VIEW=FILE",
        help="2D landmarks of one view (Scalismo landmark JSON, (u, v) px); repeat per view",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument(
        "--sample",
        action="store_true",
        help="also sample pose and shape with emcee ([inference], "
        "docs/inference.md) and write the sampled maps beside the analytic ones (sampled_*)",
    )
    parser.add_argument(
        "--sample-seconds",
        type=float,
        default=None,
        metavar="S",
        help="with --sample: stop the chain after S seconds (overrides [inference] max_seconds)",
    )


def _pairs(items: Sequence[str], flag: str) -> dict:
    from probscap.errors import InputError

    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise InputError(f"{flag} {item!r}: give it as VIEW=FILE, e.g. {flag} AP=ap.png")
        if name in out:
            raise InputError(f"{flag} names view {name!r} twice; give one file per view")
        out[name] = path
    return out


def _angles(items: Sequence[str]) -> dict:
    from probscap.errors import InputError

    out = {}
    for item in items:
        name, _, text = item.partition("=")
        try:
            out[name] = float(text)
        except ValueError as exc:
            raise InputError(f"--angle {item!r}: give it as VIEW=DEGREES, e.g. --angle LAT=90") from exc
        if not name:
            raise InputError(f"--angle {item!r}: give it as VIEW=DEGREES, e.g. --angle LAT=90")
    return out


def read_landmarks_2d(path: str | os.PathLike) -> dict:
    """Landmark id -> (u, v) px from a Scalismo landmark JSON file with 2 coordinates."""
    from probscap.core.landmarks.io import read_landmarks

    return {lm.id: lm.point for lm in read_landmarks(path, dim=2)}


def run(args: argparse.Namespace) -> int:
    import sys

    from probscap._util.out import check_result_dir, result_folder
    from probscap.errors import InputError, UnreliableReconstructionWarning
    from probscap.workflows.config import load_config
    from probscap.workflows.inputs import read_inputs, write_geometry_report
    from probscap.workflows.reconstruct import reconstruct
    from probscap.workflows.reports.reconstruction import add_sampling, write_reconstruction

    check_result_dir(args.out)
    cfg = load_config(args.config)
    image_files = _pairs(args.image, "--image")
    inputs = read_inputs(image_files, views_file=args.views, angles=_angles(args.angle))
    images, views = inputs.images, list(inputs.views.values())
    names = [v.name for v in views]
    lm_files = _pairs(args.landmarks, "--landmarks")
    for name in lm_files:
        if name not in names:
            raise InputError(f"--landmarks {name}=...: there is no view named {name!r} (views: {', '.join(names)})")
    landmarks2d = {name: read_landmarks_2d(path) for name, path in lm_files.items()} or None
    import warnings

    from probscap.errors import UnknownLandmarkWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)  # reported below, in one line
        warnings.simplefilter("ignore", UnknownLandmarkWarning)  # in the report's warnings, and printed below
        rec = reconstruct(images, views, cfg, landmarks2d=landmarks2d, progress=not args.quiet)
    for note in rec.diagnostics.get("warnings", []):
        print(f"probscap: warning: {note}", file=sys.stderr)
    extra = {"inputs": {**inputs.report, "landmarks": lm_files, "config": args.config}}
    sampled = None
    # the folder is a set: everything (with the sampled maps) is written beside it and replaces it in one step
    with result_folder(args.out, kind="reconstruction") as stage:
        report = write_reconstruction(rec, stage, images=images, extra=extra)
        if args.sample:
            from probscap.workflows.sample import sample_and_write

            sampled = sample_and_write(
                rec, stage, cfg, landmarks2d=landmarks2d, progress=not args.quiet, max_seconds=args.sample_seconds
            )
            report = add_sampling(report, sampled, stage)
        write_geometry_report(inputs, stage.path)  # appended to report.md last: the sampling rewrites it
    print(f"wrote {report['files']['report_md']} and the meshes, maps and overlays beside it")
    std = report["posterior_std_mm"]
    print(
        f"{report['diagnostics']['iterations']} rounds, {len(rec.observations)} observations, posterior std mean "
        f"{std['mean']:.2f} mm, max {std['max']:.2f} mm ({report['timings_s']['total']:.1f} s)"
    )
    if sampled is not None:
        print(sampled["summary"])
    if not report["reliable"]:
        print("probscap: warning: the reconstruction is UNRELIABLE: " + "; ".join(report["reasons"]), file=sys.stderr)
        return UNRELIABLE_STATUS
    return 0
