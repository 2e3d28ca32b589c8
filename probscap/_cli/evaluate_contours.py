"""``probscap evaluate-contours``: Dice and 2D landmark errors of a contour detector on a data set."""

from __future__ import annotations

import argparse

HELP = "evaluate a contour detector (canny, sobel, unet or a model.pt) on a data set: Dice and landmark errors"
DESCRIPTION = (
    "Run a contour detector over a data set made by `probscap simulate` and compare with the exact silhouettes: "
    "Dice (mean, SD, min, max) and the 2D landmark errors e_x, e_y, e of the dissertation's Tables 5.2 to 5.5. "
    "--model is a contour plugin name (canny, sobel, unet = the shipped weights of --task, segment by default) "
    "or a weights file from `probscap train`."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="DIR",
        help="data set directories (held-out samples; several are joined)",
    )
    parser.add_argument(
        "--model", required=True, metavar="M", help="contour plugin name, or a U-Net weights file (model.pt)"
    )
    parser.add_argument(
        "--task",
        choices=["segment", "ap2lat", "lat2ap"],
        help="default: the task of the weights (segment for canny/sobel)",
    )
    parser.add_argument("--views", default="AP,LAT", help="views evaluated by the segment task (default AP,LAT)")
    parser.add_argument("--limit", type=int, help="only the first N samples")
    parser.add_argument(
        "--device", choices=["cpu", "cuda", "auto"], default="cpu", help="where a U-Net runs (default cpu)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        help="torch CPU threads of a U-Net (default torch's choice; 1 is fastest on a busy machine)",
    )
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    parser.add_argument(
        "--overlays",
        metavar="DIR",
        help="also draw the best, median and worst image of each view pair (exact green, predicted red) as PNGs in DIR",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from probscap._util.atomic import write_json
    from probscap._util.out import check_out_dir, check_out_file
    from probscap.errors import InputError
    from probscap.plugins import registry
    from probscap.plugins.contours.unet.evaluate import evaluate, format_report, write_overlays

    if args.json:
        check_out_file(args.json, flag="--json")
    if args.overlays:
        check_out_dir(args.overlays, flag="--overlays")
    model = args.model
    unet = {"device": args.device, "threads": args.threads}
    if model.endswith(".pt") or Path(model).is_file():
        detector = registry.select("contours", "unet", {"weights": model, **unet})
    elif model == "unet":
        detector = registry.select("contours", "unet", {"task": args.task, **unet} if args.task else unet)
    else:
        detector = registry.select("contours", model)
    task = args.task
    if getattr(detector, "name", "") == "unet":
        own = detector.spec.task
        if task is not None and task != own:
            raise InputError(
                f"--task {task} does not match the weights {detector.weights_path}, which were trained for {own}"
            )
        task = own
    elif task not in (None, "segment"):
        raise InputError(
            f"--task {task} needs a cross-view U-Net (a model.pt trained with --task {task}); {model!r} only segments"
        )
    task = task or "segment"
    views = tuple(v.strip() for v in args.views.split(",") if v.strip())
    results = evaluate(detector, args.data, task=task, views=views, limit=args.limit, progress=not args.quiet)
    where = f" (weights {detector.weights_path})" if getattr(detector, "name", "") == "unet" else ""
    print(f"model {detector.name}{where}, task {task}, data {' '.join(args.data)}")
    print(format_report(results), end="")
    if args.overlays:
        for path in write_overlays(detector, results, args.overlays):
            print(f"wrote {path}")
    if args.json:
        write_json(
            args.json,
            {"model": model, "task": task, "data": list(args.data), "results": [r.summary() for r in results]},
        )
    return 0
