"""``probscap demo``: the end-to-end run that shows probscap works on this machine."""

from __future__ import annotations

import argparse

HELP = (
    "sample a bone (the scapula by default), render and reconstruct it end to end, and report its errors against "
    "the truth"
)
DESCRIPTION = (
    "Sample a bone from the shape model (--model; the default scapula), render it in AP and LAT in the default scene "
    "(views sized to the model when the config gives no image_shape), detect its "
    "silhouettes, match them automatically between the views, pose and condition the model on them, and write "
    "the posterior mean mesh, the per-vertex std map (PLY with colours, VTK, PNG with a colour bar in mm), the "
    "error map, contour overlays and a report (JSON, markdown) of the errors against the sample."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled bone and the noise (default: 0)")
    parser.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="TOML config ([scene], [contours], [correspondence], [reconstruct]); defaults when absent",
    )
    parser.add_argument(
        "--model", default="scapula", help="registered model name or statismo .h5 path (default: scapula)"
    )


def run(args: argparse.Namespace) -> int:
    from probscap._util.out import check_result_dir
    from probscap.workflows.demo import run_demo

    check_result_dir(args.out)

    report = run_demo(args.out, seed=args.seed, model=args.model, config=args.config, progress=True)
    print(f"wrote {report['files']['report_md']}")
    s = report["errors_mm"]
    m = s["surface"]
    print(
        f"posterior mean vs the sampled bone: average surface distance {m['average_surface_distance']:.2f} mm, "
        f"Hausdorff {m['hausdorff']:.2f} mm, mean vertex error {s['vertex_mean']:.2f} mm; "
        f"mean posterior std {report['posterior_std_mm']['mean']:.2f} mm ({report['seconds']['total']:.1f} s)"
    )
    if not report["reliable"]:
        import sys

        print("probscap: warning: the reconstruction is UNRELIABLE: " + "; ".join(report["reasons"]), file=sys.stderr)
        return 3
    return 0
