"""``probscap reconstruct``: two calibrated X-ray images -> mean mesh, uncertainty map, overlays and report."""

from __future__ import annotations

HELP = "reconstruct a scapula from calibrated AP and LAT images (mesh, uncertainty map, overlays, report)"
DESCRIPTION = (
    "Detect the scapula's silhouette in each image ([contours]), find correspondences ([correspondence]: "
    "automatic contour matching by default, or landmarks), estimate the pose and condition the shape model "
    "([model]) on them, and write into --out: the posterior mean mesh (mean_mesh.ply, mean_mesh.stl), the "
    "per-vertex posterior standard deviation (uncertainty.ply with colours, uncertainty.vtk with a scalar "
    "field, uncertainty.png with a colour bar in mm), the contours and matches over each image "
    "(overlay_VIEW.png) and a report (report.json, report.md). A result that fails its own checks is "
    "written with its report saying why and the command exits with status 3."
)

#: Exit status of a reconstruction that finished but is unreliable.
UNRELIABLE_STATUS = 3


def add_arguments(parser) -> None:
    parser.add_argument("--config", metavar="FILE", help="TOML config ([model], [contours], [correspondence], [reconstruct]); defaults when absent")
    parser.add_argument("--image", action="append", default=[], metavar="VIEW=FILE", required=True,
                        help="the image of one view (PNG, TIFF or .npy; grayscale), named after a view of --views; repeat per view")
    parser.add_argument("--views", required=True, metavar="FILE", help="the views' calibration, JSON {\"views\": [...]} as written by probscap (each with its 3x4 P)")
    parser.add_argument("--landmarks", action="append", default=[], metavar="VIEW=FILE",
                        help="2D landmarks of one view (Scalismo landmark JSON, (u, v) px); repeat per view")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--sample", action="store_true", help="also sample pose and shape with emcee ([inference], docs/inference.md) and write the sampled maps beside the analytic ones (sampled_*)")
    parser.add_argument("--sample-seconds", type=float, default=None, metavar="S", help="with --sample: stop the chain after S seconds (overrides [inference] max_seconds)")


def _pairs(items, flag: str) -> dict:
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


def read_image(path):
    """A grayscale image (rows, cols) from a PNG/TIFF/JPEG (any bit depth) or a .npy file."""
    from pathlib import Path

    import numpy as np

    from probscap.errors import InputError

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such image file")
    if p.suffix.lower() == ".npy":
        try:
            img = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(f"{p}: not a numpy .npy image: {exc}") from exc
    else:
        import cv2

        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{p}: OpenCV cannot read this image; give a PNG, TIFF, JPEG or .npy file")
    if img.ndim == 3 and p.suffix.lower() == ".npy":
        raise InputError(f"{p}: a 3-dimensional array of shape {img.shape}; give the grayscale X-ray as a "
                         "2-dimensional (rows, cols) array (for a colour or multi-channel image, convert it to one "
                         "channel first)")
    if img.ndim == 3:
        raise InputError(f"{p}: a colour image ({img.shape[2]} channels); give the grayscale X-ray (convert it first)")
    if img.ndim != 2:
        raise InputError(f"{p}: expected a 2-dimensional grayscale image, got shape {img.shape}")
    return img


def read_landmarks_2d(path) -> dict:
    """Landmark id -> (u, v) px from a Scalismo landmark JSON file with 2 coordinates."""
    from probscap.core.landmarks.io import read_landmarks

    return {lm.id: lm.point for lm in read_landmarks(path, dim=2)}


def run(args) -> int:
    import sys

    from probscap._reconstruction_files import add_sampling, write_reconstruction
    from probscap._util_out import check_result_dir, result_folder
    from probscap.config import load_config
    from probscap.core.geometry.view import load_views
    from probscap.core.pipeline import UnreliableReconstructionWarning, reconstruct
    from probscap.errors import InputError

    check_result_dir(args.out)
    cfg = load_config(args.config)
    image_files = _pairs(args.image, "--image")
    views = load_views(args.views)
    names = [v.name for v in views]
    if len(set(names)) != len(names):
        raise InputError(f"{args.views}: the views must have distinct names, got {names}")
    for name in image_files:
        if name not in names:
            raise InputError(f"--image {name}=...: {args.views} has no view named {name!r} (it has {', '.join(names)}); name the image after one of them")
    missing = [n for n in names if n not in image_files]
    if missing:
        raise InputError(f"view {missing[0]!r} of {args.views} has no image: supply --image {missing[0]}=FILE")
    images = {name: read_image(path) for name, path in image_files.items()}
    lm_files = _pairs(args.landmarks, "--landmarks")
    for name in lm_files:
        if name not in names:
            raise InputError(f"--landmarks {name}=...: {args.views} has no view named {name!r} (it has {', '.join(names)})")
    landmarks2d = {name: read_landmarks_2d(path) for name, path in lm_files.items()} or None
    import warnings

    from probscap.errors import UnknownLandmarkWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)  # reported below, in one line
        warnings.simplefilter("ignore", UnknownLandmarkWarning)  # in the report's warnings, and printed below
        rec = reconstruct(images, {v.name: v for v in views}, cfg, landmarks2d=landmarks2d, progress=not args.quiet)
    for note in rec.diagnostics.get("warnings", []):
        print(f"probscap: warning: {note}", file=sys.stderr)
    extra = {"inputs": {"images": image_files, "views": str(args.views), "landmarks": lm_files, "config": args.config}}
    sampled = None
    # the folder is a set: everything (with the sampled maps) is written beside it and replaces it in one step
    with result_folder(args.out, kind="reconstruction") as stage:
        report = write_reconstruction(rec, stage, images=images, extra=extra)
        if args.sample:
            from probscap.core.inference.reconstruction import sample_and_write

            sampled = sample_and_write(rec, stage, cfg, landmarks2d=landmarks2d, progress=not args.quiet,
                                       max_seconds=args.sample_seconds)
            report = add_sampling(report, sampled, stage)
    print(f"wrote {report['files']['report_md']} and the meshes, maps and overlays beside it")
    std = report["posterior_std_mm"]
    print(f"{report['diagnostics']['iterations']} rounds, {len(rec.observations)} observations, posterior std mean {std['mean']:.2f} mm, max {std['max']:.2f} mm ({report['timings_s']['total']:.1f} s)")
    if sampled is not None:
        print(sampled["summary"])
    if not report["reliable"]:
        print("probscap: warning: the reconstruction is UNRELIABLE: " + "; ".join(report["reasons"]), file=sys.stderr)
        return UNRELIABLE_STATUS
    return 0
