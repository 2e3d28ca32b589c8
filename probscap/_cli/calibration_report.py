"""``probscap calibration-report``: DLT control- and test-point errors (dissertation Tables 6.1 to 6.4)."""

from __future__ import annotations

import argparse

HELP = "calibrate views from a bounding-box frame by the DLT and report control/test-point 3D errors"

DESCRIPTION = (
    "Calibrate each view by the 11-parameter DLT from the 8 corners of a bounding box (the reference "
    "scapula's when installed, else a 207 x 89 x 135 mm box at the origin), reconstruct the control points "
    "and test points (the reference landmarks, else seeded random points in the box) from their pixels with "
    "Gaussian pixel noise, and print E_x, E_y, E_z (mean absolute error per axis) and E (mean Euclidean "
    "error) in mm, with their first-order predictions, as markdown."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--kind",
        choices=["parallel", "perspective"],
        default="parallel",
        help="projection of the default views (default: parallel)",
    )
    parser.add_argument(
        "--angles",
        type=float,
        nargs="+",
        default=[0.0, 90.0],
        metavar="DEG",
        help="view angles about the superior axis (default: 0 90)",
    )
    parser.add_argument(
        "--views",
        metavar="FILE",
        help="a views JSON file (probscap.core.geometry.save_views) instead of --kind/--angles",
    )
    parser.add_argument(
        "--image-shape",
        type=int,
        nargs=2,
        default=[256, 256],
        metavar=("ROWS", "COLS"),
        help="detector size of the default views (default: 256 256)",
    )
    parser.add_argument(
        "--pixel-spacing",
        type=float,
        default=None,
        metavar="MM",
        help="detector pixel size of the default views (default: 1 mm per pixel at the isocentre)",
    )
    parser.add_argument(
        "--box",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="use a box of this size (mm) centred on the origin, and random test points in it",
    )
    parser.add_argument(
        "--noise",
        type=float,
        nargs="+",
        default=[0.0, 0.5, 1.0, 2.0],
        metavar="PX",
        help="pixel noise levels, sd per coordinate (default: 0 0.5 1 2)",
    )
    parser.add_argument("--trials", type=int, default=100, help="noise draws per level (default: 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise and of random test points (default: 0)")
    parser.add_argument(
        "--fit",
        choices=["auto", "parallel", "perspective"],
        default="auto",
        help="DLT camera model (default: auto, the 11-parameter DLT)",
    )
    parser.add_argument(
        "--refine", action="store_true", help="refine calibration and triangulation by minimising reprojection error"
    )
    parser.add_argument(
        "--round",
        action="store_true",
        dest="round_to_pixel",
        help="round measured pixels to pixel centres after the noise",
    )
    parser.add_argument("--brief", action="store_true", help="print only the summary table, not the per-point tables")
    parser.add_argument("--out", metavar="DIR", help="also write report.json and report.md there (atomically)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from probscap._util.atomic import write_json, write_text
    from probscap.core.geometry import load_views
    from probscap.core.geometry.frames import CalibrationFrame
    from probscap.workflows.studies.calibration_report import calibration_report, default_views

    if args.out:
        from probscap._util.out import check_out_dir

        check_out_dir(args.out)
    if args.views:
        views = load_views(args.views)
    else:
        views = default_views(
            args.kind, args.angles, image_shape=tuple(args.image_shape), pixel_spacing=args.pixel_spacing
        )
    frame = test = labels = None
    if args.box:
        frame = CalibrationFrame.centred_box(args.box, name=f"{' x '.join(f'{x:g}' for x in args.box)} mm box")
        gen = np.random.default_rng(args.seed)
        test = frame.lower + gen.uniform(0.0, 1.0, (6, 3)) * (frame.upper - frame.lower)
        labels = [f"T{i + 1}" for i in range(6)]
    report = calibration_report(
        views,
        frame=frame,
        test_points=test,
        test_labels=labels,
        noise_sd=args.noise,
        trials=args.trials,
        rng=args.seed,
        fit=args.fit,
        refine=args.refine,
        round_to_pixel=args.round_to_pixel,
    )
    text = report.to_markdown(per_point=not args.brief)
    print(text, end="")
    if args.out:
        out = Path(args.out)
        write_json(out / "report.json", report.to_dict())
        write_text(out / "report.md", report.to_markdown())
        print(f"\nwrote {out / 'report.json'} and {out / 'report.md'}")
    return 0
