"""``probscap calibrate``: views from the beads of a calibration phantom in the images (docs/inputs.md)."""

from __future__ import annotations

import argparse

HELP = (
    "calibrate views from the radio-opaque beads of a phantom in the images: views.json with residuals, pictures, "
    "report"
)

DESCRIPTION = (
    "Find the phantom's beads in each image (sub-pixel centres of round blobs on a top-hat corrected image), match "
    "them to the phantom's 3D beads whatever its rotation, with beads hidden and false blobs (a pose search seeded by "
    "the DICOM geometry or --guess, then DLT refits that drop outliers), calibrate each view by the DLT and write "
    "--out (a views file for probscap reconstruct --views, each view with its residuals), a picture per view of the "
    "detected and reprojected beads (<stem>_markers_VIEW.png) and a report (<stem>_report.md/json) with what pixel "
    "error costs in 3D."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--image",
        action="append",
        default=[],
        metavar="VIEW=FILE",
        required=True,
        help="an image of the phantom in one view (DICOM, PNG, TIFF or .npy), named AP, LAT, ...; repeat per view",
    )
    parser.add_argument(
        "--phantom",
        required=True,
        metavar="NAME|FILE",
        help="the phantom: 'box' (the dissertation's calibration box), 'cylinder', or a JSON file of "
        "beads (id, x, y, z mm)",
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        help="the views file to write (JSON {\"views\": [...]}), e.g. views.json",
    )
    parser.add_argument(
        "--angle",
        action="append",
        default=[],
        metavar="VIEW=DEG",
        help="a DICOM view's angle about the superior axis (AP 0, LAT 90), overriding its positioner "
        "angle and ViewPosition",
    )
    parser.add_argument(
        "--guess",
        metavar="FILE",
        help="rough views (a views file) to start the matching from; needed for images that are not DICOM",
    )
    parser.add_argument(
        "--report-dir", metavar="DIR", help="where the pictures and the report go (default: beside --out)"
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=6.0,
        metavar="SD",
        help="bead detection threshold in noise SDs of the top-hat image (default: 6)",
    )
    parser.add_argument(
        "--yaw-range",
        type=float,
        default=180.0,
        metavar="DEG",
        help="phantom rotations searched about the superior axis, +- DEG (default: 180, a full turn)",
    )
    parser.add_argument(
        "--tilt-range",
        type=float,
        default=5.0,
        metavar="DEG",
        help="tilts searched about the other two axes, +- DEG (default: 5)",
    )
    parser.add_argument(
        "--depth-range",
        type=float,
        default=200.0,
        metavar="MM",
        help="phantom depths searched along the central ray, +- MM (default: 200)",
    )
    parser.add_argument(
        "--fit", choices=["auto", "parallel", "perspective"], default="auto", help="DLT camera model (default: auto)"
    )
    parser.add_argument("--trials", type=int, default=100, help="noise draws per level of the report (default: 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the report (default: 0)")
    parser.add_argument("--no-report", action="store_true", help="skip the 3D error report")


def run(args: argparse.Namespace) -> int:
    from probscap._cli.reconstruct import _angles, _pairs
    from probscap._util.out import check_out_dir, check_out_file
    from probscap.core.geometry.markers import load_phantom
    from probscap.core.geometry.view import load_views
    from probscap.errors import InputError
    from probscap.workflows.calibrate import calibrate_views, write_calibration
    from probscap.workflows.inputs import is_dicom, nominal_view, read_image, read_radiograph

    check_out_file(args.out, flag="--out")
    if args.report_dir:
        check_out_dir(args.report_dir, flag="--report-dir")
    files = _pairs(args.image, "--image")
    angles = _angles(args.angle)
    unknown = [k for k in angles if k not in files]
    if unknown:
        raise InputError(f"--angle {unknown[0]}=...: there is no --image {unknown[0]}=FILE")
    phantom = load_phantom(args.phantom)
    guesses = {v.name: v for v in load_views(args.guess)} if args.guess else {}
    images = {}
    for name, path in files.items():
        if is_dicom(path):
            rad = read_radiograph(path)
            images[name] = rad.image
            if name not in guesses:
                guesses[name] = nominal_view(rad, name, angle_deg=angles.get(name))
        else:
            images[name] = read_image(path)
            if name not in guesses:
                raise InputError(
                    f"--image {name}={path} is not DICOM, so its rough geometry is unknown: give --guess "
                    f"FILE "
                    f"with a view named {name!r} (e.g. View.from_angle saved by save_views)"
                )
    outcome = calibrate_views(
        images,
        phantom,
        guesses,
        threshold_sd=args.threshold,
        yaw_range_deg=args.yaw_range,
        tilt_range_deg=args.tilt_range,
        depth_range_mm=args.depth_range,
        kind=args.fit,
        report=not args.no_report,
        report_trials=args.trials,
        rng=args.seed,
        sources=files,
    )
    written = write_calibration(outcome, args.out, folder=args.report_dir)
    for name, m in outcome.matches.items():
        hidden = f", hidden {', '.join(m.hidden)}" if m.hidden else ""
        print(
            f"{name}: {m.n_matched} of {len(phantom)} beads matched ({len(m.unmatched_blobs)} false blobs{hidden}), "
            f"RMS {m.calibration.rms:.3f} px, max {m.calibration.max_error:.3f} px"
            + (
                f"; {m.ambiguous} equally good labelling(s), the one nearest the guessed orientation kept"
                if m.ambiguous
                else ""
            )
        )
    line = f"pixel noise from the residuals {outcome.noise_px:.3f} px"
    if outcome.report is not None:
        level = min(outcome.report.noise_levels, key=lambda s: abs(s - outcome.noise_px))
        line += f"; at {level:g} px the test points are off by E = {outcome.report.row(level, 'test')['E']:.3f} mm"
    print(line)
    print(f"wrote {written['views']}, {written['report_md']} and the pictures beside it")
    return 0
